"""Ground truth at scale: several sequences as a matrix on Dask (one task per sequence), and the NDT stage
of a long sequence split into chunks of consecutive scans on other workers, joined in scan order.

Each chunk starts from the prior map's own pose (the odometry the map was built with) a few warm-up scans
before its first scan, instead of from the previous chunk's last NDT pose, so the chunks do not wait for one
another; the warm-up scans, localised only to give the motion model its velocity, are dropped in the join."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from lidarbench.pipeline.progress import Progress, silent

if TYPE_CHECKING:
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig
    from lidarbench.pipeline.ndt.sequence import LocalizationResult

# scans a chunk localises before its first kept one, discarded: they give its motion model (deskew and
# prediction) the velocity the scan before would have had in one piece
WARMUP_SCANS = 5
ARRAYS = ("stamps", "poses", "fitness", "rmse", "scores", "iterations", "converged", "poor", "retried", "seconds")


@dataclass(frozen=True)
class Chunk:
    index: int
    first: int  # scan index (in the sequence) of its first kept scan
    lead: int  # scan index where its NDT starts: `first - lead` warm-up scans settle the motion model
    start: float | None  # record time between the scan before `lead` and `lead` (None: from the start)
    stop: float | None  # record time between its last scan and the next chunk's first (None: to the end)
    initial: np.ndarray  # 4x4 sensor pose in the map frame at scan `lead`

    @property
    def warmup(self) -> int:
        return self.first - self.lead


def plan_chunks(record_times: np.ndarray, pose_at: Callable[[float], np.ndarray], extrinsic: np.ndarray,
                chunk_scans: int, warmup: int = WARMUP_SCANS) -> list[Chunk]:
    """Consecutive chunks of `chunk_scans` scans; `pose_at(t)` is the map's base_link pose at time t. Bounds
    are midway between scans, so float rounding of the stamps cannot drop or repeat a scan."""
    if chunk_scans < 1:
        raise ValueError(f"chunk size must be at least 1 scan, got {chunk_scans}")
    t = np.asarray(record_times, dtype=np.float64)
    firsts = list(range(0, len(t), chunk_scans))
    chunks = []
    for i, first in enumerate(firsts):
        lead = max(0, first - warmup)
        end = firsts[i + 1] if i + 1 < len(firsts) else None
        chunks.append(Chunk(i, first, lead, None if lead == 0 else float((t[lead - 1] + t[lead]) / 2),
                            None if end is None else float((t[end - 1] + t[end]) / 2),
                            pose_at(float(t[lead])) @ extrinsic))
    return chunks


def localize_chunk(bag_path: str, sensor: str, points: np.ndarray, ndt: dict[str, Any],
                   chunk: Chunk) -> LocalizationResult:
    """The NDT of one chunk's scans (a Dask task; the map points arrive scattered once per worker)."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.ndt import NdtConfig, NdtMap, localize_sequence

    config = NdtConfig(**ndt)
    ndt_map = NdtMap.build(points, config)
    with open_bag(bag_path) as bag:
        frames = bag.frames(sensors=[sensor], roles=("points",), start=chunk.start, stop=chunk.stop)
        scans = ((f.stamp, f.xyz(), f.points["time"].ravel()) if f.has_time else (f.stamp, f.xyz()) for f in frames)
        return localize_sequence(ndt_map, scans, chunk.initial, config)


def join(chunks: list[Chunk], results: list[LocalizationResult]) -> LocalizationResult:
    """The chunks' results as one, in scan order (poor-match indices shifted to the sequence's)."""
    from lidarbench.pipeline.ndt.sequence import LocalizationResult

    order = sorted(range(len(chunks)), key=lambda i: chunks[i].first)
    arrays = {name: np.concatenate([getattr(results[i], name)[chunks[i].warmup:] for i in order]) for name in ARRAYS}
    warnings = [replace(w, index=w.index - chunks[i].warmup + chunks[i].first) for i in order
                for w in results[i].warnings if w.index >= chunks[i].warmup]
    return LocalizationResult(**arrays, warnings=warnings)


def sequence_ground_truth(bag_path: str, out_dir: str, config: GroundTruthConfig, chunk_scans: int = 0,
                          progress: Progress | None = None) -> dict[str, Any]:
    """Algorithm 1 then NDT for one sequence (a Dask task when run as a matrix). With `chunk_scans` and more
    scans than that, the NDT chunks are handed to the cluster from within this task (worker_client)."""
    from lidarbench.pipeline.geometry import invert
    from lidarbench.pipeline.mapping.build import build_map
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthResult, generate_ground_truth, refine_scans
    from lidarbench.pipeline.mapping.report import write_report
    from lidarbench.pipeline.mapping.write import poses_trajectory
    from lidarbench.pipeline.trajectory import write_tum

    progress = progress or silent()
    bag, out = Path(bag_path), Path(out_dir)
    record_times = _record_times(bag, config)
    if not chunk_scans or len(record_times) <= chunk_scans:
        gt = generate_ground_truth(bag, out, config, progress)
        return _summary(gt, chunks=1)
    t = time.perf_counter()
    result = build_map(bag, out / "map", config.map, progress.sub("build-map", 0.0, 0.6))
    timings = {"build-map": time.perf_counter() - t}
    spin = next(iter(result.extrinsics))
    extrinsic = result.extrinsics[spin]
    chunks = plan_chunks(record_times, result.odometry.interpolate, extrinsic, chunk_scans)
    t = time.perf_counter()
    loc = join(chunks, _run_chunks(str(bag), spin, result.points, dict(config.ndt), chunks))
    timings["ndt"] = time.perf_counter() - t
    trajectory = poses_trajectory(loc.stamps, loc.poses @ invert(extrinsic), "ndt")
    files = {"groundtruth_tum": out / "groundtruth.tum", "ndt_fitness_csv": out / "ndt_fitness.csv"}
    ndt_trajectory, refined = None, None
    if config.refine.enabled:
        ndt_trajectory = trajectory
        trajectory, refined = refine_scans(bag, result, loc, config.refine, progress.sub("refine", 0.8, 0.95))
        files["ndt_tum"] = write_tum(out / "groundtruth_ndt.tum", ndt_trajectory)
    write_tum(files["groundtruth_tum"], trajectory)
    loc.write_fitness_csv(files["ndt_fitness_csv"])
    gt = GroundTruthResult(result, trajectory, loc, timings, files, ndt_trajectory, refined)
    files.update(write_report(bag, gt, out))
    return _summary(gt, chunks=len(chunks))


def _record_times(bag: Path, config: GroundTruthConfig) -> np.ndarray:
    from lidarbench.pipeline.bags.reader import open_bag

    with open_bag(bag) as b:
        return b.stamps(config.map.spinning)


def _run_chunks(bag: str, spin: str, points: np.ndarray, ndt: dict[str, Any],
                chunks: list[Chunk]) -> list[LocalizationResult]:
    """On a Dask worker: the chunks as tasks of the same cluster (this task secedes while it waits);
    elsewhere (a plain call), one after another here."""
    from distributed import get_worker, worker_client

    try:
        get_worker()
    except ValueError:  # not inside a Dask task
        return [localize_chunk(bag, spin, points, ndt, c) for c in chunks]
    with worker_client() as client:
        shared = client.scatter(points, broadcast=True)
        futures = [client.submit(localize_chunk, bag, spin, shared, ndt, c, pure=False) for c in chunks]
        return list(client.gather(futures))


def _summary(gt: Any, chunks: int) -> dict[str, Any]:
    return {"poses": len(gt.trajectory), "poor_matches": len(gt.localization.warnings), "ndt_chunks": chunks,
            "timings_s": {k: round(v, 2) for k, v in gt.timings.items()},
            "files": {k: str(v) for k, v in gt.files.items()}}


@dataclass
class SequenceOutcome:
    bag: str
    out: str
    status: str  # ok | failed
    summary: dict[str, Any]
    error: str = ""
    node: str = ""


def _sequence_task(bag: str, out: str, config: GroundTruthConfig, chunk_scans: int) -> dict[str, Any]:
    from distributed import get_worker

    return {"summary": sequence_ground_truth(bag, out, config, chunk_scans), "node": str(get_worker().address)}


def output_folders(bags: list[Path], out: Path) -> list[Path]:
    """OUT/<bag stem>/ per bag; the sequence folder's name instead where two bags share a stem."""
    stems = [b.stem if b.suffix else b.name for b in bags]
    return [out / (s if stems.count(s) == 1 else f"{b.parent.name}-{s}") for b, s in zip(bags, stems, strict=True)]


def run_groundtruth_matrix(client: Any, bags: list[Path], out: Path, config: GroundTruthConfig, chunk_scans: int,
                           retries: int = 1,
                           on_done: Callable[[SequenceOutcome], None] | None = None) -> list[SequenceOutcome]:
    """One task per sequence (its NDT chunked across the cluster when longer than `chunk_scans`); a failed
    sequence is reported with its error and does not stop the others."""
    from distributed import as_completed

    folders = output_folders(bags, out)
    futures = {client.submit(_sequence_task, str(b.resolve()), str(f.resolve()), config, chunk_scans, pure=False,
                             retries=retries): (b, f) for b, f in zip(bags, folders, strict=True)}
    outcomes = []
    for future in as_completed(list(futures)):
        bag, folder = futures[future]
        try:
            done = future.result()
            outcome = SequenceOutcome(str(bag), str(folder), "ok", done["summary"], node=done["node"])
        except Exception as exc:  # a sequence that cannot be mapped is that sequence's failure
            outcome = SequenceOutcome(str(bag), str(folder), "failed", {}, f"{type(exc).__name__}: {exc}")
        outcomes.append(outcome)
        if on_done:
            on_done(outcome)
    return outcomes
