"""Scenes: seeded, non-degenerate, and the platform trajectory stays in free space."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.twin import MotionConfig, SceneConfig
from lidarbench.pipeline.twin.lidar import Caster
from lidarbench.pipeline.twin.meshkit import write_ply
from lidarbench.pipeline.twin.motion import Motion
from lidarbench.pipeline.twin.scenes import build_scene

SCENES = ["indoor_lab", "corridor", "hall", "forest", "road"]


@pytest.mark.parametrize("name", SCENES)
def test_scene_is_seeded(name):
    a, b = build_scene(SceneConfig(name, seed=5)), build_scene(SceneConfig(name, seed=5))
    c = build_scene(SceneConfig(name, seed=6))
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.triangles, b.triangles)
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)
    assert a.triangles.max() < len(a.vertices) and len(a.albedo) == len(a.triangles)
    assert ((a.albedo > 0) & (a.albedo <= 1)).all()


@pytest.mark.parametrize("name", SCENES)
def test_sensors_stay_in_free_space(name):
    """Every sensor origin keeps clear of the geometry along a long run (two laps of stop-and-go)."""
    scene = build_scene(SceneConfig(name, seed=2))
    caster = Caster(scene)
    motion = Motion(scene, MotionConfig(), 120.0, np.random.default_rng(0))
    rot, pos = motion.poses(np.arange(0, 120.0, 0.05))
    manifest = load_manifest()
    assert np.linalg.norm(pos[-1] - pos[0]) > 0 or motion.length < 100
    for key in ("OS0", "OS1", "Velo", "Avia", "Hori"):
        t = manifest.extrinsic(key).matrix()[:3, 3]
        origins = pos + rot @ t
        clearance = caster.distance(origins)
        assert clearance.min() > 0.25, f"{key} comes within {clearance.min():.2f} m of the {name} geometry"
    ground = scene.ground(pos[:, :2])
    assert np.allclose(pos[:, 2] - ground, 1.1, atol=0.25)


def test_corridor_is_long_but_not_degenerate():
    """Lateral wall distance along the corridor varies (doors, alcoves), so ICP can localise along it."""
    scene = build_scene(SceneConfig("corridor", seed=1))
    caster = Caster(scene)
    lo, hi = scene.bounds
    assert hi[0] - lo[0] > 50
    x = np.arange(2.0, 58.0, 0.25)
    origins = np.column_stack([x, np.zeros_like(x), np.full_like(x, 1.2)])
    left, _, _ = caster.cast(origins, np.tile([0.0, 1.0, 0.0], (len(x), 1)))
    right, _, _ = caster.cast(origins, np.tile([0.0, -1.0, 0.0], (len(x), 1)))
    width = left + right
    assert np.isfinite(width).all()
    assert (width > 2.7).mean() > 0.15, "too few doors/alcoves: the corridor would be degenerate along x"
    assert (np.abs(width - 2.6) < 0.05).mean() > 0.3, "the corridor should still mostly be a corridor"


def test_ply_is_readable(tmp_path):
    scene = build_scene(SceneConfig("forest", seed=0, size_scale=0.3))
    path = tmp_path / "scene.ply"
    write_ply(path, scene.vertices, scene.triangles, scene.albedo)
    mesh = o3d.io.read_triangle_mesh(str(path))
    assert len(mesh.triangles) == len(scene.triangles)
    assert np.allclose(np.asarray(mesh.vertices), scene.vertices)
