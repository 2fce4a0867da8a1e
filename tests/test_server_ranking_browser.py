"""Headless Chromium against the real server (issue 14): the ranking cannot be gamed from the pages (a
one-sequence upload is not ranked above a full-coverage row, ground-truth re-uploads and duplicates are
refused), ranks survive sorting, filters apply on change, the submit page suggests the sequence from the
file's stamps, a running job's row updates without touching the start form, and /docs renders offline.

With LIDARBENCH_SHOTS=DIR the last test also writes screenshots of the main pages at 1280 and 390 px."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.seed import DemoRun, demo_trajectory
from test_server_support import STEPS_KIND, LiveServer, wait_job

pytestmark = [pytest.mark.browser, pytest.mark.slow]
# A good Indoor06 run (about 2 cm APE): better than the whole published field on that sequence.
GOOD = DemoRun("Indoor06", "OneShot", "OS0", 0.002, 0.0002, 0.008, 0.004, 40.0, 200.0, 10.0)


def log_in(context, server, token: str) -> None:
    """Through the login form: the cookie holds a server-side session, never the token itself."""
    page = context.new_page()
    page.goto(server.url + "/login")
    page.fill("input[name=token]", token)
    with page.expect_navigation():
        page.click("form button[type=submit], form input[type=submit]")
    page.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    env = {"LIDARBENCH_EXTRA_JOB_KINDS": STEPS_KIND, "LIDARBENCH_DAILY_LIMIT": "0"}
    srv = LiveServer(tmp_path_factory.mktemp("ranking") / "data", env=env).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def tokens(server):
    return {"alice": server.add_user("alice"), "bob": server.add_user("bob"),
            "root": server.add_user("root", admin=True)}


@pytest.fixture(scope="module")
def files(tmp_path_factory, server):
    folder = tmp_path_factory.mktemp("files")
    good = folder / "oneshot_indoor06.tum"
    good.write_text(demo_trajectory(load_manifest(), GOOD))
    gt = folder / "indoor06_groundtruth.tum"
    with server.client() as c:
        gt.write_text(c.get("/api/sequences/Indoor06/groundtruth").text)
    return {"good": good, "gt": gt}


def submit(page, server, token, file, method, frame="sensor"):
    page.goto(server.url + "/submit")
    page.fill("#token", token)
    page.set_input_files("#file", str(file))
    page.wait_for_function("document.getElementById('sequence').value !== ''")  # the suggestion arrived
    page.fill("#method", method)
    page.select_option("#frame", frame)
    page.click("#submit")


def ranks_by_row(page) -> dict[str, str]:
    return dict(page.eval_on_selector_all("#leaderboard tbody tr[data-method]", """rows => rows.map(r =>
        [r.dataset.method + '|' + r.dataset.sensor + '|' + r.dataset.user,
         r.querySelector('td.rank').textContent.trim()])"""))


def test_submit_page_suggests_the_sequence_from_the_files_stamps(browser, server, files):
    page = browser.new_page()
    page.goto(server.url + "/submit")
    assert page.input_value("#sequence") == ""  # nothing picked yet
    page.set_input_files("#file", str(files["good"]))
    page.wait_for_function("document.getElementById('sequence').value !== ''")
    assert page.input_value("#sequence") == "Indoor06"
    assert "Indoor06" in page.text_content("#suggestion") and "time stamps" in page.text_content("#suggestion")
    assert "also logs this browser in" in page.text_content("#token-note")
    page.close()


def test_one_sequence_upload_is_not_ranked_above_full_coverage_rows(browser, server, tokens, files):
    page = browser.new_page()
    submit(page, server, tokens["alice"], files["good"], "OneShot")
    page.wait_for_url("**/submissions/*")
    mean = float(page.text_content("#ape-mean"))
    page.goto(server.url + "/leaderboard?sequence=Indoor06")
    assert page.text_content("#leaderboard tbody tr[data-method=oneshot] td.rank").strip().isdigit()  # ranked there
    page.goto(server.url + "/leaderboard")
    assert "Forest01" in page.text_content("#benchmark-set") and "9 sequences" in page.text_content("#benchmark-set")
    row = page.locator("#leaderboard tbody tr[data-method=oneshot]")
    assert row.locator("td.rank").text_content().strip() == "–" and "1 of 9 sequences" in row.text_content()
    ranked = page.eval_on_selector_all("#leaderboard tbody tr[data-method]", "rows => rows.map(r => r.dataset.rank)")
    position = page.eval_on_selector_all("#leaderboard tbody tr[data-method]",
                                         "rows => rows.findIndex(r => r.dataset.method === 'oneshot')")
    assert ranked[0] == "1" and all(r for r in ranked[:position])  # every row above it is ranked
    full = page.locator("#leaderboard tbody tr[data-rank='1']").first
    assert float(full.get_attribute("data-ape_mean")) > mean  # ranked first despite a worse mean
    page.close()


def test_ground_truth_reupload_is_refused(browser, server, tokens, files):
    page = browser.new_page()
    submit(page, server, tokens["bob"], files["gt"], "Oracle", frame="base_link")
    page.wait_for_selector("#error-file")
    message = page.text_content("#error-file")
    assert "reproduces the ground truth" in message and "mm" in message
    page.goto(server.url + "/leaderboard?sequence=Indoor06")
    assert page.locator("#leaderboard tbody tr[data-method=oracle]").count() == 0
    page.close()


def test_duplicate_is_refused_with_a_link_to_the_existing_submission(browser, server, tokens, files):
    page = browser.new_page()
    with server.client(tokens["alice"]) as c:
        existing = [s for s in c.get("/api/submissions").json() if s["method"] == "OneShot"]
    if not existing:  # run alone: make the first upload here
        submit(page, server, tokens["alice"], files["good"], "OneShot")
        page.wait_for_url("**/submissions/*")
        with server.client(tokens["alice"]) as c:
            existing = [s for s in c.get("/api/submissions").json() if s["method"] == "OneShot"]
    submit(page, server, tokens["bob"], files["good"], "RenamedCopy")
    page.wait_for_selector("#duplicate-link")
    assert page.get_attribute("#duplicate-link", "href") == f"/submissions/{existing[0]['id']}"
    assert "already submitted" in page.text_content("#error-file")
    with server.client(tokens["bob"]) as c:  # the API says 409 with the same link
        r = c.post("/api/submissions", data={"sequence": "Indoor06", "method": "ApiCopy", "sensor": "OS0"},
                   files={"file": ("copy.tum", files["good"].read_bytes(), "text/plain")})
    assert r.status_code == 409 and r.json()["errors"][0]["submission_url"] == f"/submissions/{existing[0]['id']}"
    page.close()


def test_sorting_by_cpu_keeps_the_ranks(browser, server):
    page = browser.new_page()
    page.goto(server.url + "/leaderboard")
    before = ranks_by_row(page)
    order_before = list(before)
    page.click("th[data-key=cpu_percent] a")
    cpus = [float(v) for v in page.eval_on_selector_all("#leaderboard tbody tr[data-method]",
                                                         "rows => rows.map(r => r.dataset.cpu_percent)") if v]
    assert cpus == sorted(cpus) and len(cpus) > 5
    after = ranks_by_row(page)
    assert after == before and list(after) != order_before  # re-ordered, not renumbered
    assert "sort=cpu_percent" in page.url
    page.close()


def test_filters_apply_on_change(browser, server):
    page = browser.new_page()
    page.goto(server.url + "/leaderboard")
    assert not page.is_visible("form#filters button.apply")  # with JavaScript the button is not needed
    page.select_option("select[name=modality]", "solid-state")
    page.wait_for_url("**modality=solid-state**")
    sensors = page.eval_on_selector_all("#leaderboard tbody tr[data-method]", "rows => rows.map(r => r.dataset.sensor)")
    assert sensors and set(sensors) <= {"avia", "hori"}
    page.select_option("select[name=environment]", "forest")
    page.wait_for_url("**environment=forest**")
    assert "modality=solid-state" in page.url and "2 sequences" in page.text_content("#benchmark-set")
    page.close()


def test_running_job_updates_in_place_without_losing_the_form(browser, server, tokens):
    context = browser.new_context()
    log_in(context, server, tokens["root"])
    page = context.new_page()
    with server.client(tokens["root"]) as c:
        first = c.post("/api/jobs", json={"kind": "steps", "sequence": "Indoor06",
                                          "params": {"steps": 80, "step_s": 0.1}}).json()
        wait_job(c, first["id"], ("running",))
        page.goto(server.url + "/jobs")
        page.evaluate("window.__notReloaded = true")
        page.fill("#start-score input[name='param.submission_id']", "12345")  # half-filled, not submitted
        row = page.locator(f"#jobs tr[data-job-id='{first['id']}']")
        page.wait_for_function(f"document.querySelector(\"#jobs tr[data-job-id='{first['id']}'] details\") !== null")
        row.locator("details summary").click()  # open the log
        shown = row.locator(".pct").text_content()
        page.wait_for_function(f"""() => {{
            const r = document.querySelector("#jobs tr[data-job-id='{first['id']}']");
            return r.querySelector('.pct').textContent !== {shown!r}; }}""", timeout=20000)
        second = c.post("/api/jobs", json={"kind": "steps", "params": {"steps": 5, "step_s": 0.05}}).json()
        page.wait_for_selector(f"#jobs tr[data-job-id='{second['id']}']", timeout=20000)  # a new job appears
        assert page.evaluate("window.__notReloaded") is True
        assert page.input_value("#start-score input[name='param.submission_id']") == "12345"
        assert row.locator("details").get_attribute("open") is not None
        c.post(f"/api/jobs/{first['id']}/cancel")
        page.wait_for_function(f"""() => document.querySelector("#jobs tr[data-job-id='{first['id']}'] td.status")
            .textContent.startsWith('cancelled')""", timeout=30000)
        assert page.input_value("#start-score input[name='param.submission_id']") == "12345"
    context.close()


def test_job_with_missing_inputs_is_refused_on_the_form(browser, server, tokens):
    context = browser.new_context()
    log_in(context, server, tokens["root"])
    page = context.new_page()
    page.goto(server.url + "/jobs")
    page.select_option("#start-build-map select[name=sequence]", "Indoor06")
    with page.expect_response(lambda r: r.request.method == "POST") as response:
        page.click("#start-build-map button[type=submit]")
    assert response.value.status == 422
    assert "has none" in page.text_content("#job-error") and "bag" in page.text_content("#job-error")
    context.close()
    context = browser.new_context()  # a non-admin is told who starts jobs
    log_in(context, server, tokens["bob"])
    page = context.new_page()
    page.goto(server.url + "/jobs")
    assert "root" in page.text_content("#who-starts") and page.locator("form.job-form").count() == 0
    context.close()


def test_docs_and_redoc_render_with_the_network_blocked(browser, server):
    context = browser.new_context()
    outside: list[str] = []

    def only_loopback(route):
        if route.request.url.startswith(server.url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    context.route("**/*", only_loopback)
    page = context.new_page()
    page.goto(server.url + "/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30000)
    assert "lidarbench" in page.text_content(".swagger-ui .info .title")
    assert page.locator(".opblock").count() > 10  # the operations are drawn from /openapi.json
    page.goto(server.url + "/redoc")
    page.wait_for_selector("h1", timeout=30000)
    assert "lidarbench" in page.text_content("h1")
    assert not outside, outside
    with server.client() as c:
        icon = c.get("/favicon.ico")
    assert icon.status_code == 200 and icon.headers["content-type"].startswith("image/svg")
    context.close()


def test_screenshots(browser, server, tokens):
    """Screenshots of the leaderboard, a method page, a submission page and the jobs page at 1280 and 390 px,
    for a person to look at (only with LIDARBENCH_SHOTS=DIR)."""
    target = os.environ.get("LIDARBENCH_SHOTS")
    if not target:
        pytest.skip("set LIDARBENCH_SHOTS=DIR to write screenshots")
    with server.client(tokens["alice"]) as c:
        subs = c.get("/api/submissions").json()
    pages = {"leaderboard": "/leaderboard", "method": "/methods/FAST-LIO", "jobs": "/jobs"}
    if subs:
        pages["submission"] = subs[0]["page_url"]
    Path(target).mkdir(parents=True, exist_ok=True)
    for width, height in ((1280, 900), (390, 844)):
        context = browser.new_context(viewport={"width": width, "height": height})
        log_in(context, server, tokens["root"])
        page = context.new_page()
        for name, path in pages.items():
            page.goto(server.url + path)
            if name == "submission":
                page.wait_for_selector("#top-view[data-ready='1']", timeout=20000)
            page.screenshot(path=str(Path(target) / f"{name}-{width}.png"), full_page=True)
        context.close()
