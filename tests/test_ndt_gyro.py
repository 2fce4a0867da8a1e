"""Deskew from a gyro: the integral itself, and sequential NDT of swept scans from a platform that sways in roll
and pitch (as a pushed cart does) with the rotation from a noisy, biased gyro against from the poses alone."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.ndt import NdtConfig, NdtMap, localize_sequence
from lidarbench.pipeline.ndt.gyro import GyroRotations
from ndt_synthetic import SCENE_SHIFT, LidarPattern, SyntheticScene, default_viewpoints
from scipy.spatial.transform import Rotation

PATTERN = LidarPattern(rings=64, columns=512)
RATE_HZ = 10.0
STILL_S = 1.0  # the platform stands for this long, then pushes off


def test_integral_removes_the_bias_seen_while_still():
    t = np.arange(0.0, 3.0, 0.005)
    true_rate = np.where(t[:, None] < 1.0, 0.0, np.array([0.2, -0.1, 0.5]))
    bias = np.array([0.003, -0.002, 0.001])
    to_lidar = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    gyro = GyroRotations.from_imu(t, true_rate @ to_lidar + bias, to_lidar, still=[(0.0, 0.99)])  # imu = R^T lidar
    assert np.allclose(gyro.bias, bias)
    rv = gyro.rotvecs(2.0, np.array([0.0, 0.05, 0.1, 0.05]))
    assert np.allclose(rv[0], 0.0) and np.allclose(rv[1], rv[3])
    assert np.allclose(rv[2], 0.1 * np.array([0.2, -0.1, 0.5]), atol=1e-12)
    assert gyro.covers(1.0, 2.9) and not gyro.covers(2.9, 3.1)


def _pose(t: np.ndarray) -> np.ndarray:
    """Sensor poses (N, 4, 4): still, then along x at 1 m/s^2 up to 0.8 m/s with a roll/pitch sway (1 deg at 2.1 and
    2.7 Hz, growing over the first second of motion)."""
    moving = np.clip(t - STILL_S, 0.0, None)
    sway = np.minimum(moving, 1.0)
    out = np.tile(np.eye(4), (len(t), 1, 1))
    roll = np.radians(1.0) * sway * np.sin(2 * np.pi * 2.1 * t)
    pitch = np.radians(1.0) * sway * np.sin(2 * np.pi * 2.7 * t + 1.0)
    out[:, :3, :3] = Rotation.from_euler("xyz", np.stack([roll, pitch, np.zeros_like(t)], 1)).as_matrix()
    out[:, 0, 3] = -6.0 + SCENE_SHIFT[0] + np.where(moving < 0.8, 0.5 * moving**2, 0.32 + 0.8 * (moving - 0.8))
    out[:, 1, 3] = SCENE_SHIFT[1]
    out[:, 2, 3] = 1.1 + SCENE_SHIFT[2]
    return out


def _swept_scan(scene: SyntheticScene, stamp: float, rng: np.random.Generator) -> tuple:
    """One sweep: column c fired at stamp + c / (columns * rate) from the pose of that instant; points in the
    sensor frame of their own instant, as a driver publishes them."""
    dirs = PATTERN.directions().reshape(PATTERN.rings, PATTERN.columns, 3)
    offsets = np.arange(PATTERN.columns) / (PATTERN.columns * RATE_HZ)
    poses = _pose(stamp + offsets)
    world = np.einsum("cij,rcj->rci", poses[:, :3, :3], dirs).reshape(-1, 3)
    origins = np.broadcast_to(poses[:, :3, 3], (PATTERN.rings, PATTERN.columns, 3)).reshape(-1, 3)
    rays = np.hstack([origins, world]).astype(np.float32)
    hit = scene.cast(rays)
    ok = np.isfinite(hit) & (hit < PATTERN.max_range)
    r = hit[ok] + rng.normal(0.0, 0.005, int(ok.sum()))
    times = np.broadcast_to(offsets, (PATTERN.rings, PATTERN.columns)).reshape(-1)[ok]
    return stamp, dirs.reshape(-1, 3)[ok] * r[:, None], times


def _gyro(rng: np.random.Generator) -> GyroRotations:
    """A 200 Hz gyro in the sensor frame: the body rate by differences of the true poses, plus noise and bias."""
    t = np.arange(0.0, 4.0, 0.005)
    h = 1e-4
    rel = np.einsum("nji,njk->nik", _pose(t - h)[:, :3, :3], _pose(t + h)[:, :3, :3])
    rate = Rotation.from_matrix(rel).as_rotvec() / (2 * h)
    measured = rate + np.array([0.003, -0.002, 0.002]) + rng.normal(0.0, 0.002, rate.shape)
    return GyroRotations.from_imu(t, measured, np.eye(3), still=[(0.0, STILL_S)])


@pytest.fixture(scope="module")
def swept():
    scene = SyntheticScene()
    ndt_map = NdtMap.build(scene.map_points(default_viewpoints(), PATTERN, voxel=0.05), NdtConfig(resolution=0.75))
    rng = np.random.default_rng(7)
    stamps = np.arange(0.0, 3.5, 1.0 / RATE_HZ)
    return ndt_map, [_swept_scan(scene, float(s), rng) for s in stamps], stamps, _gyro(rng)


def _errors(poses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    et = np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    rel = Rotation.from_matrix(poses[:, :3, :3]).inv() * Rotation.from_matrix(truth[:, :3, :3])
    return float(np.sqrt(np.mean(et**2))), float(np.degrees(np.sqrt(np.mean(rel.magnitude() ** 2))))


def test_gyro_deskew_of_a_swaying_platform(swept):
    ndt_map, scans, stamps, gyro = swept
    config = NdtConfig(resolution=0.75, scan_voxel=0.15)
    truth = _pose(stamps)
    poses_only = localize_sequence(ndt_map, scans, truth[0], config)
    with_gyro = localize_sequence(ndt_map, scans, truth[0], config, gyro=gyro)
    moving = stamps > STILL_S + 0.5
    t_plain, r_plain = _errors(poses_only.poses[moving], truth[moving])
    t_gyro, r_gyro = _errors(with_gyro.poses[moving], truth[moving])
    assert not with_gyro.poor.any()
    assert t_gyro <= 0.005 and r_gyro <= 0.05, (t_gyro, r_gyro)
    # measured: 9.2 mm / 0.28 deg from the poses alone, 1.1 mm / 0.006 deg with the gyro
    assert t_gyro < 0.3 * t_plain and r_gyro < 0.3 * r_plain, (t_plain, r_plain, t_gyro, r_gyro)
