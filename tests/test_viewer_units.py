"""The viewer's plain parts: links, clock, downsampling, colouring, pose track, map levels, the
error plot's cursor, and reading the data directory and the server's database."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import SHORT_TWIN
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.write import format_trajectory
from lidarbench.web.viewer.compare_view import Overlay, error_plot_data
from lidarbench.web.viewer.data import (
    ViewerSettings,
    list_submissions,
    sequence_files,
    sequence_names,
    submission_file,
)
from lidarbench.web.viewer.links import Selection, parse_selection, viewer_link
from lidarbench.web.viewer.map_view import build_levels
from lidarbench.web.viewer.playback import (
    Clock,
    Downsampler,
    FpsMeter,
    PoseTrack,
    colour_frames,
    frames_window,
    precision_for,
    prepare_cloud,
    step_stamp,
)


def _ws_path(link: str) -> str:
    """What the browser puts on the websocket request line for a `?websocket=` link."""
    ws = link.split("?websocket=", 1)[1]
    return "/" + ws.split("://", 1)[1].split("/", 1)[1]


def test_link_round_trip_through_the_websocket_path():
    link = viewer_link("http://h:8080/", "Indoor 06", [3, 5], view="Compare")
    assert link.startswith("http://h:8080/?websocket=ws://h:8080/")
    assert parse_selection(_ws_path(link)) == Selection("Indoor 06", (3, 5), "Compare")
    assert viewer_link("https://x.org/v", "A").split("?websocket=")[1].startswith("wss://x.org/v/")
    assert viewer_link("http://h:1") == "http://h:1/"


def test_the_websocket_link_read_from_the_pages_query():
    """client_link.page_query reads the page's query string: the websocket form arrives as that."""
    from urllib.parse import urlsplit

    link = viewer_link("http://h:8080/", "Indoor 06", [3, 5], view="Compare")
    assert parse_selection("?" + urlsplit(link).query) == Selection("Indoor 06", (3, 5), "Compare")


def test_parse_selection_plain_query_and_junk():
    assert parse_selection("?sequence=Road03&submission=7,x,7&view=Map") == Selection("Road03", (7,), "Map")
    assert parse_selection("") == Selection()
    assert parse_selection("/favicon.ico") == Selection()


def test_clock_plays_loops_and_steps():
    c = Clock(10.0, 20.0)
    assert c.t == 10.0 and not c.advance(1.0)
    c.playing, c.speed = True, 4.0
    assert c.advance(1.0) and c.t == pytest.approx(14.0)
    c.advance(2.0)
    assert c.t == pytest.approx(12.0)  # looped past the end
    c.loop = False
    c.advance(100.0)
    assert c.t == 20.0 and not c.playing
    stamps = np.array([10.0, 10.1, 10.2, 10.3])
    assert step_stamp(stamps, 10.1, 1) == 10.2 and step_stamp(stamps, 10.1, -1) == 10.0
    assert step_stamp(stamps, 10.3, 1) == 10.3
    assert frames_window(stamps, 10.25, 2).tolist() == [10.1, 10.2]
    assert frames_window(stamps, 9.0, 3).tolist() == [10.0]


def _cloud(n: int) -> np.ndarray:
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("time", "<f4")])
    rng = np.random.default_rng(1)
    c = np.zeros(n, dt)
    c["x"], c["y"], c["z"] = rng.uniform(-20, 20, (3, n))
    c["intensity"] = rng.uniform(0, 100, n)
    c["time"] = np.linspace(0, 0.1, n)
    c[:100]["x"] = c[:100]["y"] = c[:100]["z"] = 0  # no-return points
    return c


def test_prepare_cloud_budget_validity_and_transform():
    cloud = _cloud(131_072)
    m = np.eye(4)
    m[:3, 3] = [1.0, 2.0, 3.0]
    sampler = Downsampler()
    f = prepare_cloud(cloud, "OS0", 5.0, m, 20_000, sampler, t0=4.0)
    assert len(f.xyz) == 20_000 and f.xyz.dtype == np.float32
    assert not np.any(np.all(f.xyz == m[:3, 3], axis=1))  # zero returns dropped before the transform
    assert f.time.min() >= 1.0 and f.time.max() <= 1.1 + 1e-6
    again = prepare_cloud(cloud, "OS0", 5.0, m, 20_000, sampler, t0=4.0)
    assert np.array_equal(f.xyz, again.xyz)  # stable subset: no flicker between identical frames
    full = prepare_cloud(cloud, "OS0", 5.0, m, None, sampler)
    assert len(full.xyz) == 131_072 - 100
    colours = colour_frames([f], "intensity", "OS0")
    assert colours.shape == (20_000, 3) and len(np.unique(colours, axis=0)) > 50
    assert colour_frames([f], "sensor", "OS0").shape == (3,)  # one colour for the cloud


def test_precision_switches_far_from_origin():
    assert precision_for(np.array([[30.0, 0, 0]], np.float32)) == "float16"
    assert precision_for(np.array([[300.0, 0, 0]], np.float32)) == "float32"


def test_pose_track_interpolates_and_recentres():
    stamps = np.array([0.0, 1.0, 2.0])
    pos = np.array([[1000.0, 0, 0], [1001.0, 0, 0], [1001.0, 1.0, 0]])
    yaw90 = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    quats = np.array([[0, 0, 0, 1.0], yaw90, yaw90])
    track = PoseTrack(Trajectory(stamps, pos, quats))
    assert np.allclose(track.origin, [1000, 0, 0])
    m = track.pose(0.5)
    assert np.allclose(m[:3, 3], [0.5, 0, 0])
    assert np.isclose(np.degrees(np.arctan2(m[1, 0], m[0, 0])), 45.0)
    assert np.allclose(track.pose(9.0)[:3, 3], [1.0, 1.0, 0])
    assert np.allclose(track.trail(1.5)[-1], [1.0, 0.5, 0])


def test_fps_meter():
    meter = FpsMeter(window_s=2.0)
    for i in range(21):
        meter.tick(100.0 + i * 0.1)
    assert meter.fps == pytest.approx(10.0)


@pytest.mark.slow
def test_map_levels_for_a_multi_million_point_map_far_from_origin():
    rng = np.random.default_rng(0)
    n = 2_000_000
    xyz = rng.uniform([0, 0, 0], [200, 200, 10], (n, 3)) + np.array([4.0e5, 6.6e6, 0.0])
    levels = build_levels(Path("big.pcd"), xyz)
    sizes = [len(lv.xyz) for lv in levels.levels]
    assert sizes[0] == n and sizes == sorted(sizes, reverse=True) and sizes[-1] <= 50_000
    # Re-centred float32 positions keep sub-millimetre accuracy 6600 km from the origin;
    # float32 without re-centring would be off by up to 25 cm there.
    back = levels.levels[0].xyz.astype(np.float64) + levels.centre
    assert np.abs(back - xyz).max() < 1e-3
    assert np.abs(xyz.astype(np.float32).astype(np.float64) - xyz).max() > 0.05
    # Tiles: full resolution next to the camera, coarser with distance, all within the budget.
    camera = np.array([-100.0, -100.0, 5.0])  # over the map's corner
    plan = levels.plan(camera, 3_000_000)
    near = min(levels.tiles, key=lambda t: np.linalg.norm(levels.tile_centres[levels.tiles.index(t)] - camera))
    far = max(levels.tiles, key=lambda t: np.linalg.norm(levels.tile_centres[levels.tiles.index(t)] - camera))
    assert plan[near] == 0 and plan[far] > plan[near]
    assert set(levels.plan(None, 3_000_000).values()) == {0}
    for budget in (1_000_000, 100_000):
        tight = levels.plan(camera, budget)
        total = sum(levels.levels[lvl].count(t) for t, lvl in tight.items())
        assert total <= budget and tight[near] <= tight[far]
    total_points = sum(levels.levels[0].count(t) for t in levels.tiles)
    assert total_points == n


def test_error_plot_cursor_follows_time():
    o = Overlay(None, (1, 2, 3), np.array([0.0, 10.0]), np.array([0.1, 0.3]), np.zeros((2, 3)), {}, 1.0, [])
    data = error_plot_data([o], 0.0, 10.0, 4.0)
    xs, err, cursor = data
    assert len(xs) == len(err) == len(cursor) and np.all(np.diff(xs) >= 0)
    assert all(np.isfinite(a).all() for a in data)  # uPlot's autoscale breaks on NaN
    peak = int(np.argmax(cursor))
    assert xs[peak] == 4.0 and cursor[peak] >= err.max() and err[peak] == pytest.approx(0.18)


def test_sequence_files_in_the_data_directory(tmp_path, place_twin):
    from lidarbench.pipeline.calibration.extrinsics import ExtrinsicsError, read_extrinsics
    from lidarbench.pipeline.manifest import load_manifest

    seq = tmp_path / "sequences" / "Twin07"
    run = place_twin(SHORT_TWIN, seq)
    settings = ViewerSettings(data_dir=tmp_path)
    names = sequence_names(settings)
    assert names[0] == "Twin07" and "Indoor06" in names
    f = sequence_files(settings, "twin07")
    assert f.bag == run.bag and f.map is None  # the twin's scene mesh is not a map
    # A twin sequence is scored (and compared) against its exact truth with its own extrinsics.
    assert f.ground_truth == run.trajectory and not f.in_manifest and f.twin is not None
    assert f.benchmark is not None and f.benchmark.twin and f.benchmark.ground_truth.path == run.trajectory
    assert f.extrinsics_json == run.extrinsics
    assert set(read_extrinsics(f.extrinsics_json, load_manifest())) == {"OS0", "OS1", "Velo", "Avia"}
    (seq / "maps").mkdir()
    (seq / "maps" / "gt_map.pcd").write_text("")
    assert sequence_files(settings, "Twin07").map == seq / "maps" / "gt_map.pcd"
    shipped = sequence_files(settings, "Indoor06")
    assert shipped.directory is None and shipped.ground_truth.name == "GT_indoor06.csv"
    assert shipped.benchmark is not None and not shipped.benchmark.twin
    # The same run in the folder of a dataset sequence is that sequence's local data: the benchmark is the
    # dataset's, never the twin truth found by its file name.
    place_twin(SHORT_TWIN, tmp_path / "sequences" / "Indoor07")
    local = sequence_files(settings, "Indoor07")
    assert local.bag is not None and local.ground_truth.name == "GT_indoor07.csv" and not local.benchmark.twin
    assert local.extrinsics_json is not None and "dataset" in local.notes[0]  # clouds drawn as recorded
    bad = seq / "bad_extrinsics.json"
    bad.write_text("[1, 2")
    with pytest.raises(ExtrinsicsError, match="bad_extrinsics.json"):
        read_extrinsics(bad, load_manifest())


def test_submissions_from_the_servers_database(tmp_path):
    from lidarbench.server.db import prepare
    from lidarbench.server.models import Submission, User

    url = f"sqlite:///{tmp_path / 'lidarbench.db'}"
    assert list_submissions(url) == []  # no database yet
    _, factory = prepare(url)
    traj = Trajectory(np.array([0.0, 1.0]), np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    raw = format_trajectory(traj, "tum").encode()
    with factory() as db:
        u = User(name="bob", token_hash="1" * 64)
        db.add(u)
        db.flush()
        for seq in ("Indoor06", "Indoor06", "Road03"):
            db.add(Submission(user_id=u.id, sequence=seq, method="kiss", sensor="OS0", frame="base_link",
                              filename="a.tum", format="tum", raw=raw, raw_sha256="0" * 64, ape_rmse=0.12))
        db.commit()
        from datetime import datetime

        db.get(Submission, 2).deleted_at = datetime(2026, 1, 1)
        db.commit()
    subs = list_submissions(url, "indoor06")
    assert [s.id for s in subs] == [1] and subs[0].user == "bob" and subs[0].ape_rmse == 0.12
    info, data = submission_file(url, 1)
    assert data == raw and info.filename == "a.tum"
    with pytest.raises(KeyError, match="#2"):
        submission_file(url, 2)


def test_lidarbench_view_prints_a_working_url(tmp_path):
    import subprocess
    import sys
    import urllib.request

    proc = subprocess.Popen([sys.executable, "-m", "lidarbench", "view", "--data", str(tmp_path), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = ""
        while "lidarbench viewer:" not in line:
            line = proc.stdout.readline()
            assert line, "lidarbench view exited without printing its URL"
        url = line.split("lidarbench viewer:", 1)[1].split()[0]
        assert not url.endswith(":0/")
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read(2000).lower()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_lidarbench_view_rejects_a_missing_trajectory(tmp_path):
    from lidarbench.cli import main

    assert main(["view", "--data", str(tmp_path), "--trajectory", f"x={tmp_path / 'nope.tum'}"]) == 2


def test_calibration_job_output_is_read_as_the_calibrated_set(tmp_path, place_twin):
    """A calibration.json written by pipeline.calibration becomes the "calibrated" extrinsics of the
    sequence, completed with the reference OS0 (issue 15: drawn turned 45 degrees without it), and its
    residuals reach the overlay's table."""
    from lidarbench.pipeline.calibration import CalibrationResult, SensorCalibration
    from lidarbench.pipeline.calibration.residuals import Residuals
    from lidarbench.pipeline.calibration.result import difference
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.web.viewer.context import extrinsic_sets
    from lidarbench.web.viewer.data import read_calibration_residuals

    manifest = load_manifest()
    seq = tmp_path / "sequences" / "Twin07"
    place_twin(SHORT_TWIN, seq)
    published = manifest.extrinsic("OS1").matrix()
    moved = published.copy()
    moved[:3, 3] += [0.02, 0.0, 0.0]
    res = Residuals(0.012, 0.8, 5000)
    result = CalibrationResult(sensors=[SensorCalibration(
        "OS1-64", "os1_sensor", moved, published, res, Residuals(0.03, 0.7, 5000), difference(moved, published),
        [1.0])])
    result.write(seq / "calib")
    files = sequence_files(ViewerSettings(data_dir=tmp_path), "Twin07", manifest)
    assert files.calibration == seq / "calib" / "calibration.json"
    sets, errors = extrinsic_sets(manifest, files)
    assert not errors and set(sets) == {"nominal", "published", "calibrated", "twin"}
    calibrated = sets["calibrated"]
    assert np.allclose(calibrated["OS1"], moved)
    assert np.allclose(calibrated["OS0"], manifest.extrinsic("OS0").matrix())  # the reference, kept
    assert set(calibrated.filled) == {"Velo", "Avia", "Hori"} and "published extrinsic used" in calibrated.note()
    stored = read_calibration_residuals(files.calibration)
    assert stored["OS1"]["residuals"]["median_point_to_plane_m"] == 0.012
    # A calibration.json from before the reference was recorded: the OS0 is filled, and said to be.
    legacy = seq / "old" / "calibration.json"
    legacy.parent.mkdir()
    legacy.write_text(json.dumps({"reference": "OS0-128", "sensors": [result.sensors[0].to_dict(manifest)]}))
    old_sets, _ = extrinsic_sets(manifest, replace(files, calibration=legacy))
    assert "OS0" in old_sets["calibrated"].filled
    assert np.allclose(old_sets["calibrated"]["OS0"], manifest.extrinsic("OS0").matrix())


def _driver_clouds(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE, OUSTER_DTYPE, VELODYNE_DTYPE

    out = {}
    for key, dtype in (("OS0", OUSTER_DTYPE), ("Velo", VELODYNE_DTYPE), ("Avia", LIVOX_POINT_DTYPE)):
        c = np.zeros(n, dtype)
        c["x"], c["y"], c["z"] = rng.uniform(-20, 20, (3, n)).astype(np.float32)
        c["x"][:50] = np.nan  # invalid returns
        c["x"][50:100] = c["y"][50:100] = c["z"][50:100] = 0.0
        names = dtype.names
        if "intensity" in names:
            c["intensity"] = rng.uniform(0, 300, n)
        if "reflectivity" in names:
            c["reflectivity"] = rng.integers(0, 255, n)
        if "t" in names:
            c["t"] = rng.integers(0, 100_000_000, n)  # ns since the scan start
        if "time" in names:
            c["time"] = rng.uniform(-0.1, 0.0, n)
        if "offset_time" in names:
            c["offset_time"] = rng.integers(0, 100_000_000, n)
        out[key] = c
    return out


def test_driver_layout_path_equals_the_normalised_one(tmp_path):
    """SequenceSource.cloud + prepare_cloud on the driver's layout (only the kept points
    normalised) gives exactly what the reader's normalised frame_at gives, for Ouster, Velodyne
    and Livox (which takes the frame_at path) in a real bag."""
    from lidarbench.pipeline.bags.writer import BagWriter
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.web.viewer.source import SequenceSource

    rng = np.random.default_rng(11)
    clouds = _driver_clouds(rng, 30_000)
    with BagWriter(tmp_path / "drv.bag") as bag:
        for i in range(3):
            for key, c in clouds.items():
                if key == "Avia":
                    bag.livox(key, 1_700_000_000.0 + i * 0.1, c)
                else:
                    bag.pointcloud2(key, 1_700_000_000.0 + i * 0.1, c)
    source = SequenceSource(tmp_path / "drv.bag", load_manifest())
    m = np.eye(4)
    m[:3, 3] = [0.5, -1.0, 2.0]
    try:
        for key in ("OS0", "Velo", "Avia"):
            t = source.stamps(key)[1]
            raw = source.cloud(key, t)
            ref = source.frame(key, t)
            assert raw.normalised == (key == "Avia") and abs(raw.stamp - ref.stamp) < 1e-9
            assert source.nearest_stamp(key, t + 0.04) == t
            for budget in (5_000, None):
                a = prepare_cloud(raw.points, key, raw.stamp, m, budget, Downsampler(), t0=t - 1, stamp_ns=raw.stamp_ns)
                b = prepare_cloud(ref.points, key, ref.stamp, m, budget, Downsampler(), t0=t - 1)
                assert len(a.xyz) == (budget or 30_000 - 100)
                for field in ("xyz", "intensity", "time"):
                    assert np.array_equal(getattr(a, field), getattr(b, field)), (key, budget, field)
            assert np.ptp(a.intensity) > 0 and np.ptp(a.time) > 0.01
    finally:
        source.close()


def test_downsampler_reads_a_prefix_but_keeps_the_first_valid_in_permutation_order():
    """The subset is the first `budget` valid points of the sensor's permutation whatever share
    of the frame is invalid (the prefix it reads grows and shrinks frame to frame)."""
    rng = np.random.default_rng(2)
    n, budget = 50_000, 8_000
    sampler = Downsampler()
    perm = sampler._perm(n)[0]
    for invalid_share in (0.0, 0.7, 0.95, 0.1, 0.0):
        xyz = rng.uniform(-5, 5, (3, n)).astype(np.float32)
        bad = rng.random(n) < invalid_share
        xyz[0, bad] = np.nan
        valid = ~bad
        expected = np.sort(perm[valid[perm]][:budget])
        got = sampler.select(xyz[0], xyz[1], xyz[2], budget)
        assert np.array_equal(got, expected), invalid_share


def test_a_flat_ceiling_is_found_and_open_ground_has_none():
    from lidarbench.web.viewer.map_view import CEILING_BAND_M, find_ceiling

    rng = np.random.default_rng(2)
    walls = rng.uniform(-1.0, 1.8, 20_000)
    ceiling = rng.uniform(1.9, 1.95, 8_000)  # a room's flat top, as dense as the lab twin's (28%)
    cut = find_ceiling(np.concatenate([walls, ceiling]))
    assert cut is not None and cut == pytest.approx(1.95 - CEILING_BAND_M, abs=1e-3)
    trees = rng.uniform(-1.0, 12.0, 20_000)  # a forest: heights spread, no dense top layer
    assert find_ceiling(trees) is None and find_ceiling(np.zeros(0)) is None
