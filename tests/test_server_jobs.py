"""Jobs through the real server: worker processes, progress and log tail, cancel, restart recovery."""

from __future__ import annotations

import time

import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.seed import DEMO_RUNS, demo_trajectory
from test_server_support import STEPS_KIND, LiveServer, pid_alive, upload, wait_job

ENV = {"LIDARBENCH_EXTRA_JOB_KINDS": STEPS_KIND, "LIDARBENCH_CANCEL_GRACE_S": "1.5"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("jobs") / "data", env=ENV)
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def admin(server):
    return server.add_user("root", admin=True)


def start(client, **params):
    r = client.post("/api/jobs", json={"kind": "steps", "sequence": "Indoor06", "params": params})
    assert r.status_code == 202, r.text
    return r.json()


def test_job_reports_progress_and_log_while_the_api_stays_responsive(server, admin):
    with server.client(admin) as c:
        job = start(c, steps=30, step_s=0.1)
        seen = []
        while (j := c.get(f"/api/jobs/{job['id']}").json())["status"] in ("queued", "starting", "running"):
            if j["status"] == "running":
                seen.append((j["progress"], j["log_tail"]))
                assert c.get("/api/leaderboard?sequence=Indoor06").status_code == 200
            time.sleep(0.1)
        done = j
    assert done["status"] == "succeeded" and done["progress"] == 100.0 and done["result"] == {"steps": 30}
    middle = [p for p, _ in seen if 0 < p < 100]
    assert middle and middle == sorted(middle)
    assert any("step " in tail for _, tail in seen)
    assert "step 30" in done["log_tail"]
    artifacts = server.data / "sequences" / "Indoor06" / "jobs" / str(job["id"])
    assert done["artifacts_dir"] == str(artifacts.resolve())
    assert (artifacts / "done.txt").read_text() == "30 steps\n" and "step 30" in (artifacts / "job.log").read_text()


def test_cancel_a_cooperative_job_and_a_stubborn_one(server, admin):
    with server.client(admin) as c:
        polite = start(c, steps=200, step_s=0.05)
        wait_job(c, polite["id"], ("running",))
        assert c.post(f"/api/jobs/{polite['id']}/cancel").json()["cancel_requested"]
        assert wait_job(c, polite["id"], ("cancelled", "succeeded", "failed"))["status"] == "cancelled"
        stubborn = start(c, steps=200, step_s=0.05, ignore_cancel=True)
        running = wait_job(c, stubborn["id"], ("running",))
        c.post(f"/api/jobs/{stubborn['id']}/cancel")
        ended = wait_job(c, stubborn["id"], ("cancelled", "succeeded", "failed"), timeout=20)
        assert ended["status"] == "cancelled" and "terminated" in ended["error"]
        assert running["pid"] and not pid_alive(running["pid"])
        assert c.post(f"/api/jobs/{stubborn['id']}/cancel").status_code == 409  # already finished


def test_queued_jobs_wait_for_the_worker_and_can_be_cancelled(server, admin):
    with server.client(admin) as c:
        first = start(c, steps=20, step_s=0.1)
        second = start(c, steps=1)
        assert c.get(f"/api/jobs/{second['id']}").json()["status"] == "queued"  # one worker by default
        assert c.post(f"/api/jobs/{second['id']}/cancel").json()["status"] == "cancelled"
        assert wait_job(c, first["id"], ("succeeded",))["status"] == "succeeded"
        assert c.get(f"/api/jobs/{second['id']}").json()["started_at"] is None


def test_failing_job_records_the_error(server, admin):
    with server.client(admin) as c:
        job = start(c, fail=True)
        done = wait_job(c, job["id"], ("failed", "succeeded"))
    assert done["status"] == "failed" and "asked to fail" in done["error"] and "Traceback" in done["log_tail"]


def test_jobs_need_an_admin_and_a_known_kind(server, admin):
    user = server.add_user("plain")
    with server.client(user) as c:
        assert c.post("/api/jobs", json={"kind": "steps"}).status_code == 403
    with server.client(admin) as c:
        r = c.post("/api/jobs", json={"kind": "fly"})
        assert r.status_code == 422 and "known:" in r.json()["detail"]
        kinds = {k["name"]: k for k in c.get("/api/jobs/kinds").json()}
    assert {"score", "build-map", "localize", "groundtruth", "calibrate", "steps"} <= set(kinds)
    assert kinds["score"]["available"] and kinds["steps"]["available"]
    for name in ("build-map", "localize", "groundtruth", "calibrate"):
        assert kinds[name]["available"] or kinds[name]["unavailable_reason"]


def test_score_job_rescores_submissions_in_a_worker(server, admin):
    text = demo_trajectory(load_manifest(), DEMO_RUNS[0])
    with server.client(admin) as c:
        sub = upload(c, text).json()
        r = c.post("/api/jobs", json={"kind": "score", "sequence": "Indoor06"})
        done = wait_job(c, r.json()["id"], ("succeeded", "failed"))
        again = c.get(f"/api/submissions/{sub['id']}").json()
    assert done["status"] == "succeeded" and done["result"]["scored"] == [sub["id"]]
    assert again["ape_mean"] == sub["ape_mean"]


def test_server_killed_during_a_job_marks_it_interrupted_and_it_can_be_rerun(tmp_path):
    server = LiveServer(tmp_path / "data", env=ENV).start()
    try:
        _kill_and_restart(server, server.add_user("root", admin=True))
    finally:
        server.stop()


def _kill_and_restart(server, admin):
    with server.client(admin) as c:
        job = start(c, steps=300, step_s=0.05)
        running = wait_job(c, job["id"], ("running",))
        while c.get(f"/api/jobs/{job['id']}").json()["progress"] <= 0:
            time.sleep(0.05)
        worker_pid = c.get(f"/api/jobs/{job['id']}").json()["pid"]
    assert running["status"] == "running" and pid_alive(worker_pid)
    server.kill()
    deadline = time.monotonic() + 10
    while pid_alive(worker_pid) and time.monotonic() < deadline:  # the orphaned worker notices and exits
        time.sleep(0.1)
    assert not pid_alive(worker_pid)
    server.start()
    with server.client(admin) as c:
        after = c.get(f"/api/jobs/{job['id']}").json()
        assert after["status"] == "interrupted" and "rerun" in after["error"]
        assert 0 < after["progress"] < 100
        rerun = c.post(f"/api/jobs/{job['id']}/rerun")
        assert rerun.status_code == 202, rerun.text
        new = rerun.json()
        assert new["rerun_of"] == job["id"] and new["params"] == job["params"]
        c.post(f"/api/jobs/{new['id']}/cancel")  # it runs; no need to wait 15 s for it
        assert wait_job(c, new["id"], ("cancelled", "succeeded"))["status"] == "cancelled"
        assert c.get(f"/api/jobs/{job['id']}").json()["status"] == "interrupted"  # the record stays


def test_jobs_page_shows_progress_and_takes_actions_without_javascript(server, admin):
    with server.client(admin) as c:
        r = c.post("/jobs", data={"kind": "steps", "sequence": "Indoor06", "params": '{"steps": 40, "step_s": 0.05}'})
        assert r.status_code == 303
        job = c.get("/api/jobs").json()[0]
        wait_job(c, job["id"], ("running",))
        page = c.get("/jobs").text
        assert 'http-equiv="refresh"' in page and "<progress" in page and f"/jobs/{job['id']}/cancel" in page
        assert c.post(f"/jobs/{job['id']}/cancel").status_code == 303
        assert wait_job(c, job["id"], ("cancelled", "succeeded"))["status"] == "cancelled"
        assert c.post(f"/jobs/{job['id']}/rerun").status_code == 303
        bad = c.post("/jobs", data={"kind": "steps", "params": "{oops"}, headers={"Accept": "text/html"})
        assert bad.status_code == 422 and "not JSON" in bad.text
        c.post(f"/api/jobs/{c.get('/api/jobs').json()[0]['id']}/cancel")
