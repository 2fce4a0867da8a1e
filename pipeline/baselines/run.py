"""One baseline run: a pipeline over one lidar of a bag, in a process of its own, measured and scored.

    from lidarbench.pipeline.baselines import RunRequest, run_baseline
    result = run_baseline(RunRequest("kiss-icp", Path("twin.bag"), "OS0", Path("out.tum")), progress)
    result.status          # "succeeded" | "failed" | "timeout"
    result.summary         # the JSON `lidarbench run --json` prints (resources, platform, APE when scorable)

`run_baseline` raises BaselineError (a lidarbench error: message for the user) for a request that cannot start
(unknown pipeline or sensor, a bag without that lidar, a lidar the pipeline refuses, an unknown or mistyped
parameter), and Cancelled when progress.should_stop() turns true (the child is killed). A run that started and
then failed (the pipeline threw, aborted the process, timed out, returned nothing, only identity poses or
implausible motion) is a RunResult with status "failed"/"timeout" and `error`; the trajectory file is written only
on success (to a temporary name first, so a failed run leaves nothing half-written)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from lidarbench.pipeline.errors import BaselineError
from lidarbench.pipeline.progress import Cancelled, Progress, silent

Frame = Literal["sensor", "base_link"]
FRAMES: tuple[str, ...] = ("sensor", "base_link")
# A run may take this many times the data's duration (plus start-up) before it is stopped: the slowest pipeline
# measured here (LIO-SAM) ran at about 5x real time on 2 shared cores.
TIMEOUT_PER_DATA_S = 30.0
TIMEOUT_STARTUP_S = 120.0
# Faster than this between two poses is not a pushed cart, a hand-held rig or a car: the estimate diverged.
MAX_SPEED_MPS = 50.0
SAMPLE_S = 0.2
LOG_TAIL = 15


@dataclass(frozen=True)
class RunRequest:
    """What to run. `params` are overrides merged over the pipeline's default_params(); `imu` picks another
    lidar's IMU (default: the lidar's own, the OS0's for the VLP-16); `start`/`duration` (s from the bag's start)
    cut the span; `extrinsics` is published, nominal or a calibration/extrinsics JSON (default: the twin's own
    beside a twin bag, else published); `ground_truth` a base_link trajectory file to score against (default: the
    twin truth beside the bag, else its MOCAP, else its GNSS)."""

    pipeline: str
    bag: Path
    sensor: str
    out: Path
    frame: Frame = "sensor"
    params: Mapping[str, Any] = field(default_factory=dict)
    imu: str | None = None
    start: float | None = None
    duration: float | None = None
    extrinsics: str | None = None
    ground_truth: Path | None = None
    timeout_s: float | None = None
    manifest: Path | None = None
    score: bool = True


@dataclass(frozen=True)
class RunResult:
    status: Literal["succeeded", "failed", "timeout"]
    trajectory: Path | None  # the written TUM file (None unless succeeded)
    summary: dict[str, Any]  # pipeline, version, params, sensor, frames, poses, resources, platform, ape, ...
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "succeeded"

    def raise_for_status(self) -> RunResult:
        if not self.ok:
            raise BaselineError(f"{self.summary.get('pipeline')} on {self.summary.get('sensor')}: {self.error}")
        return self


@dataclass(frozen=True)
class _Plan:
    """A validated request: everything the child needs, and what the summary reports about it."""

    request: RunRequest
    info: Any
    params: dict[str, Any]
    sensor: str
    imu: str | None
    frames: int
    start: float | None
    stop: float | None
    data_s: float


def plan(request: RunRequest) -> _Plan:
    """Validate a request without running it (BaselineError naming what is wrong)."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.baselines.base import merge_params
    from lidarbench.pipeline.baselines.registry import load_registry
    from lidarbench.pipeline.baselines.rig import imu_sensor
    from lidarbench.pipeline.diagnostics import InputError
    from lidarbench.pipeline.manifest import load_manifest

    if request.frame not in FRAMES:
        raise BaselineError(f"frame must be one of {', '.join(FRAMES)}, not {request.frame!r}")
    manifest = load_manifest(request.manifest)
    info = load_registry().info(request.pipeline)
    try:
        sensor = manifest.sensor(request.sensor)
    except KeyError:
        lidars = ", ".join(s.key for s in manifest.sensors if s.is_lidar)
        raise BaselineError(f"unknown sensor {request.sensor!r}; lidars: {lidars}") from None
    refusal = info.refusal(sensor.key)
    if refusal:
        raise BaselineError(f"{info.name} cannot take the {sensor.name} ({sensor.key}): {refusal}")
    params = merge_params(info, request.params)
    if not Path(request.bag).exists():
        raise BaselineError(f"{request.bag}: no such bag")
    try:
        bag = open_bag(request.bag, manifest=manifest)
    except InputError as exc:
        raise BaselineError(str(exc)) from None
    with bag:
        if not bag.has(sensor.key, "points"):
            have = ", ".join(manifest.sensor(k).key for k, infos in bag.sensors.items()
                             if k in {m.name for m in manifest.sensors} and any(i.role == "points" for i in infos))
            raise BaselineError(f"{Path(request.bag).name} has no {sensor.name} ({sensor.key}) scans; its lidars: "
                                f"{have or 'none'}")
        imu = imu_sensor(manifest, sensor.key, request.imu, lambda k: bag.has(k, "imu")) if info.needs_imu else None
        start = None if request.start is None else bag.start + float(request.start)
        stop = None if request.duration is None else (start if start is not None else bag.start) + request.duration
        stamps = bag.stamps(sensor.key)
        keep = np.ones(len(stamps), bool) if start is None else stamps >= start
        chosen = stamps[keep if stop is None else keep & (stamps < stop)]
    if len(chosen) < 2:
        raise BaselineError(f"{Path(request.bag).name}: {len(chosen)} {sensor.key} scans in the chosen span; "
                            "a run needs at least 2")
    data_s = float(chosen[-1] - chosen[0]) + 1.0 / float(sensor.rate_hz or 10.0)
    return _Plan(request, info, params, sensor.key, imu, int(len(chosen)), start, stop, data_s)


def run_baseline(request: RunRequest, progress: Progress | None = None) -> RunResult:
    """Run `request` (see the module doc for what raises and what returns a failed result)."""
    progress = progress or silent()
    p = plan(request)
    with tempfile.TemporaryDirectory(prefix="lidarbench-run-") as tmp:
        work = Path(tmp)
        outcome = _execute(p, work, progress)
        summary = _summary(p, outcome)
        if outcome.error:
            return RunResult("timeout" if outcome.timed_out else "failed", None, summary, outcome.error)
        poses = np.load(work / "poses.npy")
    problem = check_poses(poses)
    if problem:
        summary.update(status="failed", error=f"{p.info.name} {problem}")
        return RunResult("failed", None, summary, summary["error"])
    trajectory, extrinsic = _trajectory(p, poses)
    path = _write(request.out, trajectory)
    summary.update(poses=len(poses), trajectory=str(path))
    if request.score:
        summary["ape"] = score(p, trajectory, extrinsic)
    return RunResult("succeeded", path, summary)


@dataclass
class _Outcome:
    events: dict[str, dict[str, Any]] = field(default_factory=dict)
    resources: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    error: str | None = None
    timed_out: bool = False


def _execute(p: _Plan, work: Path, progress: Progress) -> _Outcome:
    from lidarbench.pipeline.baselines.resources import ResourceSampler

    spec = {"pipeline": p.request.pipeline, "bag": str(Path(p.request.bag).resolve()), "sensor": p.sensor,
            "imu": p.imu, "params": p.params, "start": p.start, "stop": p.stop, "frames": p.frames,
            "extrinsics": p.request.extrinsics, "poses_out": str(work / "poses.npy"),
            "manifest": str(p.request.manifest) if p.request.manifest else None}
    (work / "spec.json").write_text(json.dumps(spec), encoding="utf-8")
    timeout = p.request.timeout_s or TIMEOUT_STARTUP_S + TIMEOUT_PER_DATA_S * p.data_s
    read_fd, write_fd = os.pipe()
    log_path = work / "child.log"
    outcome = _Outcome()
    started = time.perf_counter()
    with open(log_path, "wb") as log:
        child = subprocess.Popen(
            [sys.executable, "-m", "lidarbench.pipeline.baselines.child", str(work / "spec.json"), str(write_fd)],
            pass_fds=(write_fd,), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    os.close(write_fd)
    sampler = ResourceSampler(child.pid)
    buffer = b""
    progress.update("run", 0.0, f"{p.info.name} on {p.sensor}: starting")
    try:
        with os.fdopen(read_fd, "rb", buffering=0) as pipe:
            while True:
                ready, _, _ = select.select([pipe], [], [], SAMPLE_S)
                if ready:
                    chunk = pipe.read(65536)
                    if not chunk:
                        break
                    buffer += chunk
                    *lines, buffer = buffer.split(b"\n")
                    for line in lines:
                        _event(json.loads(line), outcome, sampler, progress, p)
                sampler.sample()
                if progress.should_stop():
                    raise Cancelled(f"cancelled during {p.info.name} on {p.sensor}")
                if time.perf_counter() - started > timeout:
                    outcome.timed_out = True
                    outcome.error = f"did not finish within the {timeout:.0f} s timeout and was stopped"
                    break
    except BaseException:
        _kill(child)
        raise
    if outcome.timed_out:
        _kill(child)
    code = child.wait()
    outcome.wall_s = time.perf_counter() - started
    outcome.resources = sampler.summary()
    if outcome.error is None:
        if "error" in outcome.events:
            outcome.error = outcome.events["error"]["message"]
        elif code != 0 or "done" not in outcome.events:
            outcome.error = _death(code, outcome, log_path)
    return outcome


def _event(event: dict[str, Any], outcome: _Outcome, sampler: Any, progress: Progress, p: _Plan) -> None:
    kind = event.get("event", "")
    outcome.events[kind] = event
    if kind == "start":
        sampler.begin()
    elif kind == "frame":
        done, total = int(event["done"]), max(int(event["total"]), 1)
        progress.update("run", done / total, f"{p.info.name} on {p.sensor}: scan {done}/{total}")


def _death(code: int, outcome: _Outcome, log_path: Path) -> str:
    """How a child that sent no error ended: a signal (a compiled pipeline's abort or crash) or an exit code."""
    if code < 0:
        try:
            how = f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            how = f"was killed by signal {-code}"
    else:
        how = f"exited with code {code}"
    frame = outcome.events.get("frame", {})
    where = f" at scan {frame.get('done', 0)}/{frame.get('total', '?')}" if "start" in outcome.events else \
        " before the first scan"
    tail = log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()[-LOG_TAIL:]
    return f"the pipeline process {how}{where}" + (": " + " | ".join(tail) if tail else "")


def _kill(child: subprocess.Popen) -> None:
    """The child and anything it started: its own process group (start_new_session)."""
    if child.poll() is None:
        try:
            os.killpg(child.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    child.wait()


def check_poses(poses: np.ndarray) -> str | None:
    """Why a pose table (stamp + 4x4 per row) is no usable estimate, or None."""
    if len(poses) == 0:
        return "returned no poses"
    if not np.isfinite(poses).all():
        return "returned non-finite poses (it diverged)"
    m = poses[:, 1:].reshape(-1, 4, 4)
    if len(m) > 1 and np.allclose(m, np.eye(4), atol=1e-12):
        return (f"returned only identity poses ({len(m)}): it did not track (LIO-SAM does this without a ring per "
                "point)")
    if len(m) > 1:
        dt = np.diff(poses[:, 0])
        step = np.linalg.norm(np.diff(m[:, :3, 3], axis=0), axis=1)
        fast = step > MAX_SPEED_MPS * np.maximum(dt, 0.1)
        if fast.any():
            i = int(np.argmax(fast))
            return (f"diverged: the pose jumped {step[i]:.1f} m in {dt[i]:.2f} s at t = {poses[i + 1, 0]:.3f} "
                    f"(more than {MAX_SPEED_MPS:g} m/s)")
    return None


def _trajectory(p: _Plan, poses: np.ndarray) -> tuple[Any, np.ndarray]:
    from lidarbench.pipeline.baselines import rig
    from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions
    from lidarbench.pipeline.geometry import invert
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.pipeline.trajectory.core import Trajectory

    manifest = load_manifest(p.request.manifest)
    table, _ = rig.extrinsics(Path(p.request.bag), manifest, p.request.extrinsics)
    extrinsic = rig.extrinsic(table, manifest, p.sensor)
    m = poses[:, 1:].reshape(-1, 4, 4)
    if p.request.frame == "base_link":
        m = m @ invert(extrinsic)
    order = np.argsort(poses[:, 0], kind="stable")
    traj = Trajectory(poses[order, 0].copy(), m[order, :3, 3].copy(), matrices_to_quaternions(m[order, :3, :3]))
    return traj, extrinsic


def _write(out: Path, trajectory: Any) -> Path:
    from lidarbench.pipeline.trajectory.write import write_tum

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    write_tum(partial, trajectory)
    os.replace(partial, out)
    return out


def score(p: _Plan, trajectory: Any, extrinsic: np.ndarray) -> dict[str, Any] | None:
    """APE as the leaderboard computes it: translation, SE(3) Umeyama, base_link (the sensor's extrinsic applied
    to a sensor-frame estimate), N/A (mean None) when the diverged rule fires. None without a reference."""
    from lidarbench.pipeline.baselines.rig import reference
    from lidarbench.pipeline.evaluation import ApeConfig, EvaluationError, evaluate_ape

    ref = reference(Path(p.request.bag), p.request.ground_truth)
    if ref is None:
        return None
    truth, source = ref
    config = ApeConfig(align="se3", extrinsic=extrinsic if p.request.frame == "sensor" else None)
    try:
        result = evaluate_ape(truth, trajectory, config)
    except EvaluationError as exc:
        return {"ground_truth": source, "error": str(exc), "diverged": True, "diverged_reason": str(exc),
                "mean": None, "std": None, "rmse": None}
    stats, diverged = result.stats, bool(result.diverged)

    def num(key: str) -> float | None:
        value = stats.get(key)
        return None if diverged or value is None or not np.isfinite(value) else float(value)

    return {"ground_truth": source, "align": "se3", "metric": "translation (m)", "mean": num("mean"),
            "std": num("std"), "rmse": num("rmse"), "median": num("median"), "max": num("max"),
            "matched": int(result.matched), "coverage": float(result.coverage), "diverged": diverged,
            "diverged_reason": result.diverged_reason}


def _summary(p: _Plan, o: _Outcome) -> dict[str, Any]:
    from lidarbench.pipeline.baselines.resources import platform_info

    done = o.events.get("done", {})
    start = o.events.get("start", {})
    busy = float(done.get("pipeline_s") or 0.0)
    frames = int(done.get("frames") or o.events.get("frame", {}).get("done") or 0)
    poses = int(done.get("poses") or 0)
    return {
        "pipeline": p.info.name, "version": p.info.version, "source": p.info.source, "url": p.info.url,
        "params": p.params, "sensor": p.sensor, "imu": start.get("imu"), "lidar": start.get("lidar"),
        "frame": p.request.frame, "bag": str(p.request.bag), "frames": frames, "poses": poses,
        "data_s": round(p.data_s, 3), "wall_s": round(o.wall_s, 3), "pipeline_s": round(busy, 3),
        "imu_samples": int(done.get("imu_samples") or 0), **{k: v for k, v in o.resources.items() if k != "samples"},
        "pose_rate_hz": round(poses / busy, 2) if busy > 0 else None,
        "frames_per_s": round(frames / busy, 2) if busy > 0 else None,
        "realtime_factor": round(p.data_s / busy, 2) if busy > 0 and frames == p.frames else None,
        "platform": platform_info(), "trajectory": None, "ape": None,
        "status": "failed" if o.error else "succeeded", "error": o.error,
    }
