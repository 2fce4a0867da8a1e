"""The forest's swaying plants as part of the twin's true surface (issue 16: the forest's map mean was 37-98 mm
because every map point on a plant counted as a 0.1-2 m error against the static scene mesh).

The panel geometry the tests check against is the simulator's own (`SwayingPlant.add_to`, what the lidars are
cast against), not a re-derivation of it."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
from lidarbench.pipeline.mapping.report import map_surface_error
from lidarbench.pipeline.mapping.twin_checks import map_completeness, observed_surface, sim_plants
from lidarbench.pipeline.trajectory import read_trajectory
from lidarbench.pipeline.twin import SceneConfig, SimConfig
from lidarbench.pipeline.twin.dynamic import Dynamics, SwayingPlant, nearest_on_plants, plants_of_run
from lidarbench.pipeline.twin.meshkit import MeshBuilder

PLANT = SwayingPlant(np.array([1.0, 2.0, 0.5]), np.array([0.08, 0.7, 1.2]), 0.7, np.radians(4.0), 0.5, 0.3)
# 1.5 s of the realistic forest (the plants are on in that preset), OS0 + Avia at 512x10
FOREST = SimConfig(scene=SceneConfig("forest", seed=7), duration_s=1.5, seed=7, sensors=("OS0", "Avia"),
                   resolution="512x10", ouster_images=False, realism="real")  # fmt: skip


def _scene(vertices: np.ndarray, triangles: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    return scene


def _panel_at(plant: SwayingPlant, t: float) -> tuple[np.ndarray, np.ndarray]:
    b = MeshBuilder()
    plant.add_to(b, t)
    vertices, triangles, _ = b.arrays()
    return vertices, triangles


def _times_over_the_sway(plant: SwayingPlant, count: int) -> np.ndarray:
    """Times of one period, so the simulated panel takes every tilt of its range."""
    return np.linspace(0.0, 1.0 / plant.frequency_hz, count)


def test_distance_to_a_plant_is_the_minimum_over_the_simulated_sway() -> None:
    rng = np.random.default_rng(0)
    points = PLANT.base + [0.0, 0.0, 0.6] + rng.normal(0.0, 0.6, (2000, 3))
    dense = np.min([_scene(*_panel_at(PLANT, t)).compute_distance(o3d.core.Tensor(points.astype(np.float32)))
                    .numpy() for t in _times_over_the_sway(PLANT, 801)], axis=0)  # fmt: skip
    d, closest, index = nearest_on_plants(points, (PLANT,))
    assert np.all(index == 0)
    # the sampled sway exceeds the exact minimum by at most 1 mm; the dense reference is within 0.1 mm of it
    assert np.all(d <= dense + 1.1e-3) and np.all(d >= dense - 2e-4), np.abs(d - dense).max()
    np.testing.assert_allclose(np.linalg.norm(closest - points, axis=1), d, atol=1e-9)


def test_points_on_the_simulated_panel_at_any_time_are_on_the_truth() -> None:
    rng = np.random.default_rng(1)
    on_panel = []
    for t in rng.uniform(0.0, 10.0, 12):  # any time: the truth needs the sway range only, not the phase
        vertices, triangles = _panel_at(PLANT, float(t))
        tri = vertices[triangles[rng.integers(len(triangles), size=200)]]
        w = rng.dirichlet(np.ones(3), 200)
        on_panel.append(np.einsum("nk,nkj->nj", w, tri))
    d, _, index = nearest_on_plants(np.concatenate(on_panel), (PLANT,))
    assert np.all(index == 0) and d.max() < 1e-3, d.max()
    # beyond the range the panel does not go: tilted 2.5 deg farther, its leading top edge (1.2 m up) is ~5 cm
    # out of the swept volume
    top = _panel_at(replace(PLANT, amplitude_rad=PLANT.amplitude_rad + np.radians(2.5), phase=np.pi / 2), 0.0)[0]
    assert nearest_on_plants(top[top[:, 2] > top[:, 2].mean()], (PLANT,))[0].max() > 0.04


def test_a_run_description_gives_back_its_plants() -> None:
    other = replace(PLANT, base=np.array([-3.0, 0.0, 1.0]), yaw=2.0, phase=4.0)
    record = Dynamics((), (PLANT, other), None).describe(1.0)
    plants = plants_of_run({"derived": {"realism": {"dynamics": json.loads(json.dumps(record))}}})
    for got, want in zip(plants, (PLANT, other), strict=True):
        assert np.allclose(got.base, want.base) and np.allclose(got.size, want.size)
        assert np.isclose(got.yaw, want.yaw) and np.isclose(got.amplitude_rad, want.amplitude_rad)
        assert (got.frequency_hz, got.phase) == (want.frequency_hz, want.phase)
    assert plants_of_run({"derived": {"realism": {}}}) == ()


def test_map_points_on_a_plant_are_scored_against_it_and_reported_apart(tmp_path) -> None:
    ground = o3d.geometry.TriangleMesh.create_box(20.0, 20.0, 0.01).translate([-10.0, -10.0, -0.01])
    mesh_path = tmp_path / "ground.ply"
    o3d.io.write_triangle_mesh(str(mesh_path), ground)
    rng = np.random.default_rng(2)
    floor = np.column_stack([rng.uniform(-8, 8, (1000, 2)), np.full(1000, 0.002)])  # 2 mm off the floor
    vertices, triangles = _panel_at(PLANT, 0.8)
    plant = vertices[triangles[rng.integers(len(triangles), size=100)]].mean(axis=1)  # on the panel
    stray = np.array([[-6.0, -6.0, 0.5]] * 10)  # 0.5 m above the floor, far from the plant
    points = np.concatenate([floor, plant, stray])
    s = map_surface_error(points, np.eye(4), mesh_path, (PLANT,))
    assert s["on_plants_share"] == pytest.approx(100 / 1110)
    assert s["static_only"]["points"] == 1010
    assert s["static_only"]["mean_m"] == pytest.approx((1000 * 0.002 + 10 * 0.5) / 1010, abs=2e-4)
    assert s["mean_m"] == pytest.approx((1000 * 0.002 + 10 * 0.5) / 1110, abs=2e-4)  # the plant points at 0
    assert s["all_to_mesh"]["mean_m"] > s["mean_m"] + 0.05  # against the mesh alone the panel is 0.5-1.7 m off
    assert "plants" not in map_surface_error(points, np.eye(4), mesh_path)  # no plants: the mesh alone


@pytest.mark.slow
def test_a_forest_twin_plant_returns_are_observed_truth_surface(twin_factory) -> None:
    run = twin_factory(FOREST)
    plants = sim_plants(run.bag)
    assert len(plants) == 60
    truth = read_trajectory(run.trajectory, "tum").trajectory
    observed = observed_surface(run.bag, run.mesh, truth, ["OS0", "Avia"], plants=plants)
    assert observed.on_plant is not None
    share = float(observed.on_plant.mean())
    assert observed.on_plants > 0 and 0.001 < share < 0.2, share
    mesh = o3d.io.read_triangle_mesh(str(run.mesh))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    d_mesh = scene.compute_distance(o3d.core.Tensor(observed.samples.astype(np.float32))).numpy()
    d_plant = nearest_on_plants(observed.samples[observed.on_plant], plants)[0]
    # the plant samples are on a plant (up to the sway sampling's 1 mm) and, but where a panel meets the ground
    # or undergrowth, off the static mesh; the mesh samples are on the mesh
    assert d_plant.max() < 1.5e-3 and np.median(d_mesh[observed.on_plant]) > 0.1
    # (open3d's closest points on the trunks' long, thin triangles are up to ~2 cm off them, a few % of the samples)
    assert np.median(d_mesh[~observed.on_plant]) < 1e-4 and d_mesh[~observed.on_plant].max() < 0.03
    # a map holding exactly the observed truth is complete and on the truth, its plant share reported apart
    c = map_completeness(observed.samples, observed, truth.positions)
    assert c["completeness"] == c["completeness_static"] == c["completeness_plants"] == 1.0
    assert c["plant_samples_share"] == pytest.approx(share)
    s = map_surface_error(observed.samples, np.eye(4), run.mesh, plants)
    assert s["mean_m"] < 5e-4 and s["on_plants_share"] == pytest.approx(share, abs=0.01)
    assert s["all_to_mesh"]["p95_m"] > s["p95_m"]
    without = map_completeness(observed.samples[~observed.on_plant], observed, truth.positions)
    assert without["completeness_static"] == 1.0 and without["completeness_plants"] == 0.0
