"""The JSON API against a real `lidarbench serve` on a loopback port with a real SQLite file."""

from __future__ import annotations

import sqlite3
import subprocess

import httpx
import numpy as np
import pytest
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import parse_trajectory
from lidarbench.server.scoring import load_ground_truth
from lidarbench.server.seed import DEMO_RUNS, DemoRun, demo_trajectory
from lidarbench.web.viewer.links import Selection, parse_selection, viewer_link
from repo import REPO_ROOT
from test_server_support import LiveServer, upload, variant

VIEWER = "http://viewer.test:8080/"


@pytest.fixture(scope="module")
def manifest():
    return load_manifest()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("api") / "data",
                     env={"LIDARBENCH_DAILY_LIMIT": "4", "LIDARBENCH_MAX_UPLOAD_MB": "1",
                          "LIDARBENCH_VIEWER_URL": VIEWER})
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def tokens(server):
    return {name: server.add_user(name, admin=name == "admin") for name in ("alice", "bob", "carol", "admin")}


@pytest.fixture(scope="module")
def indoor06(manifest) -> str:
    return demo_trajectory(manifest, DEMO_RUNS[0])


def test_database_is_a_sqlite_file_in_wal_mode(server, tokens):
    db = server.data / "lidarbench.db"
    assert db.is_file()
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert {"users", "submissions", "jobs", "sequence_settings", "alembic_version"} <= {
            r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        hashes = [r[0] for r in con.execute("SELECT token_hash FROM users")]
    assert tokens["alice"] not in hashes and len(hashes) == 4  # only hashes are stored


def test_sequences_come_from_the_manifest_with_local_artifacts(server, manifest):
    seq_dir = server.data / "sequences" / "Indoor06"
    (seq_dir / "jobs" / "3").mkdir(parents=True)
    (seq_dir / "indoor06.bag").write_bytes(b"#ROSBAG V2.0\n")
    (seq_dir / "jobs" / "3" / "prior_map.pcd").write_text("# .PCD v0.7\n")
    with server.client() as c:
        listed = c.get("/api/sequences").json()
        assert [s["name"] for s in listed] == [s.name for s in manifest.sequences]
        one = c.get("/api/sequences/indoor06").json()
        no_gt = c.get("/api/sequences/Forest03").json()
    assert one["bags"] == ["indoor06.bag"] and one["maps"] == ["jobs/3/prior_map.pcd"]
    assert one["scorable"] and one["environment"] == "indoor" and not one["hidden_ground_truth"]
    assert not no_gt["scorable"] and no_gt["bags"] == []
    with server.client() as c:
        page = c.get("/sequences").text
    assert "indoor06.bag" in page and "/api/sequences/Indoor06/groundtruth" in page


def test_upload_is_scored_like_the_evaluation_with_the_sensor_extrinsic(server, tokens, manifest):
    run = DemoRun("Indoor07", "ScoreCheck", "Avia", 0.01, 0.001, 0.02, 0.004, 80.0, 300.0, 10.0)
    text = demo_trajectory(manifest, run)
    with server.client(tokens["alice"]) as c:
        r = upload(c, text, "check.tum", sequence="indoor07", method="ScoreCheck", sensor="avia",
                   cpu_percent="80", ram_mb="300", pose_rate_hz="10", platform="Intel PC",
                   paper_url="https://example.org/paper")
        assert r.status_code == 201, r.text
        sub = r.json()
        full = c.get(f"/api/submissions/{sub['id']}/score").json()
    _, gt = load_ground_truth(manifest, "Indoor07")
    est = parse_trajectory(text.encode(), "check.tum").trajectory
    expected = evaluate_ape(gt, est, ApeConfig(align="se3", extrinsic=manifest.extrinsic("Avia").matrix()))
    assert sub["sequence"] == "Indoor07" and sub["sensor"] == "Avia" and sub["format"] == "tum"
    assert sub["ape_mean"] == pytest.approx(expected.stats["mean"], rel=1e-12)
    assert sub["ape_std"] == pytest.approx(expected.stats["std"], rel=1e-12)
    assert sub["ape_rmse"] == pytest.approx(expected.stats["rmse"], rel=1e-12)
    assert sub["matched"] == expected.matched and not sub["diverged"]
    assert sub["gt_file"] == manifest.sequence("Indoor07").ground_truth.files[0].path
    assert sub["viewer_url"] == viewer_link(VIEWER, "Indoor07", [sub["id"]], view="Compare")
    assert parse_selection(sub["viewer_url"].split("/", 3)[3].split("ws://viewer.test:8080", 1)[1]) == Selection(
        "Indoor07", (sub["id"],), "Compare")
    assert len(full["errors"]) == expected.matched
    np.testing.assert_allclose(full["errors"], expected.errors)
    # without the extrinsic the lever arm of the Avia is left in: a different (worse) score
    wrong = evaluate_ape(gt, est, ApeConfig(align="se3"))
    assert wrong.stats["mean"] != pytest.approx(sub["ape_mean"], rel=1e-6)


def test_raw_file_is_stored_as_uploaded(server, tokens, indoor06):
    with server.client(tokens["alice"]) as c:
        sub = upload(c, variant(indoor06, 1), "raw.tum").json()
        raw = c.get(f"/api/submissions/{sub['id']}/file")
    assert raw.status_code == 200 and raw.content == variant(indoor06, 1).encode()


def test_malformed_file_is_rejected_with_the_failing_line(server, tokens, indoor06):
    lines = indoor06.splitlines()
    lines[5] = lines[5].replace(" ", " x", 1)  # line 6 of the file
    with server.client(tokens["carol"]) as c:
        before = c.get("/api/users/me").json()["submissions_today"]
        r = upload(c, "\n".join(lines) + "\n", "bad.tum")
        after = c.get("/api/users/me").json()["submissions_today"]
    assert r.status_code == 422, r.text
    body = r.json()
    assert "bad.tum:6" in body["detail"]
    line_errors = [e for e in body["errors"] if e.get("line") == 6]
    assert line_errors and line_errors[0]["text"] == lines[5]
    assert after == before  # rejected uploads do not count against the limit


@pytest.mark.parametrize(("fields", "field", "words"), [
    ({"sequence": "Indoor99"}, "sequence", "unknown sequence"),
    ({"sequence": "Forest03"}, "sequence", "no ground truth"),
    ({"sensor": "L515"}, "sensor", "unknown lidar"),
    ({"frame": "map"}, "frame", "sensor"),
    ({"format": "ply"}, "format", "unknown format"),
    ({"paper_url": "javascript:alert(1)"}, "paper_url", "http"),
    ({"cpu_percent": "lots"}, "cpu_percent", "number"),
    ({"method": ""}, "method", "required"),
])
def test_bad_fields_are_named_in_a_422(server, tokens, indoor06, fields, field, words):
    with server.client(tokens["carol"]) as c:
        r = upload(c, indoor06, **fields)
    assert r.status_code == 422, r.text
    messages = {e["field"]: e["message"] for e in r.json()["errors"]}
    assert field in messages and words in messages[field].lower(), messages


def test_unscorable_pairing_is_a_422_not_a_500(server, tokens, manifest, indoor06):
    shifted = "\n".join(" ".join([str(float(ln.split()[0]) + 1e6), *ln.split()[1:]])
                        for ln in indoor06.splitlines() if not ln.startswith("#"))
    with server.client(tokens["carol"]) as c:
        r = upload(c, shifted, "late.tum")
    assert r.status_code == 422 and "match" in r.text.lower(), r.text


def test_too_large_uploads_get_413(server, tokens):
    big = b"0 0 0 0 0 0 0 1\n" * (2 * 1024 * 1024 // 16)
    with server.client(tokens["carol"]) as c:
        r = upload(c, big, "big.tum")
        assert r.status_code == 413 and "1 MB" in r.json()["detail"]

        def chunks():  # a valid multipart body without Content-Length: the limit must hold for streams too
            yield (b'--BOUNDARY\r\nContent-Disposition: form-data; name="file"; filename="big.tum"\r\n'
                   b"Content-Type: text/plain\r\n\r\n")
            for _ in range(64):
                yield b"0 0 0 0 0 0 0 1\n" * 4096
            yield b"\r\n--BOUNDARY--\r\n"

        r = c.post("/api/submissions", content=chunks(),
                   headers={"Content-Type": "multipart/form-data; boundary=BOUNDARY"})
        assert r.status_code == 413, r.text


def test_authentication_is_required_to_submit(server, indoor06):
    with server.client() as c:
        assert upload(c, indoor06).status_code == 401
    with server.client("lb_not-a-token") as c:
        r = upload(c, indoor06)
        assert r.status_code == 401 and "not valid" in r.json()["detail"]


def test_owners_and_admins_only(server, tokens, indoor06):
    with server.client(tokens["alice"]) as alice, server.client(tokens["bob"]) as bob, \
            server.client(tokens["admin"]) as admin:
        sub = upload(alice, variant(indoor06, 2), method="OwnedByAlice").json()
        sid = sub["id"]
        assert bob.patch(f"/api/submissions/{sid}", json={"method": "Stolen"}).status_code == 403
        assert bob.delete(f"/api/submissions/{sid}").status_code == 403
        assert bob.get(f"/api/submissions/{sid}/file").status_code == 403
        assert sid not in [s["id"] for s in bob.get("/api/submissions").json()]
        assert sid in [s["id"] for s in alice.get("/api/submissions").json()]
        r = alice.patch(f"/api/submissions/{sid}", json={"method": "AliceSLAM", "code_url": "https://git.example"})
        assert r.status_code == 200 and r.json()["method"] == "AliceSLAM"
        assert alice.patch(f"/api/submissions/{sid}", json={"method": None}).status_code == 422
        assert alice.patch(f"/api/submissions/{sid}", json={"ape_mean": 0.0}).status_code == 422
        assert sid in [s["id"] for s in admin.get("/api/submissions?all=true").json()]
        assert admin.delete(f"/api/submissions/{sid}").status_code == 204  # moderation
        assert alice.get(f"/api/submissions/{sid}").status_code == 404
        board = alice.get("/api/leaderboard?sequence=Indoor06").json()
        assert sid not in [row["submission_id"] for row in board["rows"]]


def test_daily_limit_gives_429_and_deleting_does_not_reset_it(server, tokens, indoor06):
    with server.client(tokens["bob"]) as bob:
        used = bob.get("/api/users/me").json()["submissions_today"]
        ids = []
        for i in range(4 - used):
            r = upload(bob, variant(indoor06, 10 + i), method=f"Bob{i}")
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        assert bob.delete(f"/api/submissions/{ids[0]}").status_code == 204
        r = upload(bob, indoor06, method="OneTooMany")
        assert r.status_code == 429
        assert "daily submission limit" in r.json()["detail"] and "UTC" in r.json()["detail"]
    with server.client(tokens["admin"]) as admin:  # admins are not limited
        for _ in range(5):
            assert upload(admin, variant(indoor06, 20 + _), method="AdminRuns").status_code == 201


def test_diverged_run_is_na_on_the_leaderboard(server, tokens, manifest, indoor06):
    lines = [ln for ln in indoor06.splitlines() if not ln.startswith("#")]
    short = "\n".join(lines[: len(lines) // 4])  # a run that stopped after a quarter of the sequence
    with server.client(tokens["carol"]) as c:
        sub = upload(c, short, method="Crashed", sensor="Velo").json()
        board = c.get("/api/leaderboard?sequence=Indoor06").json()
        page = c.get("/leaderboard?sequence=Indoor06").text
    assert sub["diverged"] and "coverage" in sub["diverged_reason"] and sub["ape_mean"] is None
    row = next(r for r in board["rows"] if r["submission_id"] == sub["id"])
    assert row["ape_mean"] is None and row["diverged"] == 1
    assert board["rows"][-1]["ape_mean"] is None  # N/A rows last
    assert "Crashed" in page and "N/A" in page


def test_leaderboard_ranks_published_and_submitted_rows(server, tokens):
    with server.client() as c:
        board = c.get("/api/leaderboard", params={"sequence": "Indoor06"}).json()
        by_std = c.get("/api/leaderboard", params={"sequence": "Indoor06", "sort": "ape_std", "order": "desc"}).json()
        solid = c.get("/api/leaderboard", params={"sequence": "Indoor06", "modality": "solid-state"}).json()
        forest = c.get("/api/leaderboard", params={"environment": "forest"}).json()
        overall = c.get("/api/leaderboard").json()
    published = [r for r in board["rows"] if r["source"] == "published"]
    assert len(published) == 10 and all(r["page_url"] is None for r in published)
    flio_os0 = next(r for r in published if r["method"] == "FAST-LIO" and r["sensor"] == "OS0")
    assert (flio_os0["ape_mean"], flio_os0["ape_std"], flio_os0["cpu_percent"]) == (0.015, 0.006, 79.4)
    means = [r["ape_mean"] for r in board["rows"] if r["ape_mean"] is not None]
    assert means == sorted(means)
    best = min(means)
    assert all(("ape_mean" in r["bold"]) == (r["ape_mean"] == best) for r in board["rows"])
    stds = [r["ape_std"] for r in by_std["rows"] if r["ape_std"] is not None]
    assert stds == sorted(stds, reverse=True)
    assert {r["modality"] for r in solid["rows"]} == {"solid-state"}
    assert forest["sequences"] == ["Forest01", "Forest02"]
    flio = next(r for r in forest["rows"] if r["method"] == "FAST-LIO" and r["sensor"] == "OS0")
    assert flio["sequences"] == 2 and flio["ape_mean"] == pytest.approx((0.138 + 0.127) / 2)
    velo = next(r for r in overall["rows"] if r["method"] == "FAST-LIO" and r["sensor"] == "Velo")
    table = (REPO_ROOT / "data/tiers/paper_table3_ape.csv").read_text().splitlines()
    na = [ln for ln in table if ln.split(",")[1:3] == ["FLIO", "Velo"] and ln.endswith("NA,NA")]
    assert velo["diverged"] == len(na) == 3 and velo["sequences"] == 9
    assert velo["ape_mean"] == pytest.approx((0.072 + 0.093 + 0.472 + 0.698 + 0.911 + 1.001) / 6)
    subs = [r for r in board["rows"] if r["source"] == "submission"]
    assert subs and all(r["page_url"] == f"/submissions/{r['submission_id']}" for r in subs)
    assert all(r["viewer_url"] == viewer_link(VIEWER, "Indoor06", [r["submission_id"]], view="Compare")
               for r in subs)


def test_leaderboard_html_works_without_javascript(server):
    with server.client() as c:
        page = c.get("/leaderboard", params={"sequence": "Indoor06", "sort": "ape_std", "order": "desc"})
        bad = c.get("/leaderboard", params={"modality": "optical"}, headers={"Accept": "text/html"})
    assert page.status_code == 200
    html = page.text
    assert "published" in html and "<b>0.015</b>" in html and 'href="/leaderboard?' in html
    assert 'class="viewer"' in html and "sorted-desc" in html
    assert bad.status_code == 422 and "modality" in bad.text and "solid-state" in bad.text and "<html" in bad.text


def test_openapi_docs(server):
    with server.client() as c:
        assert c.get("/docs").status_code == 200
        spec = c.get("/openapi.json").json()
    for path in ("/api/submissions", "/api/leaderboard", "/api/jobs/{job_id}/rerun", "/api/sequences/{name}"):
        assert path in spec["paths"]


BAD_REQUESTS = [
    ("GET", "/api/submissions/abc", {}), ("GET", "/api/submissions/-1", {}),
    ("GET", "/api/submissions/99999999999999999999999", {}), ("GET", "/submissions/0", {}),
    ("GET", "/api/sequences/NoSuch", {}), ("GET", "/api/sequences/Forest03/groundtruth", {}),
    ("GET", "/api/leaderboard?sequence=Nope", {}), ("GET", "/api/leaderboard?sort=drop%20table", {}),
    ("GET", "/api/leaderboard?platform=Cray", {}), ("GET", "/leaderboard?order=sideways", {}),
    ("POST", "/api/submissions", {"json": {"sequence": "Indoor06"}}),
    ("POST", "/api/submissions", {"content": b"\x00\xff" * 100,
                                  "headers": {"Content-Type": "application/octet-stream"}}),
    ("POST", "/api/submissions", {"content": b"--x\r\ngarbage",
                                  "headers": {"Content-Type": "multipart/form-data; boundary=x"}}),
    ("POST", "/api/submissions", {"data": {"sequence": "Indoor06", "method": "m", "sensor": "OS0"},
                                  "files": {"file": ("a.tum", b"\x89PNG\r\n\x1a\n\x00\x00binary", "image/png")}}),
    ("POST", "/api/submissions", {"data": {"sequence": "Indoor06", "method": "m", "sensor": "OS0"},
                                  "files": {"file": ("empty.tum", b"", "text/plain")}}),
    ("POST", "/api/submissions", {"data": {"sequence": "Indoor06", "method": "m", "sensor": "OS0"},
                                  "files": {"file": ("one.tum", b"1 0 0 0 0 0 0 1\n", "text/plain")}}),
    ("POST", "/api/submissions", {"data": {"sequence": "Indoor06", "method": "m" * 500, "sensor": "OS0"},
                                  "files": {"file": ("a.tum", b"1 0 0 0 0 0 0 1\n", "text/plain")}}),
    ("POST", "/api/submissions", {"data": {"sequence": "Indoor06", "method": "m", "sensor": "OS0", "ram_mb": "-5"},
                                  "files": {"file": ("a.tum", b"1 0 0 0 0 0 0 1\n", "text/plain")}}),
    ("POST", "/api/submissions", {"data": {"sequence": "Indoor06", "method": "m", "sensor": "OS0",
                                           "cpu_percent": "nan"},
                                  "files": {"file": ("a.tum", b"1 0 0 0 0 0 0 1\n", "text/plain")}}),
    ("PATCH", "/api/submissions/1", {"content": b"{not json", "headers": {"Content-Type": "application/json"}}),
    ("PATCH", "/api/sequences/Indoor06", {"json": {"hidden_ground_truth": True}}),
    ("DELETE", "/api/sequences/Indoor06", {}), ("PUT", "/api/leaderboard", {}),
    ("GET", "/api/jobs/12345", {}), ("POST", "/api/jobs", {"json": {"kind": "teleport"}}),
    ("POST", "/api/jobs", {"json": {"kind": "score", "params": {"submission_id": "x"}}}),
    ("POST", "/api/jobs", {"json": {"kind": "build-map"}}),
    ("POST", "/api/jobs/abc/cancel", {}), ("POST", "/api/jobs/999/rerun", {}),
    ("GET", "/no/such/page", {}), ("GET", "/static/../server/settings.py", {}),
    ("POST", "/submit", {"data": {"sequence": "Indoor06"}}),
    ("POST", "/login", {"data": {"token": "nope"}}), ("POST", "/submissions/1/delete", {}),
]


@pytest.mark.parametrize(("method", "path", "kwargs"), BAD_REQUESTS, ids=[f"{m} {p}" for m, p, _ in BAD_REQUESTS])
def test_bad_requests_get_a_4xx_with_a_message(server, tokens, method, path, kwargs):
    token = None if path.startswith("/api/sequences/Indoor06") else tokens["carol"]
    with server.client(token) as c:
        r = c.request(method, path, **kwargs)
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:500])
    if r.headers.get("content-type", "").startswith("application/json"):
        assert len(r.json()["detail"]) > 10


def test_server_log_has_no_tracebacks(server):
    with server.client() as c:  # flush anything pending
        c.get("/api/sequences")
    assert "Traceback" not in server.log()


def test_cli_user_add_refuses_duplicates(server):
    with pytest.raises(subprocess.CalledProcessError) as failed:
        server.add_user("alice")
    assert "already exists" in failed.value.stderr
    with httpx.Client(base_url=server.url) as c:
        assert c.get("/api/users/me").status_code == 401
