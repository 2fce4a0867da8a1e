"""SLAM baselines end to end on a short twin bag: `lidarbench pipelines`, `lidarbench run` (a lidar-only and a
lidar-inertial evalio pipeline), bad input, and pipelines that throw, abort, diverge or return identity poses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
from lidarbench.pipeline.baselines import RunRequest, run_baseline
from lidarbench.pipeline.errors import BaselineError
from repo import REPO_ROOT

pytest.importorskip("evalio")
pytestmark = pytest.mark.slow
TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def twin_bag(tmp_path_factory):
    """7 s of the corridor twin, OS0 (512x10) and Avia: 1.75 s still, then about 4 m of driving."""
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate

    out = tmp_path_factory.mktemp("baselines")
    config = SimConfig(scene=SceneConfig("corridor", seed=1), duration_s=7.0, seed=1, sensors=("OS0", "Avia"),
                       resolution="512x10", ouster_images=False)
    return simulate(config, out).bag


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lidarbench", *args], capture_output=True, text=True, cwd=REPO_ROOT,
                          env={**os.environ, **(env or {})}, timeout=600)


def plausible_resources(s: dict) -> None:
    assert 0 < s["cpu_percent"] <= 100 * (os.cpu_count() or 1) + 20
    ram_mb = psutil.virtual_memory().total / 2**20
    assert 50 < s["rss_mean_mb"] <= s["rss_peak_mb"] < ram_mb
    assert s["pose_rate_hz"] > 0 and s["realtime_factor"] > 0 and 0 < s["pipeline_s"] < s["wall_s"]
    assert {"cpu", "cores", "logical_cores", "ram_gb", "os"} <= set(s["platform"])


def test_pipelines_lists_what_evalio_ships(tmp_path):
    r = cli("pipelines", "--json")
    assert r.returncode == 0, r.stderr
    rows = {p["name"]: p for p in json.loads(r.stdout)}
    assert {"kiss-icp", "genz-icp", "mad-icp", "ct-icp", "lio-sam", "loam", "dlio", "form", "kiss-icp-py"} <= set(rows)
    assert all(rows[n]["available"] for n in rows)
    assert rows["lio-sam"]["needs_imu"] and rows["dlio"]["needs_imu"] and not rows["kiss-icp"]["needs_imu"]
    assert rows["loam"]["lidars"]["Avia"] is False and "scanlines" in rows["loam"]["refused"]["Avia"]
    assert rows["kiss-icp"]["lidars"] == {k: True for k in ("Velo", "OS1", "OS0", "Hori", "Avia")}
    assert rows["ct-icp"]["default_params"]["solver"] == "CERES" and rows["ct-icp"]["version"]


def test_run_lidar_only_through_the_cli(twin_bag, tmp_path):
    out = tmp_path / "kiss.tum"
    r = cli("run", "kiss-icp", str(twin_bag), "--sensor", "OS0", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["pipeline"] == "kiss-icp" and s["version"] and s["params"]["voxel_size"] == 1.0
    assert s["frames"] == s["poses"] >= 65 and out.exists()
    assert len(out.read_text().splitlines()) == s["poses"]
    plausible_resources(s)
    # 4.8 cm measured on the 8 s corridor twin (issue 12: 3.7 cm on 15 s at 1024x10); 15 cm is 3x that and still
    # far under the 5 m diverged rule, so a wrong frame or extrinsic (metres off) fails it.
    assert s["ape"]["diverged"] is False and s["ape"]["mean"] < 0.15, s["ape"]
    assert s["ape"]["coverage"] > 0.9


def test_run_lidar_inertial_through_the_cli(twin_bag, tmp_path):
    out = tmp_path / "liosam.tum"
    r = cli("run", "lio-sam", str(twin_bag), "--sensor", "OS0", "--out", str(out), "--frame", "base_link",
            "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["imu"]["sensor"] == "OS0" and s["imu_samples"] > 600
    assert s["imu"]["imu_T_lidar"] == [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    plausible_resources(s)
    # 8.7 cm measured on the 8 s corridor twin; 25 cm leaves room for the shorter still start.
    assert s["ape"]["mean"] < 0.25, s["ape"]
    assert s["frame"] == "base_link" and out.exists()


@pytest.mark.parametrize(("args", "expected"), [
    (("no-such-slam", "OS0"), "unknown pipeline 'no-such-slam'; known: kiss-icp"),
    (("kiss-icp", "OS9"), "unknown sensor 'OS9'"),
    (("kiss-icp", "OS1"), "has no OS1-64 (OS1) scans; its lidars: OS0, Avia"),
    (("loam", "Avia"), "loam cannot take the Avia (Avia): the Livox rosette has no scanlines"),
    (("kiss-icp", "OS0", "--set", "voxel_sise=0.5"), "kiss-icp has no parameter 'voxel_sise'; it accepts: "
                                                    "convergence_criterion (float)"),
    (("kiss-icp", "OS0", "--set", "max_num_iterations=many"), "parameter 'max_num_iterations' takes a int "
                                                               "(default 500), not 'many'; accepted parameters:"),
    (("kiss-icp", "OS0", "--set", "deskew"), "--set 'deskew': expected KEY=VALUE"),
])
def test_bad_requests_name_the_problem(twin_bag, tmp_path, args, expected):
    name, sensor, *rest = args
    r = cli("run", name, str(twin_bag), "--sensor", sensor, "--out", str(tmp_path / "x.tum"), *rest)
    assert r.returncode == 2 and expected in r.stderr, r.stderr
    assert not (tmp_path / "x.tum").exists()


@pytest.mark.parametrize(("pipeline", "expected"), [
    ("Throwing", "RuntimeError: solver failed on scan 5"),
    ("Aborting", "the pipeline process was killed by SIGABRT at scan 2/"),
    ("Diverging", "diverged: the pose jumped"),
    ("IdentityOnly", "returned only identity poses"),
])
def test_a_failing_pipeline_fails_the_run_and_writes_nothing(twin_bag, tmp_path, monkeypatch, pipeline, expected):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")])))
    out = tmp_path / "est.tum"
    result = run_baseline(RunRequest(f"baseline_faulty:{pipeline}", twin_bag, "OS0", out, duration=1.5,
                                     params={"fail_at": 3 if pipeline == "Aborting" else 5}))
    assert result.status == "failed" and expected in result.error, result.error
    assert result.trajectory is None and not out.exists() and not list(tmp_path.iterdir())
    with pytest.raises(BaselineError, match=expected.split(":")[0]):
        result.raise_for_status()


def test_timeout_stops_the_run(twin_bag, tmp_path):
    result = run_baseline(RunRequest("mad-icp", twin_bag, "OS0", tmp_path / "x.tum", timeout_s=1.0))
    assert result.status == "timeout" and "1 s timeout" in result.error
    assert not (tmp_path / "x.tum").exists()
