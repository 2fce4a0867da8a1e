"""Job functions: thin adapters from a JobContext to the pipeline functions (and the score job).

Each writes its outputs under ctx.artifacts (<data>/sequences/<Name>/jobs/<id>/) and returns a small
JSON-able summary stored as the job's result."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lidarbench.pipeline.config import load_config
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.catalog import Catalog, local_artifacts
from lidarbench.server.jobs.context import JobContext
from lidarbench.server.models import Submission
from lidarbench.server.scoring import Upload, score_upload
from sqlalchemy import select


def score(ctx: JobContext) -> dict[str, Any]:
    """Re-score one submission (params.submission_id) or every live submission of ctx.sequence, e.g. after
    the evaluation or the ground truth changed. A submission that no longer scores keeps its old score and
    gets the error recorded. Digital-twin sequences score against the twin's truth, as uploads do."""
    catalog = Catalog.load(load_manifest(ctx.manifest_path), ctx.data_dir)
    with ctx.sessions() as session:
        if ctx.params.get("submission_id") is not None:
            ids = [int(ctx.params["submission_id"])]
        else:
            ids = list(session.scalars(select(Submission.id).where(
                Submission.sequence == ctx.sequence, Submission.deleted_at.is_(None)).order_by(Submission.id)))
    summary: dict[str, Any] = {"scored": [], "failed": {}}
    for i, sub_id in enumerate(ids):
        ctx.progress.update("score", i / max(len(ids), 1), f"submission {sub_id}")
        with ctx.sessions() as session:
            sub = session.get(Submission, sub_id)
            if sub is None:
                summary["failed"][sub_id] = "no such submission"
                continue
            upload = Upload(sub.raw, sub.filename, sub.format, sub.sensor, sub.frame)
            try:
                result = score_upload(catalog, sub.sequence, upload)
            except (LidarbenchError, ValueError, KeyError) as e:  # KeyError: the sequence (a twin folder) is gone
                sub.error = str(e)
                session.commit()
                summary["failed"][sub_id] = str(e)
                ctx.progress.log(f"submission {sub_id}: {e}")
                continue
            result.apply_to(sub)
            session.commit()
            (ctx.artifacts / f"score_{sub_id}.json").write_text(json.dumps(
                {k: result.full.get(k) for k in ("rmse", "mean", "median", "std", "min", "max", "matched",
                                                 "coverage", "diverged", "diverged_reason")}, indent=2))
            summary["scored"].append(sub_id)
            ctx.progress.log(f"submission {sub_id}: APE mean {result.ape_mean} m, std {result.ape_std} m")
    ctx.progress.update("score", 1.0, f"{len(summary['scored'])} scored")
    return summary


# --- the ground-truth pipeline (issues 4 and 5): bags and maps found under <data>/sequences/<Name>/ -------


def _find(ctx: JobContext, key: str, found: list[str], what: str) -> Path:
    """params[key] (relative to the sequence folder, or absolute), else the newest of `found`."""
    root = ctx.sequence_dir()
    if ctx.params.get(key):
        path = Path(str(ctx.params[key]))
        path = path if path.is_absolute() else root / path
        if not path.exists():
            raise InputError.single(f"params.{key}: {path} does not exist", path)
        return path
    if not found:
        raise InputError.single(f"no {what} under {root}; put one there or name it in params.{key}", root)
    return max((root / f for f in found), key=lambda p: p.stat().st_mtime)


def _bag(ctx: JobContext) -> Path:
    return _find(ctx, "bag", local_artifacts(ctx.data_dir, str(ctx.sequence)).bags, "bag (.bag, .db3, .mcap)")


def build_map(ctx: JobContext) -> dict[str, Any]:
    """Algorithm 1 on the sequence's bag; map files in the job folder. params: bag, config (MapConfig)."""
    from lidarbench.pipeline.mapping.build import build_map as run
    from lidarbench.pipeline.mapping.build import summary
    from lidarbench.pipeline.mapping.config import MapConfig

    config = MapConfig.from_dict(dict(ctx.params.get("config") or {}))
    return summary(run(_bag(ctx), ctx.artifacts, config, ctx.progress))


def groundtruth(ctx: JobContext) -> dict[str, Any]:
    """build-map then NDT of every scan: groundtruth.tum, ndt_fitness.csv, map and report in the job folder.
    params: bag, config ({"map": MapConfig, "ndt": NdtConfig fields}), chunk_scans. On a cluster (`serve
    --scheduler`) a sequence longer than chunk_scans has its NDT split into chunks across the workers, as
    `lidarbench groundtruth --chunk-scans` does."""
    from lidarbench.pipeline.benchmark.groundtruth import DEFAULT_CHUNK_SCANS, ChunkedLocalizer
    from lidarbench.pipeline.mapping.build import summary
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig, generate_ground_truth

    config = GroundTruthConfig.from_dict(dict(ctx.params.get("config") or {}))
    chunk_scans = ctx.params.get("chunk_scans")
    localizer = ChunkedLocalizer(DEFAULT_CHUNK_SCANS if chunk_scans is None else int(chunk_scans), ctx.scheduler)
    gt = generate_ground_truth(_bag(ctx), ctx.artifacts, config, ctx.progress,
                               localize=localizer if ctx.scheduler else None)
    return {"poses": len(gt.trajectory), "timings_s": gt.timings, "map": summary(gt.map),
            "poor_matches": len(gt.localization.warnings), "ndt_chunks": localizer.chunks or 1,
            "files": {k: str(v) for k, v in gt.files.items()}}


def localize(ctx: JobContext) -> dict[str, Any]:
    """NDT of a bag's scans in a built map. params: bag, map, sensor (default OS0), ndt (NdtConfig fields),
    initial: "map-origin" (default: a build-map map, whose origin is base_link at the first scan) or "bag"
    (the bag's MOCAP/GNSS pose, for a map in that frame). Writes localization.tum (sensor poses in the map
    frame) and ndt_fitness.csv."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.ndt import NdtConfig, NdtMap
    from lidarbench.pipeline.ndt.sources import localize_bag
    from lidarbench.pipeline.trajectory.write import write_tum

    sensor = str(ctx.params.get("sensor") or "OS0")
    maps = local_artifacts(ctx.data_dir, str(ctx.sequence)).maps  # scans/ folders are not maps
    map_path = _find(ctx, "map", maps, "built map (.pcd/.ply; run a build-map job first)")
    bag_path = _bag(ctx)
    config = load_config(NdtConfig, dict(ctx.params.get("ndt") or {}), where="params.ndt")
    ctx.progress.update("map", 0.0, f"NDT cells of {map_path.name}")
    ndt_map = NdtMap.from_file(map_path, config)
    with open_bag(bag_path) as bag:
        initial = _initial_pose(str(ctx.params.get("initial") or "map-origin"), bag_path, bag.manifest, sensor)
        result = localize_bag(ndt_map, bag, sensor, initial, config, ctx.progress)
    tum = write_tum(ctx.artifacts / "localization.tum", result.trajectory())
    result.write_fitness_csv(ctx.artifacts / "ndt_fitness.csv")
    return {"poses": len(result), "map": str(map_path), "poor_matches": len(result.warnings),
            "files": {"localization_tum": str(tum), "ndt_fitness_csv": str(ctx.artifacts / "ndt_fitness.csv")}}


def _initial_pose(kind: str, bag_path: Path, manifest: Any, sensor: str) -> Any:
    """None lets the NDT take the bag's MOCAP/GNSS pose; "map-origin" is the sensor's extrinsic (the one
    build-map used: the twin's JSON beside the bag, else the published one)."""
    from lidarbench.pipeline.calibration.extrinsics import bag_extrinsics
    from lidarbench.pipeline.ndt.sources import InitialPose

    if kind == "bag":
        return None
    if kind != "map-origin":
        raise InputError.single(f"params.initial must be 'map-origin' or 'bag', not {kind!r}")
    extrinsic = bag_extrinsics(bag_path, manifest).matrix(manifest, sensor)
    return InitialPose(extrinsic, f"map origin with the {sensor} extrinsic")


def calibrate(ctx: JobContext) -> dict[str, Any]:
    """Extrinsics of the bag's lidars against the OS0: calibration.json and .urdf in the job folder.
    params: bag, config (CalibrationConfig fields: sensors, initial, moments, ...)."""
    from lidarbench.pipeline.calibration import CalibrationConfig
    from lidarbench.pipeline.calibration.run import calibrate_bag

    config = load_config(CalibrationConfig, dict(ctx.params.get("config") or {}), where="params.config")
    result, warnings = calibrate_bag(_bag(ctx), config, ctx.progress)
    json_path, urdf_path = result.write(ctx.artifacts)
    for w in warnings:
        ctx.progress.log(f"warning: {w}")
    return {**result.to_dict(), "warnings": warnings, "files": {"json": str(json_path), "urdf": str(urdf_path)}}


# --- baselines (issue 12): a SLAM pipeline run here, its trajectory a measured submission ------------------------

BASELINE_PARAMS = ("pipeline", "sensor", "parameters", "bag", "imu", "start", "duration", "timeout_s")


def baseline_request(ctx: JobContext) -> Any:
    """The RunRequest of a baseline job: params pipeline, sensor, parameters (overrides of the pipeline's
    defaults), and optionally bag, imu, start, duration (s), timeout_s."""
    from lidarbench.pipeline.baselines.run import RunRequest
    from lidarbench.pipeline.errors import BaselineError

    unknown = sorted(set(ctx.params) - set(BASELINE_PARAMS))
    if unknown:
        raise BaselineError(f"unknown baseline job parameter(s) {', '.join(unknown)}; accepted: "
                            f"{', '.join(BASELINE_PARAMS)}")
    for key in ("pipeline", "sensor"):
        if not isinstance(ctx.params.get(key), str) or not ctx.params[key]:
            raise BaselineError(f"params.{key} is required (a string)")
    parameters = ctx.params.get("parameters") or {}
    if not isinstance(parameters, dict):
        raise BaselineError("params.parameters must be an object of the pipeline's parameters")

    def number(key: str) -> float | None:
        value = ctx.params.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise BaselineError(f"params.{key} must be a number of seconds, not {value!r}")
        return None if value is None else float(value)

    return RunRequest(str(ctx.params["pipeline"]), _bag(ctx), str(ctx.params["sensor"]),
                      ctx.artifacts / "trajectory.tum", "sensor", parameters, ctx.params.get("imu"),
                      number("start"), number("duration"), timeout_s=number("timeout_s"),
                      manifest=ctx.manifest_path, sequence=ctx.sequence, data_dir=ctx.data_dir)


def baseline(ctx: JobContext) -> dict[str, Any]:
    """Run a pipeline over one lidar of the sequence's bag in a child process (progress and cancel pass through),
    then submit its trajectory as a *measured* row: scored like an upload, with the measured resources and the
    run (pipeline, version, parameters, platform). A failed run fails the job with the pipeline's message and
    submits nothing."""
    from lidarbench.pipeline.baselines.run import run_baseline
    from lidarbench.pipeline.errors import BaselineError
    from lidarbench.server.models import Job
    from lidarbench.server.submitting import DuplicateSubmission, FieldErrors, create_measured_submission

    request = baseline_request(ctx)
    result = run_baseline(request, ctx.progress)
    (ctx.artifacts / "run.json").write_text(json.dumps(result.summary, indent=2, default=str), encoding="utf-8")
    if not result.ok:
        raise BaselineError(f"{result.summary['pipeline']} on {result.summary['sensor']} {result.status}: "
                            f"{result.error}")
    ctx.progress.update("submit", 1.0, "scoring the trajectory")
    manifest = load_manifest(ctx.manifest_path)
    with ctx.sessions() as session:
        job = session.get(Job, ctx.job_id)
        user_id = job.user_id if job is not None else None
        if user_id is None:
            raise BaselineError("the job has no user to submit the measured row as")
        try:
            sub = create_measured_submission(session, ctx.data_dir, manifest, user_id, str(ctx.sequence),
                                             result.trajectory.read_bytes(), result.summary, ctx.job_id)
            sub_id = sub.id
            ctx.progress.log(f"submission {sub.id}: {sub.method} on {sub.sensor}, APE mean {sub.ape_mean} m")
        except DuplicateSubmission as exc:  # a deterministic pipeline rerun: the same trajectory, stored once
            sub_id = exc.submission_id
            ctx.progress.log(f"the run gave the trajectory of submission {sub_id} again; not stored twice")
        except (FieldErrors, InputError, ValueError) as exc:
            raise BaselineError(f"the trajectory could not be submitted: {exc}") from None
        return {**{k: result.summary.get(k) for k in ("pipeline", "version", "sensor", "frames", "poses", "wall_s",
                                                       "cpu_percent", "rss_peak_mb", "pose_rate_hz",
                                                       "realtime_factor", "ape")},
                "submission_id": sub_id, "files": {"trajectory_tum": str(result.trajectory),
                                                   "run_json": str(ctx.artifacts / "run.json")}}
