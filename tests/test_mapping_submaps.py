"""Deskew, submap integration and denoising on ray-cast synthetic clouds of a known mesh."""

import numpy as np
import open3d as o3d
import pytest
from lidarbench.pipeline.geometry import invert
from lidarbench.pipeline.mapping.config import DenoiseConfig, SubmapConfig
from lidarbench.pipeline.mapping.denoise import denoise, project_to_surfaces, voxel_mean
from lidarbench.pipeline.mapping.odometry import Odometry, deskew, frame_xyz
from lidarbench.pipeline.mapping.still import StillPeriod
from lidarbench.pipeline.mapping.submaps import integrate_submaps
from mapping_synthetic import TWO_MOVES, cone_frame, make_sequence, pose_at, room_mesh, scene_of, spin_frame


def distances(scene, points: np.ndarray, pose: np.ndarray = np.eye(4)) -> np.ndarray:
    world = points @ pose[:3, :3].T + pose[:3, 3]
    return scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()


@pytest.fixture(scope="module")
def room():
    mesh = room_mesh()
    return mesh, scene_of(mesh)


def test_deskew_undoes_motion_within_a_sweep(room):
    _, scene = room
    motion = [(0.0, 3.0, np.array([3.0, 1.0, 0.0]), np.deg2rad(60.0))]
    frame = spin_frame(scene, 1.5, motion, np.eye(4), np.random.default_rng(0), sigma=0.0)
    xyz, times = frame_xyz(frame.points)
    pose, before = pose_at(1.5, motion), pose_at(1.4, motion)
    raw = distances(scene, xyz, pose).mean()
    fixed = distances(scene, deskew(xyz, times, invert(before) @ pose, 0.1), pose).mean()
    assert raw > 0.01
    assert fixed < 0.1 * raw


def test_submaps_hold_the_still_frames_in_base_link():
    seq = make_sequence(9.0, motion=TWO_MOVES, spin=False)
    scene = scene_of(seq.mesh)
    stamps = np.arange(0.0, 9.0, 0.1)
    odometry = Odometry(stamps, np.array([invert(seq.truth[0]) @ pose_at(t, TWO_MOVES) for t in stamps]))
    periods = [StillPeriod(0.2, 1.8), StillPeriod(3.7, 5.3)]
    submaps = integrate_submaps(seq.cone, periods, odometry, seq.cone_extrinsic, SubmapConfig())
    assert [s.frames for s in submaps] == [16, 16]
    for s in submaps:
        mid = 0.5 * (s.period.start + s.period.stop)
        truth = pose_at(mid, TWO_MOVES)
        assert np.allclose(s.rough_pose, invert(seq.truth[0]) @ truth, atol=1e-9)
        d = distances(scene, s.points, truth)
        assert np.median(d) < 0.02  # raw returns: the 2 cm range noise
        assert d.max() < 0.15
    # the path between them, for how far the merge may move the second (straight: the first move's length)
    assert submaps[0].travelled_m == pytest.approx(0.0, abs=1e-9)
    assert submaps[1].travelled_m == pytest.approx(float(np.linalg.norm(TWO_MOVES[0][2])), rel=1e-3)


def test_periods_without_frames_give_no_submap():
    seq = make_sequence(3.0, motion=[], spin=False, cone_every=5)
    odometry = Odometry(np.array([0.0, 3.0]), np.tile(np.eye(4), (2, 1, 1)))
    submaps = integrate_submaps(seq.cone, [StillPeriod(0.0, 0.2), StillPeriod(0.6, 0.9)], odometry,
                                seq.cone_extrinsic, SubmapConfig())  # fmt: skip
    assert len(submaps) == 1 and submaps[0].frames == 1


def test_voxel_mean_averages_each_cell():
    pts = np.array([[0.001, 0.001, 0.001], [0.009, 0.009, 0.009], [0.5, 0.5, 0.5]])
    out = voxel_mean(pts, 0.01)
    assert len(out) == 2
    assert np.allclose(sorted(out[:, 0]), [0.005, 0.5])


@pytest.mark.parametrize("height", [0.0, 0.035, 0.0123])
def test_surface_projection_averages_noise_without_bias(height):
    rng = np.random.default_rng(1)
    n = 200_000
    pts = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), np.full(n, height)])
    pts[:, 2] += rng.normal(0, 0.02, n)
    out = project_to_surfaces(pts, 0.07, 0.1)
    residual = out[:, 2] - height
    assert abs(residual.mean()) < 0.001  # cell faces on the plane (height 0) must not bias the fit
    assert np.abs(residual).mean() < 0.003  # vs 1.6 cm before


def test_denoise_map_of_the_room_is_within_a_centimetre(room):
    mesh, scene = room
    rng = np.random.default_rng(2)
    frames = [cone_frame(scene, 0.1 * i, [], np.eye(4), rng, sigma=0.02, count=30000) for i in range(20)]
    raw = np.concatenate([frame_xyz(f.points)[0] for f in frames])
    before = distances(scene, raw).mean()
    out = denoise(raw, DenoiseConfig())
    after = distances(scene, out)
    assert before > 0.008
    assert after.mean() < 0.006
    assert len(out) > 0.2 * len(voxel_mean(raw, 0.01))
