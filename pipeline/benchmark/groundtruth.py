"""Ground truth at scale: several sequences as a matrix on Dask (one task per sequence), and the NDT stage
of a long sequence split into chunks of consecutive scans on other workers, joined in scan order.

Each chunk starts from the prior map's own pose (the odometry the map was built with) a few warm-up scans
before its first scan, instead of from the previous chunk's last NDT pose, so the chunks do not wait for one
another; the warm-up scans, localised only to give the motion model its velocity, are dropped in the join."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from lidarbench.pipeline.progress import Progress, silent

if TYPE_CHECKING:
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig
    from lidarbench.pipeline.mapping.result import MapResult
    from lidarbench.pipeline.ndt.config import NdtConfig
    from lidarbench.pipeline.ndt.gyro import GyroRotations
    from lidarbench.pipeline.ndt.sequence import LocalizationResult
    from lidarbench.pipeline.trajectory import Trajectory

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


def localize_chunk(bag_path: str, sensor: str, points: np.ndarray, config: NdtConfig,
                   chunk: Chunk, gyro: GyroRotations | None = None) -> LocalizationResult:
    """The NDT of one chunk's scans (a Dask task; the map points arrive scattered once per worker); `gyro`: the
    deskew's rotation source (pipeline.mapping.groundtruth.deskew_gyro)."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.ndt import NdtMap, localize_sequence

    ndt_map = NdtMap.build(points, config)
    with open_bag(bag_path) as bag:
        frames = bag.frames(sensors=[sensor], roles=("points",), start=chunk.start, stop=chunk.stop)
        scans = ((f.stamp, f.xyz(), f.points["time"].ravel()) if f.has_time else (f.stamp, f.xyz()) for f in frames)
        return localize_sequence(ndt_map, scans, chunk.initial, config, gyro=gyro)


def join(chunks: list[Chunk], results: list[LocalizationResult]) -> LocalizationResult:
    """The chunks' results as one, in scan order (poor-match indices shifted to the sequence's)."""
    from lidarbench.pipeline.ndt.sequence import LocalizationResult

    order = sorted(range(len(chunks)), key=lambda i: chunks[i].first)
    arrays = {name: np.concatenate([getattr(results[i], name)[chunks[i].warmup:] for i in order]) for name in ARRAYS}
    warnings = [replace(w, index=w.index - chunks[i].warmup + chunks[i].first) for i in order
                for w in results[i].warnings if w.index >= chunks[i].warmup]
    return LocalizationResult(**arrays, warnings=warnings)


# The chunk size of a server groundtruth job on a cluster when its params name none: 60 s of a 10 Hz lidar,
# so a minutes-long sequence (the TIERS ones run 2-10 min) spreads over several workers and a short one stays
# one piece (a chunk rebuilds the NDT map, seconds the split must win back).
DEFAULT_CHUNK_SCANS = 600


@dataclass
class ChunkedLocalizer:
    """generate_ground_truth's NDT stage split into chunks of `chunk_scans` scans, run as tasks of the Dask
    cluster and joined in scan order; a sequence of at most `chunk_scans` scans (or chunk_scans 0) is localised
    in one piece here. The cluster: this task's own when called on a Dask worker (worker_client), else the
    scheduler at `scheduler` (a server job's process), else none (the chunks one after another here)."""

    chunk_scans: int
    scheduler: str | None = None
    chunks: int = 0  # how many chunks the last call ran (1: one piece)

    def __call__(self, bag: Path, result: MapResult, config: GroundTruthConfig,
                 progress: Progress) -> tuple[Trajectory, LocalizationResult]:
        from lidarbench.pipeline.bags.reader import open_bag
        from lidarbench.pipeline.geometry import invert
        from lidarbench.pipeline.mapping.groundtruth import deskew_gyro, localize_scans
        from lidarbench.pipeline.mapping.write import poses_trajectory

        spin = next(iter(result.extrinsics))
        with open_bag(bag) as b:
            record_times = b.stamps(spin)
            if not self.chunk_scans or len(record_times) <= self.chunk_scans:
                gyro = None
            else:
                gyro = deskew_gyro(b, result, config.deskew, progress)
        if not self.chunk_scans or len(record_times) <= self.chunk_scans:
            self.chunks = 1
            return localize_scans(bag, result, config, progress)  # type: ignore[no-any-return]
        extrinsic = result.extrinsics[spin]
        chunks = plan_chunks(record_times, result.odometry.interpolate, extrinsic, self.chunk_scans)
        self.chunks = len(chunks)
        parts = _run_chunks(str(bag), spin, result.points, config.ndt, chunks, self.scheduler, progress, gyro)
        loc = join(chunks, parts)
        return poses_trajectory(loc.stamps, loc.poses @ invert(extrinsic), "ndt"), loc


def sequence_ground_truth(bag_path: str, out_dir: str, config: GroundTruthConfig, chunk_scans: int = 0,
                          progress: Progress | None = None) -> dict[str, Any]:
    """Algorithm 1 then NDT for one sequence (a Dask task when run as a matrix). With `chunk_scans` and more
    scans than that, the NDT chunks are handed to the cluster from within this task (worker_client)."""
    from lidarbench.pipeline.mapping.groundtruth import generate_ground_truth

    localizer = ChunkedLocalizer(chunk_scans)
    gt = generate_ground_truth(Path(bag_path), Path(out_dir), config, progress or silent(), localize=localizer)
    return _summary(gt, chunks=localizer.chunks)


def _run_chunks(bag: str, spin: str, points: np.ndarray, ndt: NdtConfig, chunks: list[Chunk],
                scheduler: str | None, progress: Progress,
                gyro: GyroRotations | None = None) -> list[LocalizationResult]:  # fmt: skip
    """The chunks as tasks of the cluster (on a worker, this task secedes while it waits), in plan order; the
    progress advances a chunk at a time (and a cancel stops waiting: the futures are released with the client)."""
    from distributed import Client, as_completed, get_worker, worker_client

    try:
        get_worker()
        cluster = worker_client()
    except ValueError:  # not inside a Dask task
        cluster = Client(scheduler, timeout="30s", set_as_default=False) if scheduler else None
    if cluster is None:
        out = []
        for c in chunks:
            progress.update("ndt", c.index / len(chunks), f"chunk {c.index + 1} of {len(chunks)} here")
            out.append(localize_chunk(bag, spin, points, ndt, c, gyro))
        return out
    with cluster as client:
        progress.update("ndt", 0.0, f"{len(chunks)} chunks sent to the cluster")
        shared = client.scatter(points, broadcast=True)
        futures = {client.submit(localize_chunk, bag, spin, shared, ndt, c, gyro, pure=False): c.index
                   for c in chunks}
        results: dict[int, LocalizationResult] = {}
        for future in as_completed(list(futures), loop=client.loop):  # a client that is not the default one
            results[futures[future]] = future.result()
            progress.update("ndt", len(results) / len(chunks), f"chunk {futures[future] + 1} done "
                            f"({len(results)} of {len(chunks)})")
        return [results[c.index] for c in chunks]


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
