"""`lidarbench benchmark --scheduler` and `serve` jobs on a real Dask cluster on loopback (a scheduler and two
workers, each in its own process group): the matrix, resume, a worker lost mid-cell, a bad config rejected
before any task, server jobs with progress and cancel, and nothing of the cluster listening beyond 127.0.0.1."""

from __future__ import annotations

import csv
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
    deadline, found = time.monotonic() + 120, None
    while found is None and time.monotonic() < deadline and run.poll() is None:
        found = _cell_child(cluster)
        time.sleep(0.1)
    assert found, "no cell started"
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
    deadline, found = time.monotonic() + 120, None
    while found is None and time.monotonic() < deadline and run.poll() is None:
        found = _cell_child(cluster)
        time.sleep(0.1)
    assert found, "no cell started"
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


def test_server_jobs_on_the_cluster_with_progress_and_cancel(cluster, data, tmp_path):
    """The executor is generic: a job kind runs the same on the cluster; the test kind `steps` shows progress
    and the cancel/terminate path without the minutes a ground-truth job takes. Then a matrix row submitted
    to the same server with --submit."""
    env = {"LIDARBENCH_SCHEDULER": cluster.address, "LIDARBENCH_EXTRA_JOB_KINDS": STEPS_KIND,
           "LIDARBENCH_CANCEL_GRACE_S": "1.5",
           "PYTHONPATH": os.pathsep.join([str(REPO_ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
    server = LiveServer(tmp_path / "data", env=env)
    (tmp_path / "data" / "sequences").mkdir(parents=True)
    (tmp_path / "data" / "sequences" / "TwinA").symlink_to(data / "sequences" / "TwinA")  # a twin sequence
    server.start()
    try:
        admin = server.add_user("root", admin=True)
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
            config = tmp_path / "one.yaml"
            config.write_text("sequences: [TwinA]\nsensors: [OS0]\npipelines:\n"
                              "  - {name: kiss-icp-py, label: kiss-submitted, params: {voxel_size: 0.8}}\n")
            done = subprocess.run([sys.executable, "-m", "lidarbench", "benchmark", str(config), "--out",
                                   str(tmp_path / "out"), "--data", str(tmp_path / "data"), "--scheduler",
                                   cluster.address, "--submit", server.url, "--token", admin],
                                  cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
            assert done.returncode == 0, done.stderr
            row = rows(tmp_path / "out")[0]
            subs = [s for s in c.get("/api/submissions").json() if s["method"] == "kiss-submitted"]
            assert len(subs) == 1 and subs[0]["sequence"] == "TwinA" and subs[0]["status"] == "scored", subs
            assert subs[0]["cpu_percent"] == pytest.approx(float(row["cpu_percent"]))
            assert subs[0]["ape_rmse"] == pytest.approx(float(row["ape_rmse_m"]), abs=0.02)
            # a built-in kind on the cluster too: re-score that submission
            score = c.post("/api/jobs", json={"kind": "score", "params": {"submission_id": subs[0]["id"]}}).json()
            scored = wait_job(c, score["id"], ("succeeded", "failed"), timeout=60)
            assert scored["status"] == "succeeded" and scored["result"]["scored"] == [subs[0]["id"]], scored
    finally:
        server.stop()
