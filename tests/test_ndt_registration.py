"""P2D-NDT registration on a ray-cast synthetic scene: accuracy from a perturbed guess, analytic
derivatives against finite differences, map cells, the score constants and the line search."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lidarbench.pipeline.geometry import ypr_matrix
from lidarbench.pipeline.ndt import NdtConfig, NdtMap, NeighborSearch, preprocess_scan, register
from lidarbench.pipeline.ndt.line_search import more_thuente
from lidarbench.pipeline.ndt.registration import _Problem
from lidarbench.pipeline.ndt.synthetic import LidarPattern, SyntheticScene, default_viewpoints

SCAN = LidarPattern(rings=64, columns=1024)


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return SyntheticScene()


@pytest.fixture(scope="module")
def map_points(scene: SyntheticScene) -> np.ndarray:
    return scene.map_points(default_viewpoints(), SCAN, voxel=0.05)


@pytest.fixture(scope="module")
def ndt_map(map_points: np.ndarray) -> NdtMap:
    return NdtMap.build(map_points, NdtConfig())


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    rel = np.linalg.inv(a) @ b
    angle = math.degrees(math.acos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), angle


def perturb(pose: np.ndarray, metres: float, degrees: float, rng: np.random.Generator) -> np.ndarray:
    t = rng.normal(size=3)
    axis = rng.normal(size=3)
    from scipy.spatial.transform import Rotation

    out = pose.copy()
    out[:3, 3] += metres * t / np.linalg.norm(t)
    out[:3, :3] = Rotation.from_rotvec(math.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix() @ pose[:3, :3]
    return out


@pytest.mark.parametrize(
    "truth",
    [ypr_matrix(0.5, 0.3, 1.1, 0.2, 0.02, 0.01), ypr_matrix(-6.0, 2.0, 1.3, -2.5, -0.03, 0.04),
     ypr_matrix(16.0, 0.2, 1.0, 3.0, 0.0, 0.0)],
    ids=["room-centre", "room-corner", "corridor"],
)
@pytest.mark.parametrize("method", [NeighborSearch.DIRECT7, NeighborSearch.RADIUS])
def test_recovers_pose_from_30cm_5deg_guess(scene, ndt_map, truth, method):
    rng = np.random.default_rng(7)
    scan = scene.scan(truth, SCAN, range_noise=0.01, rng=rng)
    config = NdtConfig(neighbor_search=method)
    guess = perturb(truth, 0.3, 5.0, rng)
    before = pose_error(truth, guess)
    res = register(ndt_map, scan, guess, config)
    dt, dr = pose_error(truth, res.transform)
    assert res.converged, res
    assert dt < 0.01 and dr < 0.1, f"{method}: from {before} to {dt:.4f} m / {dr:.4f} deg"
    assert res.fitness > 0.9


def test_direct1_converges_from_a_smaller_offset(scene, ndt_map):
    truth = ypr_matrix(0.5, 0.3, 1.1, 0.2, 0.02, 0.01)
    rng = np.random.default_rng(3)
    scan = scene.scan(truth, SCAN, range_noise=0.01, rng=rng)
    res = register(ndt_map, scan, perturb(truth, 0.1, 2.0, rng), NdtConfig(neighbor_search="direct1"))
    dt, dr = pose_error(truth, res.transform)
    assert dt < 0.01 and dr < 0.1


def test_iterates_until_increments_are_small_not_after_one_step(scene, ndt_map):
    """PCL's epsilon on the squared translation (0.01) would stop after the first 0.1 m step;
    our test keeps going until the increments fall below 1e-4 m / 1e-4 rad."""
    truth = ypr_matrix(0.5, 0.3, 1.1, 0.2, 0.02, 0.01)
    rng = np.random.default_rng(11)
    scan = scene.scan(truth, SCAN, range_noise=0.01, rng=rng)
    res = register(ndt_map, scan, perturb(truth, 0.3, 5.0, rng))
    assert res.iterations > 3
    capped = register(ndt_map, scan, perturb(truth, 0.3, 5.0, np.random.default_rng(11)), NdtConfig(max_iterations=1))
    assert capped.iterations == 1 and not capped.converged
    assert pose_error(truth, capped.transform)[0] > 0.05


def _finite_difference_problem(scene, ndt_map, method):
    truth = ypr_matrix(0.5, 0.3, 1.1, 0.2, 0.02, 0.01)
    scan = scene.scan(truth, LidarPattern(rings=32, columns=256), range_noise=0.01, rng=np.random.default_rng(5))
    config = NdtConfig(neighbor_search=method)
    points = preprocess_scan(scan, config)
    return _Problem(ndt_map, points, perturb(truth, 0.05, 1.0, np.random.default_rng(2)), config)


@pytest.mark.parametrize("method", [NeighborSearch.DIRECT7, NeighborSearch.DIRECT1, NeighborSearch.DIRECT26])
def test_gradient_and_hessian_match_finite_differences(scene, ndt_map, method):
    problem = _finite_difference_problem(scene, ndt_map, method)
    p0 = np.array([0.02, -0.01, 0.015, 0.01, -0.02, 0.03])
    ev = problem.evaluate(p0)
    h = 1e-6
    grad_fd = np.zeros(6)
    hess_fd = np.zeros((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        plus, minus = problem.evaluate(p0 + e), problem.evaluate(p0 - e)
        grad_fd[k] = (plus.score - minus.score) / (2 * h)
        hess_fd[:, k] = (plus.gradient - minus.gradient) / (2 * h)
    scale_g = np.abs(ev.gradient).max()
    scale_h = np.abs(ev.hessian).max()
    assert np.abs(grad_fd - ev.gradient).max() < 1e-4 * scale_g, (grad_fd, ev.gradient)
    assert np.abs(hess_fd - ev.hessian).max() < 1e-4 * scale_h, (hess_fd, ev.hessian)
    assert np.allclose(ev.hessian, ev.hessian.T)


def test_score_without_hessian_gives_same_score_and_gradient(scene, ndt_map):
    problem = _finite_difference_problem(scene, ndt_map, NeighborSearch.DIRECT7)
    p = np.array([0.01, 0.0, -0.01, 0.0, 0.01, 0.0])
    full, light = problem.evaluate(p, True), problem.evaluate(p, False)
    assert full.score == pytest.approx(light.score, rel=1e-12)
    assert np.allclose(full.gradient, light.gradient, rtol=1e-12, atol=1e-9)
    assert not light.hessian.any()


def test_gaussian_constants_fit_the_mixture_at_0_1_and_infinity():
    """Magnusson eq. 6.8: d1 exp(-d2 x^2 / 2) + d3 meets -log(c1 exp(-x^2/2) + c2) at x = 0, 1, inf."""
    for ratio, res in [(0.55, 1.0), (0.3, 0.5), (0.8, 2.0)]:
        config = NdtConfig(outlier_ratio=ratio, resolution=res)
        d1, d2 = config.gaussian_constants()
        c1, c2 = 10 * (1 - ratio), ratio / res**3
        d3 = -math.log(c2)
        for x in (0.0, 1.0):
            assert d1 * math.exp(-d2 * x * x / 2) + d3 == pytest.approx(-math.log(c1 * math.exp(-x * x / 2) + c2))
        assert d1 < 0 and d2 > 0


def test_map_cells_are_regularised_and_filtered():
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(0.05, 0.95, 400), rng.uniform(0.05, 0.95, 400), np.full(400, 0.5)])
    sparse = np.array([[3.5, 3.5, 3.5]] * 2 + [[3.6, 3.4, 3.5]] * 3)  # 5 points < 6 per cell
    m = NdtMap.build(np.vstack([plane, sparse]), NdtConfig(eigenvalue_ratio=0.01))
    assert len(m) == 1
    eig = np.linalg.eigvalsh(np.linalg.inv(m.icovs[0]))
    assert eig[0] == pytest.approx(0.01 * eig[2], rel=1e-9)  # the flat direction was inflated
    assert abs(m.normals[0][2]) == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(m.means[0], plane.mean(axis=0))


def test_map_from_pcd_and_ply_files(tmp_path, map_points):
    from lidarbench.pipeline.pointcloud import read_points, write_points

    for suffix in (".pcd", ".ply"):
        path = tmp_path / f"map{suffix}"
        write_points(path, map_points)
        points = read_points(path)
        assert np.allclose(points, map_points, atol=1e-5)  # float32 on disk is fine
        direct = NdtMap.build(points)
        loaded = NdtMap.from_file(path)
        assert len(loaded) == len(direct) > 500
        assert np.array_equal(loaded.means, direct.means)


def test_bad_inputs_are_reported(tmp_path, ndt_map):
    with pytest.raises(FileNotFoundError, match="missing.pcd"):
        NdtMap.from_file(tmp_path / "missing.pcd")
    with pytest.raises(ValueError, match="resolution"):
        NdtConfig(resolution=0)
    with pytest.raises(ValueError, match="no NDT cell"):
        NdtMap.build(np.random.default_rng(0).uniform(0, 100, (20, 3)))
    with pytest.raises(ValueError, match="map built at"):
        register(ndt_map, np.zeros((10, 3)), np.eye(4), NdtConfig(resolution=0.5))


def test_empty_scan_returns_the_guess_unconverged(ndt_map):
    guess = ypr_matrix(1, 2, 3, 0.1, 0, 0)
    res = register(ndt_map, np.zeros((100, 3)), guess)  # all at the origin: dropped as misses
    assert res.n_points == 0 and not res.converged and np.array_equal(res.transform, guess)


def test_more_thuente_meets_strong_wolfe_conditions():
    # phi(a) = (a - 2)^4 - 3 a along a descent direction from 0
    def phi(a):
        return (a - 2) ** 4 - 3 * a, 4 * (a - 2) ** 3 - 3, None

    f0, g0, _ = phi(0.0)
    for start in (0.01, 1.0, 10.0):
        res = more_thuente(phi, f0, g0, start, 100.0, max_evals=30)
        f, g, _ = phi(res.step)
        assert f <= f0 + 1e-4 * res.step * g0
        assert abs(g) <= 0.9 * abs(g0)


def test_hessian_covariance_on_request(scene, ndt_map):
    truth = ypr_matrix(0.5, 0.3, 1.1, 0.2, 0.02, 0.01)
    rng = np.random.default_rng(8)
    dense = scene.scan(truth, SCAN, range_noise=0.01, rng=rng)
    config = NdtConfig(compute_covariance=True)
    full = register(ndt_map, dense, truth, config)
    assert full.covariance is not None and full.covariance.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(full.covariance) > 0)  # at a maximum the score Hessian is negative definite
    assert register(ndt_map, dense, truth).covariance is None


def test_rotation_derivatives_match_finite_differences():
    from lidarbench.pipeline.ndt.angles import rotation_derivatives
    from scipy.spatial.transform import Rotation

    angles = np.array([0.1, -0.2, 0.3])
    rot, d_rot, dd_rot = rotation_derivatives(angles)
    assert np.allclose(rot, Rotation.from_euler("XYZ", angles).as_matrix())  # Rx Ry Rz, as PCL
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        plus, minus = rotation_derivatives(angles + e), rotation_derivatives(angles - e)
        assert np.allclose((plus[0] - minus[0]) / (2 * h), d_rot[k], atol=1e-8)
        for j in range(3):
            assert np.allclose((plus[1][j] - minus[1][j]) / (2 * h), dd_rot[3 * j + k], atol=1e-7)
