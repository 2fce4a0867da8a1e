"""Headless Chromium against the real server: upload through the form, find the run ranked; inline errors;
the leaderboard works without JavaScript and sorts client-side with it."""

from __future__ import annotations

import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.seed import DEMO_RUNS, demo_trajectory
from test_server_support import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]
RANKS = ("rows => rows.map(r => r.dataset.method + r.dataset.sensor + r.dataset.user + '='"
         " + r.cells[0].textContent.trim())")  # row identity = its rank


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("browser") / "data").start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("files")
    good = folder / "my_run.tum"
    good.write_text(demo_trajectory(load_manifest(), DEMO_RUNS[0]))
    lines = good.read_text().splitlines()
    lines[7] = "1654618299.5 0.1 0.2 zero 0 0 0 1"
    bad = folder / "broken.tum"
    bad.write_text("\n".join(lines) + "\n")
    return good, bad


def fill(page, token, file, method):
    page.fill("#token", token)
    page.select_option("#sequence", "Indoor06")
    page.fill("#method", method)
    page.select_option("#sensor", "OS0")
    page.set_input_files("#file", str(file))
    page.fill("#cpu_percent", "55")


def test_upload_through_the_form_then_find_it_ranked(browser, server, files):
    token = server.add_user("formuser")
    page = browser.new_page()
    page.goto(server.url + "/submit")
    fill(page, token, files[0], "BrowserSLAM")
    page.click("#submit")
    page.wait_for_url("**/submissions/*")
    mean = float(page.text_content("#ape-mean"))
    assert 0 < mean < 0.1
    assert page.locator("#error-over-time polyline").count() == 1 and page.locator("#xy-paths polyline.gt").count()
    page.goto(server.url + "/leaderboard?sequence=Indoor06")
    row = page.locator("#leaderboard tbody tr", has_text="BrowserSLAM")
    assert row.count() == 1
    means = [float(v) for v in page.eval_on_selector_all(
        "#leaderboard tbody tr", "rows => rows.map(r => r.dataset.ape_mean).filter(v => v !== '')")]
    expected_rank = sorted(means).index(pytest.approx(mean, abs=5e-4)) + 1
    assert int(row.locator("td.rank").text_content()) == expected_rank
    assert "formuser" in row.text_content() and f"{mean:.3f}" in row.text_content()
    page.close()


def test_form_shows_the_failing_line_next_to_the_file_field(browser, server, files):
    token = server.add_user("typo")
    page = browser.new_page()
    page.goto(server.url + "/submit")
    fill(page, token, files[1], "Typo")
    page.fill("#paper_url", "ftp://nowhere")
    page.click("#submit")
    page.wait_for_selector("#error-file")
    assert "broken.tum:8" in page.text_content("#error-file")
    assert "http" in page.text_content("#error-paper_url")
    row = page.locator("#file-errors tbody tr").first
    assert row.locator("td.line").text_content() == "8" and "zero" in row.text_content()
    assert page.input_value("#method") == "Typo"  # the rest of the form is kept
    page.close()


def test_leaderboard_without_and_with_javascript(browser, server):
    no_js = browser.new_context(java_script_enabled=False)
    page = no_js.new_page()
    page.goto(server.url + "/leaderboard?sequence=Indoor06")
    page.click("th[data-key=ram_mb] a")  # a plain link: the server sorts
    page.wait_for_url("**sort=ram_mb**")
    rams = page.eval_on_selector_all("#leaderboard tbody tr", "rows => rows.map(r => r.dataset.ram_mb)")
    numbers = [float(v) for v in rams if v]
    assert numbers == sorted(numbers) and len(numbers) >= 5
    page.select_option("select[name=modality]", "solid-state")
    page.click("form#filters button")
    page.wait_for_url("**modality=solid-state**")
    sensors = page.eval_on_selector_all("#leaderboard tbody tr", "rows => rows.map(r => r.dataset.sensor)")
    assert sensors and set(sensors) <= {"avia", "hori"}
    no_js.close()

    page = browser.new_page()
    page.goto(server.url + "/leaderboard?sequence=Indoor06")
    url = page.url
    ranks = page.eval_on_selector_all("#leaderboard tbody tr", RANKS)
    page.click("th[data-key=ape_std] a")
    page.click("th[data-key=ape_std] a")  # second click: descending, still without reloading
    stds = page.eval_on_selector_all("#leaderboard tbody tr", "rows => rows.map(r => r.dataset.ape_std)")
    values = [float(v) for v in stds if v]
    assert values == sorted(values, reverse=True)
    assert all(v for v in stds[: len(values)]) and not any(stds[len(values):])  # N/A last
    assert page.url != url and "order=desc" in page.url  # the address follows, for sharing
    after = page.eval_on_selector_all("#leaderboard tbody tr", RANKS)
    assert sorted(after) == sorted(ranks) and after != ranks  # re-ordered; every row keeps its rank
    page.close()
