"""Joint multi-moment GICP recovers a perturbed extrinsic on ray-cast clouds of a known room."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from lidarbench.pipeline.calibration.gicp import joint_gicp
from lidarbench.pipeline.calibration.residuals import residuals
from lidarbench.pipeline.calibration.result import difference
from lidarbench.pipeline.geometry import ypr_matrix

BOXES = [(12, 0.1, 3, -6, -4, 0), (12, 0.1, 3, -6, 4, 0), (0.1, 8, 3, -6, -4, 0), (0.1, 8, 3, 6, -4, 0),
         (12, 8, 0.1, -6, -4, -0.1), (12, 8, 0.1, -6, -4, 3), (1, 1, 1, 2, 1, 0), (0.5, 2, 1.5, -3, -2, 0),
         (0.4, 0.4, 3, 0, -2.5, 0), (2, 0.5, 0.8, -1, 2.5, 0)]
OS0_TO_BASE = ypr_matrix(0, 0, 0, np.pi / 4, 0, 0)
AVIA_TO_BASE = ypr_matrix(-0.0608, 0.2966, -0.1223, 0.0055, 0.0002, -0.0116)


@pytest.fixture(scope="module")
def scene() -> o3d.t.geometry.RaycastingScene:
    mesh = o3d.geometry.TriangleMesh()
    for sx, sy, sz, x, y, z in BOXES:
        mesh += o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((x, y, z))
    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return s


def _cast(scene, pose: np.ndarray, dirs: np.ndarray, noise: float, rng) -> np.ndarray:
    world = dirs @ pose[:3, :3].T
    rays = np.hstack([np.broadcast_to(pose[:3, 3], world.shape), world]).astype(np.float32)
    r = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    ok = np.isfinite(r) & (r > 0.3)
    return dirs[ok] * (r[ok] + rng.normal(0, noise, ok.sum()))[:, None]


def _spinning(rings: int = 128, columns: int = 1024) -> np.ndarray:
    el, az = np.meshgrid(np.radians(np.linspace(-45, 45, rings)), np.linspace(0, 2 * np.pi, columns, endpoint=False))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)


def _solid_state(rng, n: int = 150_000, half_deg: float = 35) -> np.ndarray:
    u = np.tan(rng.uniform(-1, 1, (n, 2)) * np.radians(half_deg))
    d = np.stack([np.ones(n), u[:, 0], u[:, 1]], -1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _moments(scene, rng, poses) -> tuple[list[np.ndarray], list[np.ndarray]]:
    targets, sources = [], []
    for x, y, yaw in poses:
        platform = ypr_matrix(x, y, 1.0, yaw, 0, 0)
        os0 = _cast(scene, platform @ OS0_TO_BASE, _spinning(), 0.015, rng)
        targets.append(os0 @ OS0_TO_BASE[:3, :3].T + OS0_TO_BASE[:3, 3])
        sources.append(_cast(scene, platform @ AVIA_TO_BASE, _solid_state(rng), 0.02, rng))
    return targets, sources


def test_recovers_extrinsic_perturbed_by_10cm_and_3deg(scene) -> None:
    rng = np.random.default_rng(3)
    targets, sources = _moments(scene, rng, [(0, 0, 0), (1.5, -1, 0.8)])
    perturbation = ypr_matrix(0.06, -0.06, 0.05, np.radians(2), np.radians(-1.5), np.radians(1.5))
    initial = perturbation @ AVIA_TO_BASE
    before = difference(initial, AVIA_TO_BASE)
    assert before.translation_cm > 9 and before.rotation_deg > 2.5
    estimate = joint_gicp(targets, sources, initial)
    after = difference(estimate, AVIA_TO_BASE)
    assert after.translation_cm <= 1.0
    assert after.rotation_deg <= 0.1
    fit, fit_initial = residuals(targets, sources, estimate), residuals(targets, sources, initial)
    assert fit.median_point_to_plane_m < 0.02 < fit_initial.median_point_to_plane_m
    assert fit.overlap_fraction > 0.8
