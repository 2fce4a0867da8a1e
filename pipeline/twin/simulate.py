"""The digital twin: simulate a TIERS recording (bag in the enhanced release's layout) plus its truth.

Stages: scene -> motion -> mounts -> per time window: lidar frames (ray casting), IMU, MOCAP, GNSS
messages, written in time order -> truth files (TUM trajectory, PLY mesh, extrinsics and config JSON)."""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from lidarbench.pipeline.calibration.extrinsics import extrinsics_document, write_extrinsics
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.progress import Progress
from lidarbench.pipeline.twin.config import LIDAR_KEYS, SimConfig, output_paths
from lidarbench.pipeline.twin.encode import (
    RANGE_IMAGE_MM_PER_COUNT,
    livox_points,
    ouster_cloud,
    ouster_images,
    velodyne_cloud,
)
from lidarbench.pipeline.twin.imu import SimulatedImu, synthesize_imu
from lidarbench.pipeline.twin.lidar import Caster, scan
from lidarbench.pipeline.twin.meshkit import write_ply
from lidarbench.pipeline.twin.motion import GRAVITY, Motion
from lidarbench.pipeline.twin.scenes import Scene, build_scene
from lidarbench.pipeline.twin.sensors import IMU_RATE_HZ, LidarSpec, Mount, lidar_spec, mounts
from scipy.spatial.transform import Rotation

if TYPE_CHECKING:
    from lidarbench.pipeline.bags.writer import BagWriter

WINDOW_S = 0.1
_STREAMS = {"motion": 1, "extrinsics": 2, "phase": 3, "lidar": 4, "imu": 5, "mocap": 6, "gnss": 7, "ambient": 8}


@dataclass(frozen=True)
class SimResult:
    bag: Path
    trajectory: Path  # TUM, base_link in the world frame
    mesh: Path  # PLY, world frame
    extrinsics: Path  # JSON, sensor -> base_link as used
    config: Path  # JSON: the SimConfig plus derived facts (phases, biases, still intervals)
    messages: dict[str, int]  # per topic
    points: dict[str, int]  # valid returns per lidar key
    rays: int
    timings: dict[str, float] = field(default_factory=dict)


def _rng(seed: int, stream: str, index: int = 0) -> np.random.Generator:
    """Independent streams per purpose and sensor, so choosing fewer sensors leaves the others unchanged."""
    return np.random.default_rng(np.random.SeedSequence([seed, _STREAMS[stream], index]))


@dataclass
class _Timer:
    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, start: float) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - start


@dataclass
class _Run:
    """Everything one simulation needs, prepared once."""

    config: SimConfig
    scene: Scene
    motion: Motion
    mounts: dict[str, Mount]
    specs: dict[str, LidarSpec]
    caster: Caster
    lidar_phase: dict[str, float]
    sensor_clock: dict[str, float]
    imus: dict[str, SimulatedImu]
    points: Counter = field(default_factory=Counter)  # valid returns per lidar key


def rebuild(config: SimConfig) -> tuple[Scene, Motion, dict[str, Mount]]:
    """The scene, platform motion and sensor mounts of a run, exactly as `simulate` used them (e.g. from
    the config in its .sim.json): the truth at any time, with velocities and rates."""
    scene = build_scene(config.scene)
    motion = Motion(scene, config.motion, config.duration_s, _rng(config.seed, "motion"))
    used = mounts(load_manifest(), config, lambda key: _rng(config.seed, "extrinsics", LIDAR_KEYS.index(key)))
    return scene, motion, used


def _prepare(config: SimConfig, timer: _Timer) -> _Run:
    start = time.perf_counter()
    manifest = load_manifest()
    scene, motion, used = rebuild(config)
    specs = {k: lidar_spec(manifest, k, config.noise) for k in config.sensors}
    timer.add("scene+motion", start)
    start = time.perf_counter()
    caster = Caster(scene)
    timer.add("raycast-build", start)
    phase, clock, imus = {}, {}, {}
    for key in LIDAR_KEYS:  # drawn for every key so that a sensor subset does not shift the others
        rng = _rng(config.seed, "phase", LIDAR_KEYS.index(key))
        phase[key], clock[key], imu_phase = rng.uniform(0, 0.1), rng.uniform(0, 100.0), rng.uniform(0, 0.005)
        if key in used and key in IMU_RATE_HZ and config.imus:
            start = time.perf_counter()
            imus[key] = synthesize_imu(
                motion, used[key].matrix, IMU_RATE_HZ[key], config.duration_s, imu_phase, config.noise,
                _rng(config.seed, "imu", LIDAR_KEYS.index(key)),
            )  # fmt: skip
            timer.add("imu", start)
    return _Run(config, scene, motion, used, specs, caster, phase, clock, imus)


def _frame_stamps(run: _Run, key: str) -> np.ndarray:
    period = run.specs[key].period_s
    return np.arange(run.lidar_phase[key], run.config.duration_s - period + 1e-9, period)


@dataclass(frozen=True)
class _Msg:
    """One message to write: `BagWriter.<method>(*args, **kwargs)`, ordered by (stamp, order)."""

    stamp: float
    order: int
    source: tuple[str, str]  # (sensor, role) in the release's topic map
    method: str
    args: tuple
    kwargs: dict = field(default_factory=dict)

    def emit(self, writer: BagWriter) -> None:
        getattr(writer, self.method)(*self.args, **self.kwargs)


def _lidar_messages(
    run: _Run, writer: BagWriter, key: str, stamp: float, timer: _Timer, rngs: tuple[np.random.Generator, ...],
    counts: Counter,
) -> list[_Msg]:  # fmt: skip
    spec, mount, cfg = run.specs[key], run.mounts[key], run.config
    t0 = time.perf_counter()
    rays = spec.rays(run.sensor_clock[key] + stamp, cfg.columns)
    s = scan(spec, rays, stamp, run.motion, mount.matrix, run.caster, rngs[0])
    timer.add("raycast", t0)
    t0 = time.perf_counter()
    ros_t = cfg.start_time + stamp
    counts[key] += int(s.valid.sum())
    out: list[_Msg] = []
    if spec.kind == "ouster":
        cloud = ouster_cloud(s, cfg.environment != "indoor", rngs[1])
        rows = rays.shape[0] if rays.shape else 1
        args = (key, ros_t, cloud, mount.frame_id)
        out.append(_Msg(stamp, 0, (key, "points"), "pointcloud2", args, {"height": rows}))
        if cfg.ouster_images and rays.shape:
            img = ouster_images(cloud, rays.shape)
            images = (("range_image", img.range, "mono16"), ("reflectivity_image", img.reflectivity, "mono8"),
                      ("nearir_image", img.nearir, "mono16"))  # fmt: skip
            for role, arr, enc in images:
                if _has_role(writer, key, role):
                    out.append(_Msg(stamp, 1, (key, role), "image", (key, role, ros_t, arr, enc, mount.frame_id)))
    elif spec.kind == "velodyne":
        out.append(_Msg(stamp, 0, (key, "points"), "pointcloud2", (key, ros_t, velodyne_cloud(s), mount.frame_id)))
    else:
        base_ns = int(round(ros_t * 1e9))
        out.append(_Msg(stamp, 0, (key, "points"), "livox", (key, ros_t, livox_points(s), mount.frame_id, base_ns)))
    timer.add("encode", t0)
    return out


def _has_role(writer: BagWriter, key: str, role: str) -> bool:
    try:
        writer.topics.topic(key, role)
    except KeyError:
        return False
    return True


def _imu_messages(run: _Run, lo: float, hi: float) -> list[_Msg]:
    out: list[_Msg] = []
    cfg = run.config
    for key, series in run.imus.items():
        sel = np.nonzero((series.t >= lo) & (series.t < hi))[0]
        scale = 1.0 / -GRAVITY[2] if (cfg.livox_imu_in_g and run.specs[key].kind == "livox") else 1.0
        frame = run.mounts[key].frame_id
        for i in sel:
            stamp = float(series.t[i])
            args = (key, cfg.start_time + stamp, series.gyro[i], series.accel[i] * scale, None, frame)
            out.append(_Msg(stamp, 2, (key, "imu"), "imu", args))
    return out


def _mocap_messages(run: _Run, lo: float, hi: float, rng: np.random.Generator) -> list[_Msg]:
    cfg = run.config
    t = _grid(lo, hi, cfg.mocap_rate_hz)
    if not len(t):
        return []
    r, p = run.motion.poses(t)
    p = p + rng.normal(0, cfg.noise.mocap_sigma_m, p.shape)
    q = Rotation.from_matrix(r).as_quat()
    src = ("MOCAP", "pose")
    return [
        _Msg(float(ti), 3, src, "pose", (cfg.start_time + ti, pi, qi, "world"))
        for ti, pi, qi in zip(t, p, q, strict=True)
    ]


def _gnss_messages(run: _Run, lo: float, hi: float, rng: np.random.Generator) -> list[_Msg]:
    from lidarbench.pipeline.bags.geodesy import enu_to_geodetic

    cfg = run.config
    t = _grid(lo, hi, cfg.gnss_rate_hz)
    if not len(t):
        return []
    _, p = run.motion.poses(t)
    sh, sv = cfg.noise.gnss_sigma_m
    p = p + rng.normal(0, 1, p.shape) * np.array([sh, sh, sv])
    lla = enu_to_geodetic(p, cfg.gnss_origin)
    cov = {"covariance": np.diag([sh**2, sh**2, sv**2]).ravel()}
    src = ("GNSS", "fix")
    return [
        _Msg(float(ti), 4, src, "navsatfix", (cfg.start_time + ti, *g, "gps"), cov)
        for ti, g in zip(t, lla, strict=True)
    ]


def _grid(lo: float, hi: float, rate: float) -> np.ndarray:
    """Sample times k / rate in [lo, hi)."""
    k0, k1 = int(np.ceil(lo * rate - 1e-9)), int(np.ceil(hi * rate - 1e-9))
    return np.arange(k0, k1) / rate


def simulate(config: SimConfig, out_dir: Path, progress: Progress | None = None, overwrite: bool = False) -> SimResult:
    """Simulate `config` into `out_dir`: the bag and its truth files (see `output_paths`). Progress is
    reported per 0.1 s window; on cancellation or error the partial bag is removed."""
    progress = progress or Progress()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = output_paths(config, out_dir)
    _claim(paths["bag"], overwrite)
    paths["config"].unlink(missing_ok=True)
    timer = _Timer()
    try:
        messages, run = _simulate_into(config, paths, progress, timer)
    except BaseException:
        _claim(paths["bag"], overwrite=True)  # a partial bag would pass for a complete recording
        raise
    result = SimResult(
        paths["bag"], paths["trajectory"], paths["mesh"], paths["extrinsics"], paths["config"],
        messages, dict(run.points), run.caster.rays_cast, timer.seconds,
    )  # fmt: skip
    t0 = time.perf_counter()
    _write_truth(run, result)
    timer.add("truth", t0)
    return result


def cached(config: SimConfig, out_dir: Path) -> SimResult | None:
    """The result of an earlier `simulate(config, out_dir)` when its files are all there and its recorded
    config equals `config` (so a demo can build its sequence once and reuse it), else None."""
    paths = output_paths(config, Path(out_dir))
    if not all(p.exists() for p in paths.values()):
        return None
    try:
        recorded = json.loads(paths["config"].read_text(encoding="utf-8"))
        same = SimConfig.from_dict(recorded["config"]) == config
        summary = recorded["result"]
    except (ValueError, KeyError, TypeError):
        return None
    if not same:
        return None
    return SimResult(
        paths["bag"], paths["trajectory"], paths["mesh"], paths["extrinsics"], paths["config"],
        summary["messages"], summary["points"], summary["rays"], {},
    )  # fmt: skip


def _simulate_into(
    config: SimConfig, paths: dict[str, Path], progress: Progress, timer: _Timer
) -> tuple[dict[str, int], _Run]:
    from lidarbench.pipeline.bags.writer import BagWriter

    progress.update("scene", 0.0, config.scene.name)
    run = _prepare(config, timer)
    stamps = {k: _frame_stamps(run, k) for k in config.sensors}
    rngs = {k: (_rng(config.seed, "lidar", LIDAR_KEYS.index(k)), _rng(config.seed, "ambient", LIDAR_KEYS.index(k)))
            for k in config.sensors}  # fmt: skip
    mocap_rng, gnss_rng = _rng(config.seed, "mocap"), _rng(config.seed, "gnss")
    counts = run.points
    sources: Counter = Counter()
    windows = int(np.ceil(config.duration_s / WINDOW_S))
    with BagWriter(paths["bag"], config.release, config.fmt) as writer:
        topic_of = writer.topics.topic
        for w in range(windows):
            lo, hi = w * WINDOW_S, min((w + 1) * WINDOW_S, config.duration_s)
            msgs: list[_Msg] = []
            for key in config.sensors:
                for stamp in stamps[key][(stamps[key] >= lo) & (stamps[key] < hi)]:
                    msgs += _lidar_messages(run, writer, key, float(stamp), timer, rngs[key], counts)
            msgs += _imu_messages(run, lo, hi)
            if config.with_mocap:
                msgs += _mocap_messages(run, lo, hi, mocap_rng)
            if config.with_gnss:
                msgs += _gnss_messages(run, lo, hi, gnss_rng)
            t0 = time.perf_counter()
            for m in sorted(msgs, key=lambda m: (m.stamp, m.order)):
                m.emit(writer)
                sources[m.source] += 1
            timer.add("write", t0)
            progress.update("simulate", (w + 1) / windows, f"{hi:.1f}/{config.duration_s:.1f} s")
    return {topic_of(*src): n for src, n in sources.items()}, run


def _claim(bag: Path, overwrite: bool) -> None:
    if not bag.exists():
        return
    if not overwrite:
        raise FileExistsError(f"{bag} already exists; remove it or pass overwrite (CLI: --force)")
    if bag.is_dir():
        import shutil

        shutil.rmtree(bag)
    else:
        bag.unlink()


def _write_truth(run: _Run, result: SimResult) -> None:
    """Truth beside the bag; the .sim.json is written last, so its presence marks a complete run."""
    cfg = run.config
    paths = {k: getattr(result, k) for k in ("trajectory", "mesh", "extrinsics", "config")}
    t = np.arange(0.0, cfg.duration_s + 1e-9, 1.0 / cfg.truth_rate_hz)
    r, p = run.motion.poses(t)
    q = Rotation.from_matrix(r).as_quat()
    table = np.column_stack([cfg.start_time + t, p, q])
    np.savetxt(paths["trajectory"], table, fmt=["%.6f"] + ["%.9f"] * 7,
               header="timestamp tx ty tz qx qy qz qw (base_link in world, lidarbench digital twin)")  # fmt: skip
    write_ply(paths["mesh"], run.scene.vertices, run.scene.triangles, run.scene.albedo)
    write_extrinsics(paths["extrinsics"], extrinsics_document(
        [m.as_json() for m in run.mounts.values()], keyed={m.name: k for k, m in run.mounts.items()},
        kind=cfg.extrinsics))
    derived = {
        "world_frame": "ENU at gnss_origin (x east, y north, z up); MOCAP poses are of base_link in it",
        "start_time": cfg.start_time,
        "still_intervals_s": run.motion.profile.still_intervals(cfg.duration_s),
        "path_length_m": run.motion.length,
        "lidar_phase_s": {k: run.lidar_phase[k] for k in cfg.sensors},
        "imu": {
            k: {
                "frame_id": run.mounts[k].frame_id,
                "rate_hz": IMU_RATE_HZ[k],
                "first_stamp_s": float(s.t[0]),
                "gyro_bias": s.gyro_bias.tolist(),
                "accel_bias": s.accel_bias.tolist(),
                "accel_unit": "g" if cfg.livox_imu_in_g and run.specs[k].kind == "livox" else "m/s^2",
            }
            for k, s in run.imus.items()
        },  # fmt: skip
        "range_image_mm_per_count": RANGE_IMAGE_MM_PER_COUNT,
        "ouster_columns": cfg.columns,
    }
    summary = {"messages": result.messages, "points": result.points, "rays": result.rays}
    doc = {"config": cfg.to_dict(), "derived": derived, "result": summary}
    paths["config"].write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
