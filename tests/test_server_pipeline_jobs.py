"""The pipeline jobs through the real server on a digital-twin bag: build-map, localize, calibrate."""

from __future__ import annotations

import json

import pytest
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import read_trajectory
from test_server_support import LiveServer, wait_job

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def twin_server(tmp_path_factory):
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate

    data = tmp_path_factory.mktemp("pipeline") / "data"
    config = SimConfig(scene=SceneConfig("indoor_lab", seed=2), duration_s=8.0, seed=2, sensors=("OS0", "Avia"),
                       resolution="512x10", ouster_images=False)
    twin = simulate(config, data / "sequences" / "Indoor06")
    server = LiveServer(data).start()
    yield server, server.add_user("ops", admin=True), twin
    server.stop()


def run_job(client, kind, **params):
    r = client.post("/api/jobs", json={"kind": kind, "sequence": "Indoor06", "params": params})
    assert r.status_code == 202, r.text
    progress = []
    job = r.json()
    while job["status"] in ("queued", "starting", "running"):
        job = wait_job(client, job["id"], ("running", "succeeded", "failed", "cancelled"), timeout=600)
        progress.append(job["progress"])
        if job["status"] == "running":
            job = client.get(f"/api/jobs/{job['id']}").json()
    assert job["status"] == "succeeded", (job["error"], job["log_tail"][-2000:])
    return job, progress


def test_build_map_then_localize_in_it(twin_server):
    server, token, twin = twin_server
    with server.client(token) as c:
        kinds = {k["name"]: k["available"] for k in c.get("/api/jobs/kinds").json()}
        assert kinds["build-map"] and kinds["localize"]
        built, _ = run_job(c, "build-map")
        seq = c.get("/api/sequences/Indoor06").json()
        assert seq["bags"] == [twin.bag.name]
        assert any(m.startswith(f"jobs/{built['id']}/") for m in seq["maps"]), seq["maps"]
        assert built["result"]["points"] > 1000
        located, _ = run_job(c, "localize", sensor="OS0")
    est = read_trajectory(located["result"]["files"]["localization_tum"]).trajectory
    truth = read_trajectory(twin.trajectory).trajectory
    manifest = load_manifest()
    # an 8 s twin run is mostly its still start: SE(3) alignment would be degenerate, align the first poses
    ape = evaluate_ape(truth, est, ApeConfig(align="origin", extrinsic=manifest.extrinsic("OS0").matrix(),
                                             max_diff=0.02, interpolate=True))
    assert ape.matched >= 0.9 * len(est) and ape.stats["rmse"] < 0.02, (ape.matched, len(est), ape.stats)
    assert est.path_length() > 1.0  # the platform moved: the check is not of a standing robot


def test_calibrate_writes_the_extrinsics(twin_server):
    server, token, _ = twin_server
    with server.client(token) as c:
        job, _ = run_job(c, "calibrate", config={"sensors": ["Avia"], "moments": 1})
        seq = c.get("/api/sequences/Indoor06").json()
    files = job["result"]["files"]
    written = json.loads(open(files["json"]).read())
    assert "Avia" in json.dumps(written) and files["urdf"].endswith(".urdf")
    assert f"jobs/{job['id']}/calibration.json" in seq["calibration"]


def test_groundtruth_job_regenerates_the_trajectory(twin_server):
    server, token, twin = twin_server
    with server.client(token) as c:
        job, progress = run_job(c, "groundtruth")
        seq = c.get("/api/sequences/Indoor06").json()
    assert f"jobs/{job['id']}/groundtruth.tum" in seq["generated_ground_truth"]
    assert any(0 < p < 100 for p in progress)
    gt = read_trajectory(job["result"]["files"]["groundtruth_tum"]).trajectory
    truth = read_trajectory(twin.trajectory).trajectory
    ape = evaluate_ape(truth, gt, ApeConfig(align="origin", max_diff=0.02, interpolate=True))  # both base_link
    assert ape.matched >= 0.9 * len(gt) and ape.stats["rmse"] < 0.02, ape.stats
