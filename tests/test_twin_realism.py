"""The twin's realistic preset (issue 16): each effect measured in a tiny run, and the ideal preset unchanged.
Every test names the preset it uses."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.errors import ConfigError
from lidarbench.pipeline.twin import EFFECTS, MotionConfig, RealismConfig, SceneConfig, SimConfig, rebuild, simulate
from lidarbench.pipeline.twin.imu import BiasWalk, ideal_imu, synthesize_imu
from lidarbench.pipeline.twin.lidar import Caster, GlassModel, scan
from lidarbench.pipeline.twin.meshkit import MeshBuilder
from lidarbench.pipeline.twin.motion import Motion
from lidarbench.pipeline.twin.patterns import (
    HORIZON_PATTERN,
    HORIZON_REAL_PATTERN,
    OUSTER_BEAM_ORIGIN_M,
    ouster_altitudes,
)
from lidarbench.pipeline.twin.scenes import GLASS, WALL, Scene
from lidarbench.pipeline.twin.sensors import lidar_spec

QUICK = MotionConfig(initial_still_s=0.6, ramp_s=0.4, stop_every_s=30.0)


def _config(realism: str, **kw) -> SimConfig:
    base = {"duration_s": 1.5, "seed": 5, "resolution": "512x10", "sensors": ("OS0", "Avia"), "motion": QUICK,
            "ouster_images": False, "realism": realism}  # fmt: skip
    base.update(kw)
    return SimConfig(scene=SceneConfig("indoor_lab", seed=5), **base)


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """realism="real": every effect on."""
    config = _config("real")
    result = simulate(config, tmp_path_factory.mktemp("real"))
    return config, result, json.loads(result.config.read_text())


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_ideal_preset_is_the_default_and_unchanged(tmp_path):
    """realism="ideal": the default; truth files equal the pre-realism twin's (hashes recorded before the preset
    existed) and forcing every effect off under "real" gives the same bag byte for byte."""
    assert SimConfig().realism == "ideal" and not any(SimConfig().effect(e) for e in EFFECTS)
    ideal = simulate(_config("ideal", duration_s=0.5, sensors=("OS0",)), tmp_path / "ideal")
    off = RealismConfig(**{e: False for e in EFFECTS})
    forced = simulate(_config("real", duration_s=0.5, sensors=("OS0",), effects=off), tmp_path / "off")
    for key in ("bag", "trajectory", "mesh", "extrinsics"):
        assert _sha(getattr(ideal, key)) == _sha(getattr(forced, key)), key
    assert _sha(ideal.trajectory)[:16] == "8e4af44646cbd153"  # main before the preset
    assert _sha(ideal.mesh)[:16] == "bc9aefd5489c83ee"


def test_config_switches_and_record(real_run):
    """realism="real" with per-effect switches; the .sim.json records what was on."""
    config, _, doc = real_run
    assert doc["config"]["realism"] == "real"
    assert doc["derived"]["realism"]["effects"] == {e: True for e in EFFECTS}
    assert SimConfig.from_dict(doc["config"]) == config
    some = SimConfig.from_dict({"realism": "ideal", "effects": {"vibration": True}})
    assert [e for e in EFFECTS if some.effect(e)] == ["vibration"]
    with pytest.raises(ConfigError, match="unknown setting 'wobble'"):
        SimConfig.from_dict({"effects": {"wobble": True}})
    with pytest.raises(ConfigError, match="sum <= 1"):
        RealismConfig(glass_through=0.9, glass_mirror=0.2)


def test_clock_offsets_and_jitter_on_stamps(real_run):
    """realism="real": header stamps = true time + the sensor's offset (|offset| <= 4 ms, within the paper's
    < 5 ms) + jitter with the configured sigma; the lidar and its IMU share the offset."""
    config, result, doc = real_run
    d = doc["derived"]
    offsets = d["realism"]["clock_offset_s"]
    sigma = config.effects.stamp_jitter_ms / 1000
    with open_bag(result.bag) as bag:
        for key in ("OS0", "Avia"):
            assert 0 < abs(offsets[key]) <= config.effects.clock_offset_max_ms / 1000
            stamps = np.array([bag.frame(key, i).stamp for i in range(bag.count(key))])
            true = config.start_time + d["lidar_phase_s"][key] + 0.1 * np.arange(len(stamps))
            imu = bag.imu_series(key)
            first = d["imu"][key]["first_stamp_s"]
            imu_true = config.start_time + first + np.arange(len(imu.stamps)) / d["imu"][key]["rate_hz"]
            for err in (stamps - true, imu.stamps - imu_true):
                assert abs(err.mean() - offsets[key]) < 4 * sigma / np.sqrt(len(err)) + 2e-6
                assert 0.5 * sigma < err.std() < 1.6 * sigma


def test_imu_bias_walk_follows_its_density():
    """realism="real" IMU model (synthesize_imu with a BiasWalk): after removing the ideal signal and the constant
    bias, 1 s means drift apart as a random walk with the configured density (white noise averaged out)."""
    config = _config("real", duration_s=60.0)
    scene, motion, mounts = rebuild(replace(config, sensors=("Avia",)))
    density = 2e-4
    rng = np.random.default_rng(1)
    series = synthesize_imu(motion, mounts["Avia"].matrix, 200.0, 60.0, 0.0, config.noise, rng,
                            BiasWalk(density, 10 * density, np.random.default_rng(2)))  # fmt: skip
    gyro, accel = ideal_imu(motion, mounts["Avia"].matrix, series.t)
    for err, d, bias in ((series.gyro - gyro, density, series.gyro_bias), (series.accel - accel, 10 * density,
                                                                            series.accel_bias)):  # fmt: skip
        means = (err - bias)[: 60 * 200].reshape(60, 200, 3).mean(1)
        steps = np.diff(means[::5], axis=0)  # 5 s apart
        assert np.std(steps) == pytest.approx(d * np.sqrt(5.0), rel=0.3)
    assert series.gyro_walk is not None and np.abs(series.gyro_walk[0]).max() == 0


def test_still_platform_vibrates_and_the_truth_has_it(real_run):
    """realism="real": while still the truth moves sub-millimetre (the cart's own jitter, not the 2-4 cm spread
    of the paper's ground truth); moving vibration is larger; the IMU's specific force matches the truth's second
    derivative (analytic derivatives); realism="ideal" is exactly still."""
    config, result, doc = real_run
    truth = np.loadtxt(result.trajectory)
    lo, hi = doc["derived"]["still_intervals_s"][0]
    still = truth[(truth[:, 0] - config.start_time >= lo) & (truth[:, 0] - config.start_time < hi)]
    assert np.all(still[:, 1:4].std(0) > 1e-6)  # the written truth carries the jitter
    long = _config("real", duration_s=20.0, motion=MotionConfig(initial_still_s=5.0))
    _, motion, _ = rebuild(long)
    a, b = motion.profile.still_intervals(20.0)[0]
    k = motion.kinematics(np.arange(a, b, 0.005))
    spread = k.position.std(0)
    assert np.all(spread > 1e-4) and np.all(spread < 1e-3), spread
    assert np.ptp(k.position, axis=0).max() < 2.5e-3
    assert np.sqrt((k.acceleration**2).mean(0)).max() < 0.01  # under the paper's 0.01 m/s^2 stillness threshold
    moving = motion.kinematics(np.arange(b + 1.0, b + 3.0, 0.005))
    assert np.sqrt((moving.acceleration**2).mean()) > 5 * np.sqrt((k.acceleration**2).mean())
    _, motion, _ = rebuild(config)
    t = np.linspace(0.9, 1.4, 2001)
    k = motion.kinematics(t)
    h = t[1] - t[0]
    numeric = (k.position[2:] - 2 * k.position[1:-1] + k.position[:-2]) / h**2
    assert np.abs(numeric - k.acceleration[1:-1]).max() < 1e-3 * max(1.0, np.abs(k.acceleration).max())
    _, ideal_motion, _ = rebuild(_config("ideal"))
    r, p = ideal_motion.poses(np.linspace(lo, hi - 0.01, 50))
    assert np.ptp(p, axis=0).max() == 0


def test_ouster_beam_altitudes_and_origin_offset(real_run):
    """realism="real": every OS0 return lies on its beam's altitude from the table (measured from the beam origin,
    27.67 mm off the axis) and the reported range includes that offset; the table is not uniform."""
    _, result, doc = real_run
    table = np.array(doc["derived"]["realism"]["ouster_beams"]["OS0"]["beam_altitudes_deg"])
    n = OUSTER_BEAM_ORIGIN_M["OS0"]
    assert n == doc["derived"]["realism"]["ouster_beams"]["OS0"]["lidar_origin_to_beam_origin_m"]
    assert np.allclose(table, ouster_altitudes("OS0", 128, 90.0)) and abs(table[0] - 45) < 0.2
    assert np.std(np.diff(table)) > 0.01  # non-uniform spacing
    with open_bag(result.bag) as bag:
        raw = bag.frame("OS0", 4).raw
    ok = raw["range"] > 0
    p = np.column_stack([raw["x"], raw["y"], raw["z"]]).astype(np.float64)[ok]
    az = np.arctan2(p[:, 1], p[:, 0])
    rel = p - n * np.column_stack([np.cos(az), np.sin(az), np.zeros(len(az))])
    elevation = np.degrees(np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1])))
    assert np.abs(elevation - table[raw["ring"][ok]]).max() < 0.01
    reported = raw["range"][ok] / 1000.0
    assert np.abs(reported - (np.linalg.norm(rel, axis=1) + n)).max() < 1.5e-3  # mm rounding


def test_horizon_real_trace_rates_fov_coverage():
    """realism="real" Horizon trace: 240k points/s, 6 lines, the rectangular 81.7 x 25.1 deg FoV filled (corners
    too, unlike the rosette), coverage growing with integration time and no frame repeating."""
    spec = lidar_spec(__import__("lidarbench.pipeline.manifest", fromlist=["x"]).load_manifest(), "Hori",
                      _config("real").noise, real_pattern=True)  # fmt: skip
    rays = spec.rays(3.0, 512)
    assert len(rays) == 24000 and set(np.unique(rays.ring)) == set(range(6))
    d = rays.directions
    az, el = np.degrees(np.arctan2(d[:, 1], d[:, 0])), np.degrees(np.arcsin(d[:, 2]))
    assert np.abs(az).max() <= 40.85 + 1e-4 and np.abs(el).max() <= 12.55 + 1e-4
    corner = (np.abs(az) > 35) & (np.abs(el) > 10)
    assert corner.mean() > 0.01
    ideal = HORIZON_PATTERN.rays(3.0, 0.1).directions
    assert (np.abs(np.degrees(np.arctan2(ideal[:, 1], ideal[:, 0]))) > 35)[np.abs(np.degrees(np.arcsin(ideal[:, 2])))
                                                                           > 10].sum() == 0  # fmt: skip

    def coverage(seconds: float) -> float:
        dd = HORIZON_REAL_PATTERN.rays(10.0, seconds).directions
        a = np.degrees(np.arctan2(dd[:, 1], dd[:, 0]))
        e = np.degrees(np.arcsin(dd[:, 2]))
        cells = set(zip(np.floor((a + 40.85) / 0.25).astype(int), np.floor((e + 12.55) / 0.25).astype(int),
                        strict=True))  # fmt: skip
        return len(cells) / (np.ceil(81.7 / 0.25) * np.ceil(25.1 / 0.25))

    c01, c05, c1 = coverage(0.1), coverage(0.5), coverage(1.0)
    assert c01 < c05 < c1 and c01 < 0.6 and c1 > 0.85, (c01, c05, c1)
    assert not np.allclose(HORIZON_REAL_PATTERN.rays(3.1, 0.1).directions[:500], d[:500])


def test_people_return_in_frames_but_not_in_the_static_mesh(real_run):
    """realism="real" indoors: OS0 returns off the static mesh (> 5 cm from it) cluster on the people recorded in
    the .sim.json, at the frame's time; the mesh beside the bag holds no person."""
    config, result, doc = real_run
    people = doc["derived"]["realism"]["dynamics"]["people"]
    assert len(people) == config.effects.people
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(result.mesh))
    scene = Scene("mesh", np.asarray(mesh.vertices), np.asarray(mesh.triangles, dtype=np.int32),
                  np.full(len(mesh.triangles), 0.5, np.float32), np.zeros((3, 2)), lambda xy: np.zeros(len(xy)))
    caster = Caster(scene)
    _, motion, mounts = rebuild(config)
    on_people = off_mesh = near_people = total = 0
    with open_bag(result.bag) as bag:
        for i in range(0, bag.count("OS0"), 3):
            f = bag.frame("OS0", i)
            raw = f.raw[f.raw["range"] > 0]
            t = doc["derived"]["lidar_phase_s"]["OS0"] + 0.1 * i
            r, p = motion.poses(np.array([t + 0.05]))
            m = mounts["OS0"].matrix
            local = np.column_stack([raw["x"], raw["y"], raw["z"]]).astype(np.float64)
            world = (r[0] @ (local @ m[:3, :3].T + m[:3, 3]).T).T + p[0]
            away = caster.distance(world) > 0.1  # 5 sigma of the OS0's range noise
            off_mesh += int(away.sum())
            tracks = [np.array(pp["track_t_x_y_heading"]) for pp in people]
            near = np.zeros(len(world), bool)
            for tr in tracks:
                xy = tr[np.argmin(np.abs(tr[:, 0] - (t + 0.05))), 1:3]
                near |= np.hypot(*(world[:, :2] - xy).T) < 0.5
            on_people += int((away & near).sum())
            near_people += int(near.sum())
            total += len(world)
    assert on_people > 200
    # off-mesh returns gather at the people (the others: mirrored glass ghosts, grazing edges)
    assert on_people / off_mesh > 5 * near_people / total, (on_people, off_mesh, near_people, total)
    assert len(mesh.triangles) == len(rebuild(config)[0].triangles)  # the written mesh is the static scene


def _glass_box_scene() -> Scene:
    """A glass box (half size 2 m, open at top and bottom) inside a closed opaque room (half size 4 m)."""
    b = MeshBuilder()
    for half, albedo in ((4.0, WALL), (2.0, GLASS)):
        t = 0.01
        b.box((-half - t, -half - t, -1.2), (half + t, -half, 3), albedo)
        b.box((-half - t, half, -1.2), (half + t, half + t, 3), albedo)
        b.box((-half - t, -half, -1.2), (-half, half, 3), albedo)
        b.box((half, -half, -1.2), (half + t, half, 3), albedo)
    b.box((-4.01, -4.01, -1.2), (4.01, 4.01, -1.1), WALL)  # floor and ceiling close the room
    b.box((-4.01, -4.01, 3.0), (4.01, 4.01, 3.1), WALL)
    v, tri, alb = b.arrays()
    theta = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    return Scene("glassbox", v, tri, alb, np.column_stack([np.cos(theta), np.sin(theta)]) * 0.5,
                 lambda xy: np.zeros(len(xy)) - 1.1)  # fmt: skip


def test_glass_returns_drop_pass_and_mirror():
    """The realistic GlassModel on a glass box in a room: per beam, the shares of drop-outs, returns from the wall
    behind, mirrored ghosts and pane returns match the configured ones."""
    scene = _glass_box_scene()
    caster = Caster(scene)
    motion = Motion(scene, QUICK, 2.0, np.random.default_rng(0))
    spec = replace(lidar_spec(__import__("lidarbench.pipeline.manifest", fromlist=["x"]).load_manifest(), "OS0",
                              _config("real").noise), sigma_m=0.0, min_range_m=0.1)  # fmt: skip
    rays = spec.rays(0.0, 512)
    mount = np.eye(4)
    model = GlassModel(0.5, 0.2, 0.2, np.random.default_rng(3))
    plain = scan(spec, rays, 0.1, motion, mount, caster, np.random.default_rng(0))
    glassy = scan(spec, rays, 0.1, motion, mount, caster, np.random.default_rng(0), model)
    wall = Caster(Scene("room", *_room_only(scene), scene.path, scene.ground))
    behind = scan(spec, rays, 0.1, motion, mount, wall, np.random.default_rng(0))
    # near-horizontal beams: a mirrored beam that ends on the floor or ceiling travels exactly as far as the one
    # through the pane, so only the walls tell the two apart
    flat = np.abs(rays.directions[:, 2]) < 0.15
    seen = plain.valid & behind.valid & (plain.albedo == np.float32(GLASS)) & flat
    assert seen.mean() > 0.1
    dropped = ~glassy.valid[seen]
    at_pane = glassy.valid[seen] & (np.abs(glassy.range_m[seen] - plain.range_m[seen]) < 1e-3)
    through = glassy.valid[seen] & (np.abs(glassy.range_m[seen] - behind.range_m[seen]) < 2e-3)
    ghost = glassy.valid[seen] & ~at_pane & ~through & (glassy.range_m[seen] > behind.range_m[seen])
    shares = [float(x.mean()) for x in (dropped, at_pane, through, ghost)]
    assert shares == pytest.approx([0.2, 0.1, 0.5, 0.2], abs=0.03), shares


def _room_only(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    keep = scene.albedo != np.float32(GLASS)
    return scene.vertices, scene.triangles[keep], scene.albedo[keep]


def test_cli_realism_flags():
    """`lidarbench simulate --realism real --without glass,dynamics` (flags only, no run)."""
    import argparse

    from lidarbench.pipeline.config import load_config

    from lidarbench.commands import simulate as cmd

    assert cmd.EFFECTS == EFFECTS
    parser = argparse.ArgumentParser()
    cmd.register(parser.add_subparsers())
    args = parser.parse_args(["simulate", "--out", "x", "--realism", "real", "--without", "glass,dynamics"])
    config = load_config(SimConfig, None, cmd.sim_overrides(args), where="flags")
    assert [e for e in EFFECTS if not config.effect(e)] == ["dynamics", "glass"]
    bad = parser.parse_args(["simulate", "--out", "x", "--with", "fog"])
    with pytest.raises(ConfigError, match="unknown effect.*fog.*--with"):
        cmd.sim_overrides(bad)
