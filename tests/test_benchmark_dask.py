"""`lidarbench benchmark --scheduler` and `serve` jobs on a real Dask cluster on loopback (a scheduler and two
workers, each in its own process group): the matrix, resume, a worker lost mid-cell, a bad config rejected
before any task, server jobs with progress and cancel, and nothing of the cluster listening beyond 127.0.0.1."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from dask_support import LoopbackCluster
from lidarbench.pipeline.benchmark.results import COLUMNS, row_key
from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig
from repo import REPO_ROOT
from test_server_support import STEPS_KIND, LiveServer, wait_job

pytestmark = pytest.mark.slow
SWEEP = "pipelines:\n  - {name: kiss-icp-py, label: kiss, sweep: {voxel_size: [%s, %s]}}\n"


@pytest.fixture(scope="module")
def data(tmp_path_factory, place_twin):
    """Two short corridor twins (2.5 s of OS0 at 512x10, from the session's twin cache) as sequences."""
    root = tmp_path_factory.mktemp("bench") / "data"
    for name, seed in (("TwinA", 1), ("TwinB", 2)):
        cfg = SimConfig(scene=SceneConfig("corridor", seed=seed), seed=seed, duration_s=2.5, sensors=("OS0",),
                        resolution="512x10", motion=MotionConfig(initial_still_s=0.5, ramp_s=0.5), imus=False,
                        ouster_images=False, mocap=False)
        place_twin(cfg, root / "sequences" / name)
    return root


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = LoopbackCluster(tmp_path_factory.mktemp("cluster")).start(workers=2)
    yield c
    c.stop()


def benchmark(cluster, data, config: Path, out: Path, wait: bool = True):
    cmd = [sys.executable, "-m", "lidarbench", "benchmark", str(config), "--out", str(out), "--data", str(data),
           "--scheduler", cluster.address]
    if not wait:  # SIGINT as at a terminal, even when the tests run in a background job (which ignores it)
        return subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)


def transitions(cluster) -> int:
    """How many task state changes the scheduler has made (unchanged: nothing was submitted)."""
    from distributed import Client

    with Client(cluster.address, timeout="10s") as client:
        return int(client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.transition_counter))


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames or ()) == COLUMNS
        return list(reader)


def _running_cell(cluster, run):
    """The first cell's (worker name, pipeline process) once one runs; fails after 2 minutes."""
    deadline, found = time.monotonic() + 120, None
    while found is None and time.monotonic() < deadline and run.poll() is None:
        found = _cell_child(cluster)
        time.sleep(0.1)
    assert found, "no cell started"
    return found


def test_a_bad_config_is_rejected_before_any_task(cluster, data, tmp_path):
    before = transitions(cluster)
    cases = {"sensors: [OS0, OS9]\nsequences: [TwinA]\n" + SWEEP % (0.5, 1.0): ("unknown sensor 'OS9'", "OS0"),
             "sensors: [OS0]\nsequences: [TwinA, Nowhere]\n" + SWEEP % (0.5, 1.0): ("unknown sequence 'Nowhere'",
                                                                                    "TwinA, TwinB"),
             "sensors: [OS0]\nsequences: [TwinA]\npipelines:\n  - {name: kiss-icp-py, params: {voxel: 1}}\n":
                 ("unknown parameter 'voxel'", "voxel_size"),
             "sensors: [OS0]\nsequences: [TwinA]\npipelines: [no-such-slam]\n": ("unknown pipeline", "kiss-icp-py")}
    for i, (text, (problem, accepted)) in enumerate(cases.items()):
        config = tmp_path / f"bad{i}.yaml"
        config.write_text(text)
        done = benchmark(cluster, data, config, tmp_path / f"out{i}")
        assert done.returncode == 2, done.stderr
        assert problem in done.stderr and accepted in done.stderr and f"bad{i}.yaml:" in done.stderr, done.stderr
        assert not (tmp_path / f"out{i}").exists()
    assert transitions(cluster) == before


def test_matrix_on_the_cluster_then_a_rerun_runs_nothing(cluster, data, tmp_path):
    config = tmp_path / "matrix.yaml"
    config.write_text("sequences: [TwinA, TwinB]\nsensors: [OS0]\n" + SWEEP % (0.5, 1.0))
    done = benchmark(cluster, data, config, tmp_path / "out")
    assert done.returncode == 0, done.stderr + cluster.log()
    got = rows(tmp_path / "out")
    workers = set(cluster.worker_addresses().values())
    assert len(got) == 4 and {r["status"] for r in got} == {"ok"}, got
    assert {(r["sequence"], r["label"]) for r in got} == {(s, f"kiss[voxel_size={v}]") for s in ("TwinA", "TwinB")
                                                          for v in (0.5, 1.0)}
    for r in got:
        assert r["node"] in workers
        # 2.5 s corridor twins, truth known: the odometry is within a few cm (measured 4-16 cm RMSE on 3 s runs)
        assert 0 < float(r["ape_rmse_m"]) < 0.3 and float(r["rss_peak_mb"]) > 10 and float(r["pose_rate_hz"]) > 0
        assert (tmp_path / "out" / "runs" / row_key(r) / "trajectory.tum").stat().st_size > 0
    assert "TwinA" in (tmp_path / "out" / "table.md").read_text()
    for pid, ip, port in cluster.listening():
        assert ip == "127.0.0.1", f"process {pid} of the test cluster listens on {ip}:{port}"
    before = transitions(cluster)
    again = benchmark(cluster, data, config, tmp_path / "out")
    assert again.returncode == 0 and "4 already done, 0 ran" in again.stdout, again.stdout + again.stderr
    assert transitions(cluster) == before and rows(tmp_path / "out") == got
    # a changed setting reruns that cell only
    config.write_text("sequences: [TwinA, TwinB]\nsensors: [OS0]\n" + SWEEP % (0.5, 1.5))
    third = benchmark(cluster, data, config, tmp_path / "out")
    assert "2 already done, 2 ran" in third.stdout, third.stdout + third.stderr
    assert len(rows(tmp_path / "out")) == 6  # the old rows stay; each cell has one


def _cell_child(cluster) -> tuple[str, psutil.Process] | None:
    """(worker name, its running pipeline process) once a cell's pipeline has started on a worker."""
    for name, leader in cluster.workers.items():
        for proc in psutil.Process(leader.pid).children(recursive=True):
            try:
                for child in proc.children():
                    if "lidarbench.pipeline.baselines.child" in " ".join(child.cmdline()):
                        return name, child
            except psutil.Error:
                continue
    return None


def test_a_worker_lost_mid_cell_is_retried_and_gives_one_row(cluster, data, tmp_path):
    config = tmp_path / "lost.yaml"
    config.write_text("sequences: [TwinA]\nsensors: [OS0]\n" + SWEEP % (0.6, 1.2))
    addresses = cluster.worker_addresses()
    run = benchmark(cluster, data, config, tmp_path / "out", wait=False)
    found = _running_cell(cluster, run)
    victim, pipeline = found
    cluster.kill_worker(victim)
    stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stdout + stderr + cluster.log()
    got = rows(tmp_path / "out")
    assert len(got) == 2 and len({row_key(r) for r in got}) == 2 and {r["status"] for r in got} == {"ok"}, got
    assert {r["node"] for r in got} == {a for n, a in addresses.items() if n != victim}
    psutil.wait_procs([pipeline], timeout=10)  # the lost worker's pipeline process ended with it
    assert not pipeline.is_running()
    cluster.add_worker("w3")
    cluster.wait_workers(2)


def test_ctrl_c_cancels_the_running_cells(cluster, data, tmp_path):
    config = tmp_path / "stop.yaml"
    config.write_text("sequences: [TwinB]\nsensors: [OS0]\n" + SWEEP % (0.7, 1.3))
    run = benchmark(cluster, data, config, tmp_path / "out", wait=False)
    found = _running_cell(cluster, run)
    run.send_signal(signal.SIGINT)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 130 and "rerun the same command" in stderr, stderr
    assert not _alive_after(found[1].pid, 15)  # the cancel event reached the worker, which killed the pipeline
    assert all(r["status"] == "ok" for r in rows(tmp_path / "out"))  # finished cells only; the rest run next time


def test_cells_go_to_the_worker_holding_their_bag(cluster, data, tmp_path):
    cluster.add_worker("holder", resources="bag-TwinA=1")
    cluster.wait_workers(3)
    holder = cluster.worker_addresses()["holder"]
    config = tmp_path / "local.yaml"
    config.write_text("locality: resources\nsequences: [TwinB]\nsensors: [OS0]\npipelines: [kiss-icp-py]\n")
    refused = benchmark(cluster, data, config, tmp_path / "out")
    assert refused.returncode == 2 and "no worker holds sequence 'TwinB'" in refused.stderr, refused.stderr
    assert "bag-TwinA" in refused.stderr
    config.write_text("locality: resources\nsequences: [TwinA]\nsensors: [OS0]\n"
                      "pipelines:\n  - {name: kiss-icp-py, params: {voxel_size: 0.9}}\n")
    done = benchmark(cluster, data, config, tmp_path / "out")
    assert done.returncode == 0, done.stderr
    assert [(r["status"], r["node"]) for r in rows(tmp_path / "out")] == [("ok", holder)]
    cluster.kill_worker("holder")


def _alive_after(pid: int, timeout: float) -> bool:
    try:
        return bool(psutil.wait_procs([psutil.Process(pid)], timeout=timeout)[1])
    except psutil.NoSuchProcess:
        return False


@pytest.fixture(scope="module")
def served(cluster, data, tmp_path_factory, place_twin):
    """`lidarbench serve --scheduler` on the test cluster, with TwinA (shared with the matrix tests) and the
    session's perturbed twin (OS0 + Avia: what a ground-truth job needs) as sequences; an admin and a user."""
    from conftest import PERTURBED_TWIN

    root = tmp_path_factory.mktemp("served") / "data"
    env = {"LIDARBENCH_SCHEDULER": cluster.address, "LIDARBENCH_EXTRA_JOB_KINDS": STEPS_KIND,
           "LIDARBENCH_CANCEL_GRACE_S": "1.5",
           "PYTHONPATH": os.pathsep.join([str(REPO_ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
    server = LiveServer(root, env=env)
    (root / "sequences").mkdir(parents=True)
    (root / "sequences" / "TwinA").symlink_to(data / "sequences" / "TwinA")
    place_twin(PERTURBED_TWIN, root / "sequences" / "TwinPert")
    server.start()
    try:
        yield server, server.add_user("root", admin=True), server.add_user("guest")
    finally:
        server.stop()


def test_server_jobs_on_the_cluster_with_progress_and_cancel(cluster, served):
    """The executor is generic: a job kind runs the same on the cluster; the test kind `steps` shows progress
    and the cancel/terminate path without the minutes a ground-truth job takes."""
    server, admin, _ = served
    workers = set(cluster.worker_addresses().values())
    with server.client(admin) as c:
        job = c.post("/api/jobs", json={"kind": "steps", "sequence": "Indoor06",
                                        "params": {"steps": 15, "step_s": 0.1}}).json()
        seen = []
        while (j := c.get(f"/api/jobs/{job['id']}").json())["status"] in ("queued", "starting", "running"):
            seen.append(j["progress"])
            time.sleep(0.1)
        assert j["status"] == "succeeded" and j["result"] == {"steps": 15}, j
        assert any(0 < p < 100 for p in seen)
        assert any(f"running on Dask worker {w}" in j["log_tail"] for w in workers), j["log_tail"]
        stubborn = c.post("/api/jobs", json={"kind": "steps", "sequence": "Indoor06",
                                             "params": {"steps": 400, "step_s": 0.05, "ignore_cancel": True}})
        stubborn_id = stubborn.json()["id"]
        running = wait_job(c, stubborn_id, ("running",))
        assert c.post(f"/api/jobs/{stubborn_id}/cancel").json()["cancel_requested"]
        ended = wait_job(c, stubborn_id, ("cancelled", "succeeded", "failed"), timeout=30)
        assert ended["status"] == "cancelled" and "terminated" in ended["error"], ended
        # the dispatcher records the cancel at once; the task on the worker kills the job's process within
        # its next poll of the stop event
        assert not _alive_after(running["pid"], 10)
        again = c.post(f"/api/jobs/{stubborn_id}/rerun").json()
        c.post(f"/api/jobs/{again['id']}/cancel")
        assert wait_job(c, again["id"], ("cancelled",), timeout=30)["status"] == "cancelled"


def test_a_baseline_job_runs_on_the_cluster_and_submits_a_measured_row(cluster, served):
    pytest.importorskip("evalio")
    server, admin, _ = served
    workers = set(cluster.worker_addresses().values())
    with server.client(admin) as c:
        r = c.post("/api/jobs", json={"kind": "baseline", "sequence": "TwinA",
                                      "params": {"pipeline": "kiss-icp", "sensor": "OS0"}})
        assert r.status_code == 202, r.text
        job = wait_job(c, r.json()["id"], ("succeeded", "failed", "cancelled"), timeout=300)
        assert job["status"] == "succeeded", (job["error"], job["log_tail"][-2000:])
        assert any(f"running on Dask worker {w}" in job["log_tail"] for w in workers), job["log_tail"]
        sub = c.get(f"/api/submissions/{job['result']['submission_id']}").json()
        rerun = wait_job(c, c.post(f"/api/jobs/{job['id']}/rerun").json()["id"], ("succeeded", "failed"), 300)
    # kiss-icp is deterministic on one thread: the rerun's trajectory is the same, kept once
    assert rerun["status"] == "succeeded" and rerun["result"]["submission_id"] == sub["id"], rerun
    assert "not stored twice" in rerun["log_tail"]
    # 2.5 s corridor twin: kiss-icp at defaults is within a few cm (8 s twins: 4.8 cm, tests/test_baselines.py)
    assert sub["origin"] == "measured" and sub["run"]["job_id"] == job["id"] and sub["ape_mean"] < 0.15, sub
    assert sub["cpu_percent"] > 0 and sub["pose_rate_hz"] > 0


def test_benchmark_submit_makes_measured_rows_once_and_only_for_admins(cluster, served, tmp_path):
    server, admin, guest = served
    data = server.data
    config = tmp_path / "one.yaml"
    config.write_text("sequences: [TwinA]\nsensors: [OS0]\npipelines:\n"
                      "  - {name: kiss-icp-py, label: kiss-submitted, params: {voxel_size: 0.8}}\n")

    def submit(token: str):
        return subprocess.run([sys.executable, "-m", "lidarbench", "benchmark", str(config), "--out",
                               str(tmp_path / "out"), "--data", str(data), "--scheduler", cluster.address,
                               "--submit", server.url, "--token", token],
                              cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)

    refused = submit(guest)  # checked before any cell runs
    assert refused.returncode == 2 and "guest is not an admin" in refused.stderr, refused.stderr
    assert not (tmp_path / "out").exists()
    done = submit(admin)
    assert done.returncode == 0 and "submitted 1 measured row(s), 0 already" in done.stdout, done.stdout + done.stderr
    row = rows(tmp_path / "out")[0]
    with server.client(admin) as c:
        subs = [s for s in c.get("/api/submissions").json() if s["method"].startswith("kiss-submitted ")]
        assert len(subs) == 1, subs
        sub = subs[0]
        board = c.get("/api/leaderboard", params={"sequence": "TwinA"}).json()
    assert sub["origin"] == "measured" and sub["sequence"] == "TwinA" and sub["status"] == "scored", sub
    assert sub["run"]["pipeline"] == "kiss-icp-py" and sub["run"]["params"]["voxel_size"] == 0.8
    assert sub["run"]["node"] == row["node"] and sub["run"]["version"] and sub["run"]["job_id"] is None
    assert sub["cpu_percent"] == pytest.approx(float(row["cpu_percent"]))
    assert sub["pose_rate_hz"] == pytest.approx(float(row["pose_rate_hz"]))
    assert sub["ape_rmse"] == pytest.approx(float(row["ape_rmse_m"]), abs=0.02)
    assert [r["origin"] for r in board["rows"] if r["submission_id"] == sub["id"]] == ["measured"]
    # a rerun (every cell done) sends the row again; the server already has it
    again = submit(admin)
    assert again.returncode == 0 and "submitted 0 measured row(s), 1 already on the server" in again.stdout, (
        again.stdout + again.stderr)
    with server.client(admin) as c:
        assert len([s for s in c.get("/api/submissions").json() if s["method"] == sub["method"]]) == 1
        # a built-in kind on the cluster too: re-score that submission
        score = c.post("/api/jobs", json={"kind": "score", "params": {"submission_id": sub["id"]}}).json()
        scored = wait_job(c, score["id"], ("succeeded", "failed"), timeout=60)
        assert scored["status"] == "succeeded" and scored["result"]["scored"] == [sub["id"]], scored


def test_the_measured_route_refuses_non_admins_and_bad_input(served, data, tmp_path):
    from test_server_support import variant

    server, admin, guest = served
    tum = (data / "sequences" / "TwinA" / "twin_corridor_1.base_link.tum").read_text()
    body = {"sequence": "TwinA", "sensor": "OS0", "pipeline": "exact", "version": "1", "trajectory": tum,
            "cpu_percent": 50.0, "rss_peak_mb": 100.0, "pose_rate_hz": 10.0, "wall_s": 2.0, "node": "tcp://x"}
    route = "/api/submissions/measured"
    with server.client(guest) as c:
        r = c.post(route, json=body)
        assert r.status_code == 403 and "not an admin" in r.json()["detail"], r.text
    with server.client() as c:
        assert c.post(route, json=body).status_code == 401
    with server.client(admin) as c:
        # the twin's truth file itself: on a real sequence the copy-of-ground-truth guard would refuse it (it
        # tries the base_link reading too), but a twin's truth is exact, so a near-perfect run is a valid one
        first = c.post(route, json=body)
        assert first.status_code == 201 and first.json()["origin"] == "measured", first.text
        same = c.post(route, json=body)
        assert same.status_code == 409 and same.json()["errors"][0]["submission_id"] == first.json()["id"]
        nudged = c.post(route, json={**body, "trajectory": variant(tum, 3)})  # re-measured: another trajectory
        assert nudged.status_code == 409 and "already measured" in nudged.json()["detail"], nudged.text
        other = c.post(route, json={**body, "trajectory": variant(tum, 3), "params": {"voxel_size": 1.0}})
        assert other.status_code == 201, other.text  # another setting is another row
        # a real sequence's truth posted as a measured run: the guard every upload gets refuses it
        truth = c.get("/api/sequences/Indoor06/groundtruth").text
        copy = c.post(route, json={**body, "sequence": "Indoor06", "trajectory": truth})
        assert copy.status_code == 422 and "reproduces the ground truth" in copy.text, copy.text
        cases = [({**body, "sequence": "Nowhere"}, "sequence"), ({**body, "sensor": "OS9"}, "unknown lidar"),
                 ({**body, "trajectory": "1 2 3\nnot a pose\n"}, "line"), ({**body, "cpu_percent": -1}, "cpu"),
                 ({**body, "colour": "red"}, "colour"), ({k: v for k, v in body.items() if k != "trajectory"},
                                                         "trajectory"),
                 ({**body, "wall_s": "fast"}, "wall_s")]
        for bad, word in cases:
            r = c.post(route, json=bad)
            assert r.status_code == 422 and word in r.text, (bad.keys(), r.status_code, r.text)
        assert c.post(route, content=b"{not json", headers={"content-type": "application/json"}).status_code == 422
        nan = json.dumps({**body, "params": {"voxel_size": float("nan")}})  # Python's JSON parser accepts NaN
        r = c.post(route, content=nan.encode(), headers={"content-type": "application/json"})
        assert r.status_code == 422 and "NaN" in r.text, r.text


def test_a_groundtruth_job_splits_its_ndt_across_the_cluster(cluster, served, tmp_path):
    """A server groundtruth job on a cluster takes the CLI's chunked NDT (chunk_scans 20 of 39 scans: 2 chunks),
    with progress per chunk; its ground truth is as accurate as one piece (6.7 mm RMSE against the twin's
    truth in 4 chunks when measured), and the same as `lidarbench groundtruth --scheduler --chunk-scans`."""
    server, admin, _ = served
    with server.client(admin) as c:
        for bad, word in (({"chunk_scans": -1}, "chunk_scans"), ({"chunk_scans": "many"}, "chunk_scans"),
                          ({"chunks": 5}, "chunks")):
            r = c.post("/api/jobs", json={"kind": "groundtruth", "sequence": "TwinPert", "params": bad})
            assert r.status_code == 422 and f"params.{word}" in r.json()["detail"], r.text
        r = c.post("/api/jobs", json={"kind": "groundtruth", "sequence": "TwinPert", "params": {"chunk_scans": 20}})
        assert r.status_code == 202, r.text
        messages, deadline = set(), time.monotonic() + 600
        while (j := c.get(f"/api/jobs/{r.json()['id']}").json())["status"] in ("queued", "starting", "running"):
            messages.add((j["stage"], j["message"], j["progress"]))
            assert time.monotonic() < deadline, j
            time.sleep(0.2)
    assert j["status"] == "succeeded", (j["error"], j["log_tail"][-3000:])
    assert j["result"]["ndt_chunks"] == 2 and j["result"]["poses"] == 39, j["result"]
    assert any("chunk" in (m or "") and 60 <= p <= 80 for _, m, p in messages), sorted(messages, key=str)
    report = json.loads(Path(j["result"]["files"]["report_json"]).read_text())
    assert report["truth"]["translation_rmse_m"] < 0.03, report["truth"]
    bag = next((server.data / "sequences" / "TwinPert").glob("*.bag"))
    cli = subprocess.run([sys.executable, "-m", "lidarbench", "groundtruth", str(bag), "--out", str(tmp_path / "gt"),
                          "--scheduler", cluster.address, "--chunk-scans", "20"],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0 and "39 poses in 2 NDT chunk(s)" in cli.stdout, cli.stdout + cli.stderr
    mine = (tmp_path / "gt" / bag.stem / "groundtruth.tum").read_text()
    assert mine == Path(j["result"]["files"]["groundtruth_tum"]).read_text()  # one chunking, two callers
