"""Demo data: a demo user and a few scored submissions whose estimates behave like real SLAM output.

Each estimate is made from a sequence's shipped ground truth with a seeded RNG: resampled at the lidar rate,
expressed in the sensor's frame and in an arbitrary odometry frame, with a slowly growing drift (random walk in
position and yaw), per-pose noise and a small time offset. They go through the same scoring as uploads."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lidarbench.pipeline.geometry import matrices_to_pose, pose_matrices, ypr_matrix
from lidarbench.pipeline.manifest import Manifest, load_manifest
from lidarbench.server.accounts import add_user, hash_token, rotate_token
from lidarbench.server.db import prepare
from lidarbench.server.models import Submission, User
from lidarbench.server.schemas import SubmissionMeta
from lidarbench.server.scoring import load_ground_truth
from lidarbench.server.settings import Settings
from lidarbench.server.submitting import create_submission
from sqlalchemy import select
from sqlalchemy.orm import Session

DEMO_USER = "demo"


@dataclass(frozen=True)
class DemoRun:
    sequence: str
    method: str
    sensor: str
    drift_m_per_s: float  # random-walk step scale of the position drift
    yaw_drift_rad_per_s: float
    noise_m: float
    time_offset_s: float
    cpu_percent: float
    ram_mb: float
    pose_rate_hz: float


DEMO_RUNS = (
    DemoRun("Indoor06", "KISS-ICP (demo)", "OS0", 0.004, 0.0004, 0.010, 0.004, 92.0, 310.0, 10.0),
    DemoRun("Indoor06", "KISS-ICP (demo)", "Avia", 0.012, 0.0012, 0.020, 0.004, 88.0, 290.0, 10.0),
    DemoRun("Forest01", "KISS-ICP (demo)", "OS0", 0.010, 0.0008, 0.015, 0.003, 95.0, 350.0, 10.0),
    DemoRun("Forest01", "KISS-ICP (demo)", "Hori", 0.020, 0.0015, 0.025, 0.003, 90.0, 330.0, 10.0),
    DemoRun("Road03", "KISS-ICP (demo)", "OS1", 0.030, 0.0005, 0.030, 0.005, 97.0, 420.0, 10.0),
)


@dataclass(frozen=True)
class DemoSeed:
    user: str
    token: str
    submission_ids: list[int]
    token_file: Path


def demo_trajectory(manifest: Manifest, run: DemoRun, seed: int = 7) -> str:
    """A TUM file of run.sensor poses, made from the ground truth of run.sequence."""
    rng = np.random.default_rng([seed, sum(map(ord, run.sequence + run.sensor))])
    _, gt = load_ground_truth(manifest, run.sequence)
    rate = manifest.sensor(run.sensor).rate_hz
    stamps = np.arange(gt.stamps[0] + 0.2, gt.stamps[-1] - 0.2, 1.0 / rate)
    index = np.clip(np.searchsorted(gt.stamps, stamps), 0, len(gt) - 1)
    base = pose_matrices(gt.positions[index], gt.quaternions[index])
    dt = 1.0 / rate
    drift = np.cumsum(rng.normal(0, run.drift_m_per_s * np.sqrt(dt), (len(stamps), 3)), axis=0)
    drift[:, 2] *= 0.3  # vertical drift is smaller for ground robots
    yaw = np.cumsum(rng.normal(0, run.yaw_drift_rad_per_s * np.sqrt(dt), len(stamps)))
    est = np.empty_like(base)
    for i in range(len(stamps)):
        est[i] = ypr_matrix(*drift[i], yaw[i], 0.0, 0.0) @ base[i]
    est[:, :3, 3] += rng.normal(0, run.noise_m, (len(stamps), 3))
    # The SLAM run's own odometry frame: an arbitrary rigid offset that SE(3) alignment removes.
    world = ypr_matrix(*rng.uniform(-5, 5, 3), rng.uniform(-np.pi, np.pi), 0.0, 0.0)
    sensor_poses = world @ est @ manifest.extrinsic(run.sensor).matrix()  # T_world_sensor = T_world_base E
    positions, quats = matrices_to_pose(sensor_poses)
    lines = [f"# {run.method} on {run.sequence} ({run.sensor}), demo estimate made from the ground truth"]
    lines += [" ".join(f"{v:.9f}" for v in (t + run.time_offset_s, *p, *q))
              for t, p, q in zip(stamps, positions, quats, strict=True)]
    return "\n".join(lines) + "\n"


def _demo_user(session: Session, token_file: Path) -> tuple[User, str]:
    """Create the demo user, or reuse its token from token_file (so re-seeding changes nothing)."""
    user = session.scalar(select(User).where(User.name == DEMO_USER))
    if user is None:
        user, token = add_user(session, DEMO_USER)
    else:
        token = token_file.read_text().strip() if token_file.exists() else ""
        if hash_token(token) != user.token_hash:
            token = rotate_token(session, DEMO_USER)
    token_file.write_text(token + "\n")
    os.chmod(token_file, 0o600)
    return user, token


def seed_demo(settings: Settings, runs: tuple[DemoRun, ...] = DEMO_RUNS, quiet: bool = False) -> DemoSeed:
    """Idempotent: the demo user and each (sequence, method, sensor) submission are created once."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    manifest = load_manifest(settings.manifest_path)
    engine, sessions = prepare(settings.database_url)
    token_file = settings.data_dir / "demo-token.txt"
    ids = []
    try:
        with sessions() as session:
            user, token = _demo_user(session, token_file)
            for run in runs:
                existing = session.scalar(select(Submission.id).where(
                    Submission.user_id == user.id, Submission.sequence == run.sequence,
                    Submission.method == run.method, Submission.sensor == run.sensor,
                    Submission.deleted_at.is_(None)))
                if existing is None:
                    meta = SubmissionMeta(sequence=run.sequence, method=run.method, sensor=run.sensor,
                                          frame="sensor", cpu_percent=run.cpu_percent, ram_mb=run.ram_mb,
                                          pose_rate_hz=run.pose_rate_hz, platform="Intel PC",
                                          code_url="https://github.com/PRBonn/kiss-icp")
                    data = demo_trajectory(manifest, run).encode()
                    name = f"{run.sequence.lower()}_{run.sensor.lower()}.tum"
                    existing = create_submission(session, settings, manifest, user, meta, name, data,
                                                 enforce_limit=False).id
                ids.append(existing)
    finally:
        engine.dispose()
    if not quiet:
        print(f"lidarbench demo user '{DEMO_USER}', API token: {token} (also in {token_file})", flush=True)
    return DemoSeed(DEMO_USER, token, ids, token_file)


# Measured demo rows: one lidar-only and one lidar-inertial pipeline on the demo twin's OS0 (about 10 s and 30 s
# on 2 cores at 1024x10), run once and cached beside the bag like the twin itself.
DEMO_BASELINES = (("kiss-icp", "OS0"), ("lio-sam", "OS0"))


def seed_measured(settings: Settings, sequence: str, bag: Path,
                  runs: tuple[tuple[str, str], ...] = DEMO_BASELINES) -> list[int]:
    """Idempotent: each (pipeline, sensor) runs once (cached in <bag folder>/baselines/) and becomes one measured
    submission of the demo user. A pipeline that cannot run here is reported and skipped."""
    from lidarbench.pipeline.baselines.cache import cached_run
    from lidarbench.pipeline.baselines.run import RunRequest
    from lidarbench.pipeline.errors import LidarbenchError
    from lidarbench.pipeline.progress import TqdmProgress
    from lidarbench.server.submitting import create_measured_submission, measured_method

    manifest = load_manifest(settings.manifest_path)
    engine, sessions = prepare(settings.database_url)
    ids = []
    try:
        with sessions() as session:
            user = session.scalar(select(User).where(User.name == DEMO_USER))
            if user is None:
                return []
            for pipeline, sensor in runs:
                bar = TqdmProgress(desc=f"demo baseline {pipeline}")
                try:
                    result, reused = cached_run(RunRequest(pipeline, bag, sensor,
                                                           bag.parent / "baselines" / f"{pipeline}_{sensor}.tum"),
                                                bar.as_progress())
                except LidarbenchError as exc:
                    print(f"demo baseline {pipeline} on {sensor} skipped: {exc}", flush=True)
                    continue
                finally:
                    bar.close()
                if not result.ok or result.trajectory is None:
                    print(f"demo baseline {pipeline} on {sensor} failed: {result.error}", flush=True)
                    continue
                existing = session.scalar(select(Submission.id).where(
                    Submission.user_id == user.id, Submission.sequence == sequence, Submission.origin == "measured",
                    Submission.method == measured_method(result.summary), Submission.sensor == sensor,
                    Submission.deleted_at.is_(None)))
                if existing is None:
                    existing = create_measured_submission(session, settings.data_dir, manifest, user.id, sequence,
                                                          result.trajectory.read_bytes(), result.summary, None).id
                print(f"demo baseline {pipeline} on {sensor}: measured row {existing}"
                      f"{' (cached run)' if reused else ''}", flush=True)
                ids.append(existing)
    finally:
        engine.dispose()
    return ids
