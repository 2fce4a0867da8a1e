"""The baseline job through the real server on a twin sequence: a lidar-only and a lidar-inertial pipeline become
measured rows (label, resources, pipeline version and parameters) on the leaderboard; bad requests are 422; a
pipeline that throws fails the job and submits nothing; a running job can be cancelled."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from test_server_support import LiveServer, wait_job

pytest.importorskip("evalio")
pytestmark = pytest.mark.slow
SEQ = "Twin-Corridor"
DONE = ("succeeded", "failed", "cancelled")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate

    data = tmp_path_factory.mktemp("baseline-jobs") / "data"
    config = SimConfig(scene=SceneConfig("corridor", seed=1), duration_s=7.0, seed=1, sensors=("OS0", "Avia"),
                       resolution="512x10", ouster_images=False)
    simulate(config, data / "sequences" / SEQ)
    tests = str(Path(__file__).resolve().parent)
    live = LiveServer(data, env={"PYTHONPATH": os.pathsep.join(filter(None, [tests, os.environ.get("PYTHONPATH")]))})
    live.start()
    yield live, live.add_user("ops", admin=True)
    live.stop()


def start(client, **params):
    return client.post("/api/jobs", json={"kind": "baseline", "sequence": SEQ, "params": params})


def finish(client, job_id, timeout=600):
    return wait_job(client, job_id, DONE, timeout=timeout)


@pytest.mark.parametrize(("pipeline", "bound_m"), [("kiss-icp", 0.15), ("lio-sam", 0.25)])
def test_baseline_job_submits_a_measured_row(server, pipeline, bound_m):
    live, token = server
    with live.client(token) as c:
        r = start(c, pipeline=pipeline, sensor="OS0", parameters={"numberOfCores": 2} if pipeline == "lio-sam"
                  else {"voxel_size": 0.8})
        assert r.status_code == 202, r.text
        job = finish(c, r.json()["id"])
        assert job["status"] == "succeeded", (job["error"], job["log_tail"][-2000:])
        sub = c.get(f"/api/submissions/{job['result']['submission_id']}").json()
        board = c.get("/api/leaderboard", params={"sequence": SEQ}).json()
        page = c.get(f"/submissions/{sub['id']}").text
        leaderboard_page = c.get("/leaderboard", params={"sequence": SEQ}).text
    # the same bounds as the CLI tests (measured 4.8 and 8.7 cm on the 8 s corridor twin)
    assert sub["origin"] == "measured" and sub["ape_mean"] < bound_m and not sub["diverged"]
    run = sub["run"]
    assert run["pipeline"] == pipeline and run["version"] and run["job_id"] == job["id"]
    assert run["params"]["voxel_size" if pipeline == "kiss-icp" else "numberOfCores"] == (
        0.8 if pipeline == "kiss-icp" else 2)
    assert sub["cpu_percent"] > 0 and 50 < sub["ram_mb"] < 64_000 and sub["pose_rate_hz"] > 0 and sub["platform"]
    rows = [row for row in board["rows"] if row["submission_id"] == sub["id"]]
    assert rows and rows[0]["origin"] == "measured" and rows[0]["method"] == sub["method"]
    assert "measured" in page and pipeline in page and 'id="run-params"' in page
    assert 'class="badge measured"' in leaderboard_page
    # a measured row's resources are the run's, not editable
    with live.client(token) as c:
        r = c.patch(f"/api/submissions/{sub['id']}", json={"cpu_percent": 1.0})
    assert r.status_code == 422 and "measured" in r.text


@pytest.mark.parametrize(("params", "expected"), [
    ({"pipeline": "no-such-slam", "sensor": "OS0"}, "unknown pipeline 'no-such-slam'"),
    ({"pipeline": "kiss-icp", "sensor": "OS9"}, "unknown sensor 'OS9'"),
    ({"pipeline": "loam", "sensor": "Avia"}, "loam cannot take the Avia"),
    ({"pipeline": "kiss-icp", "sensor": "OS0", "parameters": {"voxel": 1}}, "kiss-icp has no parameter 'voxel'"),
    ({"pipeline": "kiss-icp", "sensor": "OS0", "parameters": {"deskew": "maybe"}}, "parameter 'deskew' takes a bool"),
    ({"pipeline": "kiss-icp", "sensor": "OS0", "speed": 2}, "unknown baseline job parameter(s) speed"),
])
def test_bad_baseline_requests_are_rejected_before_queueing(server, params, expected):
    live, token = server
    with live.client(token) as c:
        r = start(c, **params)
    assert r.status_code == 422 and expected in r.json()["detail"], r.text


def test_failed_runs_fail_the_job_and_submit_nothing(server):
    live, token = server
    with live.client(token) as c:
        before = len(c.get("/api/submissions").json())
        thrown = finish(c, start(c, pipeline="baseline_faulty:Throwing", sensor="OS0").json()["id"])
        missing = finish(c, start(c, pipeline="kiss-icp", sensor="OS1").json()["id"])
        after = len(c.get("/api/submissions").json())
    assert thrown["status"] == "failed" and "RuntimeError: solver failed on scan 5" in thrown["error"]
    assert missing["status"] == "failed" and "has no OS1-64 (OS1) scans; its lidars: OS0, Avia" in missing["error"]
    assert after == before


def test_a_running_baseline_job_can_be_cancelled(server):
    live, token = server
    with live.client(token) as c:
        before = len(c.get("/api/submissions").json())
        job = start(c, pipeline="ct-icp", sensor="OS0").json()  # about 10 s of work
        deadline_job = wait_job(c, job["id"], ("running",) + DONE, timeout=120)
        while deadline_job["status"] == "running" and deadline_job["progress"] <= 0:
            deadline_job = c.get(f"/api/jobs/{job['id']}").json()
        assert deadline_job["status"] == "running", deadline_job
        assert c.post(f"/api/jobs/{job['id']}/cancel").status_code == 200
        done = finish(c, job["id"], timeout=60)
        after = len(c.get("/api/submissions").json())
    assert done["status"] == "cancelled" and after == before, (done["error"], done["log_tail"][-1500:])
