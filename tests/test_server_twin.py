"""Digital-twin sequences in the real server: a folder <data>/sequences/<Name>/ with a complete twin run is
listed, scored against the twin's own truth (its base_link TUM and the extrinsics it simulated), ranked on its
own but never in the overall ranking, usable by jobs, and its ground truth can be hidden."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import PERTURBED_TWIN
from lidarbench.pipeline.calibration import load_extrinsics
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.geometry import matrices_to_pose, pose_matrices, ypr_matrix
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import parse_trajectory, read_trajectory
from lidarbench.server.app import create_app
from lidarbench.server.seed import DemoRun, demo_trajectory
from lidarbench.server.settings import Settings
from test_server_hidden_gt import all_requests, walk
from test_server_support import LiveServer, upload, wait_job

TWIN = "Twin-Lab"
SHADOW = "Indoor06"  # a manifest sequence: a twin run in its folder is that sequence's local data


def twin_estimate(truth, extrinsic: np.ndarray, seed: int, drift: float = 0.01, noise: float = 0.01) -> str:
    """A TUM file of sensor poses at 10 Hz, made from the twin truth: random-walk drift, per-pose noise, and an
    arbitrary odometry frame (removed by the SE(3) alignment)."""
    rng = np.random.default_rng(seed)
    index = np.arange(0, len(truth), 20)  # the truth is at 200 Hz: every 20th pose is on the 10 Hz grid
    base = pose_matrices(truth.positions[index], truth.quaternions[index])
    walk_xyz = np.cumsum(rng.normal(0, drift * np.sqrt(0.1), (len(index), 3)), axis=0)
    yaw = np.cumsum(rng.normal(0, 0.002, len(index)))
    est = np.stack([ypr_matrix(*walk_xyz[i], yaw[i], 0.0, 0.0) @ base[i] for i in range(len(index))])
    est[:, :3, 3] += rng.normal(0, noise, (len(index), 3))
    world = ypr_matrix(3.0, -2.0, 0.5, 0.7, 0.0, 0.0)
    positions, quats = matrices_to_pose(world @ est @ extrinsic)
    lines = ["# twin estimate"] + [" ".join(f"{v:.9f}" for v in (t, *p, *q))
                                    for t, p, q in zip(truth.stamps[index], positions, quats, strict=True)]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def setup(tmp_path_factory, place_twin):
    manifest = load_manifest()
    data = tmp_path_factory.mktemp("twin") / "data"
    # perturbed extrinsics: scoring with the manifest's instead of the twin's would give another figure
    sim = place_twin(PERTURBED_TWIN, data / "sequences" / TWIN)
    shutil.copytree(data / "sequences" / TWIN, data / "sequences" / SHADOW)
    server = LiveServer(data, env={"LIDARBENCH_DAILY_LIMIT": "0"}).start()
    tokens = {"owner": server.add_user("owner"), "admin": server.add_user("boss", admin=True)}
    truth = read_trajectory(sim.trajectory).trajectory
    extrinsic = load_extrinsics(sim.extrinsics, manifest)["OS0"]
    text = twin_estimate(truth, extrinsic, seed=1)
    real = demo_trajectory(manifest, DemoRun(SHADOW, "TwinSLAM", "OS0", 0.004, 0.0004, 0.01, 0.004, 1, 1, 10))
    with server.client(tokens["owner"]) as owner:
        sub = upload(owner, text, sequence=TWIN, method="TwinSLAM", sensor="OS0", frame="sensor")
        assert sub.status_code == 201, sub.text
        real_sub = upload(owner, real, sequence=SHADOW, method="TwinSLAM", sensor="OS0")
        assert real_sub.status_code == 201, real_sub.text
    yield dict(manifest=manifest, server=server, tokens=tokens, sim=sim, truth=truth, extrinsic=extrinsic,
               text=text, sub=sub.json(), real=real_sub.json())
    server.stop()


def test_twin_is_listed_beside_the_manifest_sequences(setup):
    server, manifest = setup["server"], setup["manifest"]
    with server.client() as c:
        listed = c.get("/api/sequences").json()
        one = c.get(f"/api/sequences/{TWIN.lower()}")
        page = c.get("/sequences").text
        assert c.get("/api/sequences/Twin-Nowhere").status_code == 404
    names = [s["name"] for s in listed]
    assert names == [s.name for s in manifest.sequences] + [TWIN]  # the shadowing folder is not listed twice
    twin = listed[-1]
    assert one.status_code == 200 and one.json() == twin
    assert twin["digital_twin"] and twin["release"] == "digital twin" and twin["environment"] == "indoor"
    assert twin["duration_s"] == 4.0 and twin["scorable"] and twin["bags"] == [setup["sim"].bag.name]
    info = twin["twin"]
    assert info["scene"] == "indoor_lab" and info["sensors"] == ["OS0", "Avia"] and info["resolution"] == "512x10"
    assert info["extrinsics"] == "perturbed" and not info["mocap"] and info["files"]["trajectory"].endswith(".tum")
    assert "indoor_lab" in info["summary"] and info["summary"] == twin["description"]
    assert TWIN in page and "digital twin" in page and "indoor_lab" in page


def test_a_folder_named_like_a_manifest_sequence_is_ignored_with_a_warning(setup):
    server = setup["server"]
    with server.client() as c:
        shadow = c.get(f"/api/sequences/{SHADOW}").json()
    assert not shadow["digital_twin"] and shadow["release"] == "enhanced" and shadow["twin"] is None
    assert shadow["ground_truth_kind"] == "MOCAP"
    assert shadow["bags"] == [setup["sim"].bag.name]  # still that sequence's local data, for its jobs
    assert f"sequences/{SHADOW}: not a digital-twin sequence" in server.log()
    # its submission was scored against the manifest's ground truth, not the twin run in the folder
    assert setup["real"]["gt_file"].startswith("data/") and setup["real"]["ape_mean"] < 0.2


def test_upload_is_scored_with_the_twin_truth_and_extrinsic(setup):
    sub, manifest = setup["sub"], setup["manifest"]
    est = parse_trajectory(setup["text"].encode(), "est.tum").trajectory
    expected = evaluate_ape(setup["truth"], est, ApeConfig(align="se3", extrinsic=setup["extrinsic"]))
    published = evaluate_ape(setup["truth"], est, ApeConfig(align="se3",
                                                            extrinsic=manifest.extrinsic("OS0").matrix()))
    assert sub["status"] == "scored" and not sub["diverged"]
    assert sub["gt_file"] == f"sequences/{TWIN}/{setup['sim'].trajectory.name}"
    assert sub["matched"] == expected.matched > 30
    assert sub["ape_mean"] == pytest.approx(expected.stats["mean"], rel=0, abs=1e-12)
    assert sub["ape_std"] == pytest.approx(expected.stats["std"], rel=0, abs=1e-12)
    assert sub["ape_rmse"] == pytest.approx(expected.stats["rmse"], rel=0, abs=1e-12)
    assert abs(published.stats["mean"] - expected.stats["mean"]) > 1e-6  # the extrinsic used matters
    assert 0.002 < sub["ape_mean"] < 0.2
    with setup["server"].client() as c:
        served = parse_trajectory(c.get(f"/api/sequences/{TWIN}/groundtruth").content, "gt.tum").trajectory
    np.testing.assert_allclose(served.positions, setup["truth"].positions, atol=1e-9)


def test_upload_for_a_lidar_the_twin_did_not_simulate_is_rejected(setup):
    with setup["server"].client(setup["tokens"]["owner"]) as owner:
        r = upload(owner, setup["text"], sequence=TWIN, sensor="OS1")
        form = owner.get(f"/submit?sequence={TWIN}").text
    assert r.status_code == 422 and "OS0, Avia" in r.text and "sensor" in r.text
    assert f'value="{TWIN}" selected' in form


def test_leaderboard_ranks_the_twin_on_its_own_page_only(setup):
    sub, real = setup["sub"], setup["real"]
    with setup["server"].client() as c:
        per_seq = c.get(f"/api/leaderboard?sequence={TWIN}").json()
        overall = c.get("/api/leaderboard").json()
        indoor = c.get("/api/leaderboard?environment=indoor").json()
        page = c.get(f"/leaderboard?sequence={TWIN}").text
        overall_page = c.get("/leaderboard").text
    assert per_seq["digital_twin"] and per_seq["sequence_environment"] == "indoor"
    row = next(r for r in per_seq["rows"] if r["submission_id"] == sub["id"])
    assert row["ape_mean"] == sub["ape_mean"] and row["source"] == "submission"
    assert not any(r["source"] == "published" for r in per_seq["rows"])
    for board in (overall, indoor):
        assert TWIN not in board["sequences"] and board["twins"] == [TWIN] and not board["digital_twin"]
        mine = [r for r in board["rows"] if r["method"] == "TwinSLAM"]
        # the same method on the real Indoor06 only: its twin score is not in the overall mean
        assert len(mine) == 1 and mine[0]["sequences"] == 1 and mine[0]["ape_mean"] == real["ape_mean"]
        assert mine[0]["submission_id"] == real["id"]
    assert "TwinSLAM" in page and f'<option value="{TWIN}" selected' in page
    assert f'<option value="{TWIN}"' in overall_page


def test_score_job_runs_on_the_twin_sequence(setup):
    server, sub = setup["server"], setup["sub"]
    with server.client(setup["tokens"]["admin"]) as admin:
        r = admin.post("/api/jobs", json={"kind": "score", "sequence": TWIN.upper()})
        assert r.status_code == 202, r.text
        job = wait_job(admin, r.json()["id"], ("succeeded", "failed"), timeout=120)
        after = admin.get(f"/api/submissions/{sub['id']}").json()
        missing = admin.post("/api/jobs", json={"kind": "score", "sequence": "Twin-Nowhere"})
    assert job["status"] == "succeeded", (job["error"], job["log_tail"])
    assert job["sequence"] == TWIN and job["result"]["scored"] == [sub["id"]] and not job["result"]["failed"]
    assert job["artifacts_dir"] and f"sequences/{TWIN}/jobs/" in job["artifacts_dir"]
    assert after["ape_mean"] == pytest.approx(sub["ape_mean"], rel=0, abs=1e-12)
    assert missing.status_code == 404 and TWIN in missing.json()["detail"]


def test_calibrate_job_finds_the_twin_bag(setup):
    server = setup["server"]
    with server.client(setup["tokens"]["admin"]) as admin:
        r = admin.post("/api/jobs", json={"kind": "calibrate", "sequence": TWIN,
                                          "params": {"config": {"sensors": ["Avia"], "moments": 1}}})
        assert r.status_code == 202, r.text
        job = wait_job(admin, r.json()["id"], ("succeeded", "failed"), timeout=600)
        seq = admin.get(f"/api/sequences/{TWIN}").json()
    assert job["status"] == "succeeded", (job["error"], job["log_tail"][-2000:])
    assert f"jobs/{job['id']}/calibration.json" in seq["calibration"]


def markers(setup, text: str) -> set[str]:
    """Strings only a response leaking the twin truth or the per-pose errors of `text` would contain."""
    truth = setup["truth"]
    est = parse_trajectory(text.encode(), "est.tum").trajectory
    result = evaluate_ape(truth, est, ApeConfig(align="se3", extrinsic=setup["extrinsic"]))
    values = list(truth.positions[np.linspace(0, len(truth) - 1, 40).astype(int)].ravel())
    values += list(result.errors[np.linspace(0, len(result.errors) - 1, 40).astype(int)])
    found = {f"{v:.6f}" for v in values if abs(v) > 0.01} | {repr(float(v)) for v in values if abs(v) > 0.01}
    return {m for m in found if len(m.lstrip("-")) >= 8}


def _sensor_poses(truth, extrinsic: np.ndarray, index: np.ndarray) -> str:
    """The twin's exact OS0 poses (T_world_sensor = T_world_base @ E) at the given truth rows, as TUM."""
    positions, quats = matrices_to_pose(pose_matrices(truth.positions[index], truth.quaternions[index]) @ extrinsic)
    return "\n".join(" ".join(f"{v:.9f}" for v in (t, *p, *q))
                     for t, p, q in zip(truth.stamps[index], positions, quats, strict=True)) + "\n"


def test_compare_view_shows_the_leaderboards_score(setup):
    """The viewer's Compare computation (its data layer, candidates and overlay) on the submissions of the
    live server gives exactly the leaderboard's figures: a perfect sensor-frame estimate scores 0 with the
    twin's own extrinsic (not ~0.6 mm as with the published one), and a run the leaderboard calls N/A is N/A."""
    from lidarbench.web.viewer.compare_view import compute_overlay, load_candidate, score_text, submission_candidates
    from lidarbench.web.viewer.data import ViewerSettings, sequence_files

    server, manifest, truth = setup["server"], setup["manifest"], setup["truth"]
    every = np.arange(0, len(truth), 20)
    perfect = _sensor_poses(truth, setup["extrinsic"], every)
    lost = twin_estimate(truth, setup["extrinsic"], seed=5, noise=8.0)  # RMSE above 5 m: diverged, N/A
    with server.client(setup["tokens"]["owner"]) as owner:
        sent = [upload(owner, text, sequence=TWIN, method=method, sensor="OS0", frame="sensor")
                for method, text in (("Perfect", perfect), ("Lost", lost))]
    assert all(r.status_code == 201 for r in sent), [r.text for r in sent]
    ids = [r.json()["id"] for r in sent]
    with server.client() as c:
        board = {r["submission_id"]: r for r in c.get(f"/api/leaderboard?sequence={TWIN}").json()["rows"]}
        served = {i: c.get(f"/api/submissions/{i}").json() for i in ids}
    settings = ViewerSettings(data_dir=server.data)
    files = sequence_files(settings, TWIN, manifest)
    assert files.benchmark is not None and files.benchmark.ground_truth.label == served[ids[0]]["gt_file"]
    reference = files.benchmark.ground_truth.load()
    candidates = {c.submission_id: c for c in submission_candidates(settings.database_url, TWIN)}
    assert set(ids) <= set(candidates) and setup["sub"]["id"] in candidates
    for sub_id, candidate in candidates.items():
        est = load_candidate(candidate, settings.database_url)
        shown = compute_overlay(files.benchmark, manifest, reference, est, candidate, (255, 0, 0), np.zeros(3), "se3")
        sub = served.get(sub_id) or setup["sub"]
        assert shown.score.diverged == sub["diverged"], sub_id
        for figure in ("ape_mean", "ape_std", "ape_rmse"):
            value = getattr(shown.score, figure)
            assert (value is None) == (sub[figure] is None), (sub_id, figure)  # N/A on both sides
            assert value is None or value == pytest.approx(sub[figure], rel=0, abs=1e-12), (sub_id, figure)
        if sub_id in board and board[sub_id]["ape_mean"] is not None:
            assert board[sub_id]["ape_mean"] == pytest.approx(shown.score.ape_mean, rel=0, abs=1e-12)
    perfect_shown = compute_overlay(files.benchmark, manifest, reference, load_candidate(candidates[ids[0]],
                                    settings.database_url), candidates[ids[0]], (0, 0, 0), np.zeros(3), "se3")
    assert perfect_shown.score.ape_rmse < 1e-6
    with_published = evaluate_ape(reference, parse_trajectory(perfect.encode(), "p.tum").trajectory,
                                  ApeConfig(align="se3", extrinsic=manifest.extrinsic("OS0").matrix()))
    assert with_published.stats["rmse"] > 1e-4  # the test fails if the viewer used the published extrinsic
    assert served[ids[1]]["diverged"] and served[ids[1]]["ape_mean"] is None
    lost_shown = compute_overlay(files.benchmark, manifest, reference, load_candidate(candidates[ids[1]],
                                 settings.database_url), candidates[ids[1]], (0, 0, 0), np.zeros(3), "se3")
    assert "N/A" in score_text(lost_shown) and "rmse" not in score_text(lost_shown)


def test_hidden_twin_ground_truth_is_served_by_no_route(setup):
    """Last in the module: the walk deletes the submission it is given (through the page's delete form)."""
    server, tokens = setup["server"], setup["tokens"]
    text = twin_estimate(setup["truth"], setup["extrinsic"], seed=2)
    with server.client(tokens["admin"]) as admin, server.client(tokens["owner"]) as owner:
        assert owner.patch(f"/api/sequences/{TWIN}", json={"hidden_ground_truth": True}).status_code == 403
        r = admin.patch(f"/api/sequences/{TWIN}", json={"hidden_ground_truth": True})
        assert r.status_code == 200 and r.json()["hidden_ground_truth"] and r.json()["digital_twin"]
        sub = upload(owner, text, sequence=TWIN, method="HideTwin").json()
        job = admin.post("/api/jobs", json={"kind": "score", "params": {"submission_id": sub["id"]}}).json()
        wait_job(admin, job["id"], ("succeeded",))
        assert owner.get(f"/api/sequences/{TWIN}/groundtruth").status_code == 403
        assert owner.get(f"/api/submissions/{sub['id']}/score").status_code == 403
    assert sub["ape_mean"] is not None  # still scored on the server
    secret = markers(setup, text)
    assert len(secret) > 100
    app = create_app(Settings(data_dir=server.data))
    assert (("GET", f"/api/sequences/{TWIN}/groundtruth")
            in all_requests(app, TWIN, sub["id"], job["id"]))
    seen = walk(server, app, tokens, TWIN, sub["id"], job["id"])
    for method, path, who, status, body in seen:
        leaked = [m for m in secret if m in body]
        assert not leaked, f"{method} {path} as {who} ({status}) contains twin ground truth values {leaked[:5]}"
        assert 'class="gt"' not in body, f"{method} {path} as {who} draws the ground-truth path"
    # the check can fail: once visible again, the same markers are in the served ground truth
    with server.client(tokens["admin"]) as admin:
        admin.patch(f"/api/sequences/{TWIN}", json={"hidden_ground_truth": False})
        served = admin.get(f"/api/sequences/{TWIN}/groundtruth").text
    assert any(m in served for m in secret)

