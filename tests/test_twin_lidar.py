"""Ray-cast returns: on the mesh within noise, within range limits, and motion-distorted consistently
with each point's own time (a point equals the ray from the sensor pose at that time)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.twin import MotionConfig, NoiseConfig, SceneConfig
from lidarbench.pipeline.twin.lidar import Caster, scan, sensor_poses
from lidarbench.pipeline.twin.motion import Motion
from lidarbench.pipeline.twin.scenes import build_scene
from lidarbench.pipeline.twin.sensors import lidar_spec

QUICK_MOTION = MotionConfig(initial_still_s=0.5, ramp_s=0.5, stop_every_s=30.0)


@pytest.fixture(scope="module")
def world():
    scene = build_scene(SceneConfig("indoor_lab", seed=4))
    motion = Motion(scene, QUICK_MOTION, 10.0, np.random.default_rng(1))
    return scene, Caster(scene), motion


def _world_points(s, motion, mount):
    r, o = sensor_poses(motion, mount, s.stamp + s.rays.offsets[s.valid])
    return o + np.einsum("nij,nj->ni", r, s.points[s.valid])


@pytest.mark.parametrize("key", ["OS0", "OS1", "Velo", "Avia", "Hori"])
def test_points_on_surface_and_time_consistent(world, key):
    scene, caster, motion = world
    manifest = load_manifest()
    mount = manifest.extrinsic(key).matrix()
    spec = dataclasses.replace(lidar_spec(manifest, key, NoiseConfig()), sigma_m=0.0)
    stamp = 3.0  # moving at cruise speed
    assert np.linalg.norm(motion.kinematics(np.array([stamp])).velocity) > 0.7
    s = scan(spec, spec.rays(stamp, 512), stamp, motion, mount, caster, np.random.default_rng(0))
    assert s.valid.mean() > 0.5
    on_time = caster.distance(_world_points(s, motion, mount))
    assert np.percentile(on_time, 99.9) < 2e-3, "points at their own time's pose lie on the surface"
    # The same points placed with the frame-start pose for every ray miss the surface: distortion is real.
    r0, o0 = sensor_poses(motion, mount, np.array([stamp]))
    skewed = caster.distance(o0[0] + s.points[s.valid] @ r0[0].T)
    assert np.percentile(skewed, 90) > 10 * max(np.percentile(on_time, 90), 1e-4)


@pytest.mark.parametrize("key,sigma", [("OS0", 0.02), ("Velo", 0.03), ("Avia", 0.02)])
def test_range_noise_and_limits(world, key, sigma):
    scene, caster, motion = world
    manifest = load_manifest()
    mount = manifest.extrinsic(key).matrix()
    spec = lidar_spec(manifest, key, NoiseConfig())
    assert spec.sigma_m == sigma
    s = scan(spec, spec.rays(0.2, 1024), 0.2, motion, mount, caster, np.random.default_rng(5))
    r = s.range_m[s.valid]
    assert r.min() >= spec.min_range_m and r.max() <= spec.max_range_m
    assert np.all(s.points[~s.valid] == 0)
    d = caster.distance(_world_points(s, motion, mount))
    # distance to the surface is |noise| projected on the normal: bounded by the noise, not zero
    assert 0.2 * sigma < np.median(d) < 1.0 * sigma
    assert np.percentile(d, 99) < 4 * sigma


def test_minimum_range_drops_close_returns(world):
    scene, caster, motion = world
    manifest = load_manifest()
    spec = dataclasses.replace(lidar_spec(manifest, "OS0", NoiseConfig()), min_range_m=3.0)
    s = scan(
        spec, spec.rays(0.2, 512), 0.2, motion, manifest.extrinsic("OS0").matrix(), caster, np.random.default_rng(0)
    )
    assert s.valid.any() and (~s.valid).any()
    assert s.range_m[s.valid].min() >= 3.0
