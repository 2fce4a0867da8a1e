"""Checks of a generated ground truth that only a digital twin allows, from what `lidarbench simulate` wrote
beside its bag: still intervals found against the twin's own, and how much of the true surface the lidars observed
the map covers (the map-to-surface distance scores closeness only, a map of one wall would score perfectly).

"Observed" is what the recording actually hit: each return of the mapping lidars carried to the world with the
exact truth and put on the true surface (the mesh, or a swaying plant), so the lidars' fields of view, range
limits, occlusions and frame rate decide it, not a guess of what a viewpoint could see."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.mapping.still import StillPeriod


@dataclass(frozen=True)
class CompletenessConfig:
    within_m: float = 0.02  # an observed surface sample counts as mapped when a map point is this close
    # observed samples: one per occupied cell of this edge (about area-uniform); a map voxelised at 1 cm reaches
    # every such cell within 2 cm, so the figure asks for the surface, not for a resolution the map cannot have
    sample_cell_m: float = 0.02
    # a return is of the true surface when its exact-truth position is this close to the mesh or to a swaying plant
    # (at its nearest pose in its sway range): 3 sigma of the twin's 2 cm range noise; farther ones are people or
    # glass ghosts, which the map must not hold. The plants are counted: a forest's bushes are part of the world
    # a ground-truth map holds (and of the truth its distance is scored against, report.map_surface_error)
    on_surface_m: float = 0.06
    max_samples: int = 400_000
    near_m: float = 10.0  # also reported: completeness of the samples within this distance of the path
    # and per band of distance from the path (m): far samples are limited by the poses' rotation error, not by the
    # map (0.03 deg, the ground truth's typical rotation RMSE on the realistic twins, is 2.1 cm at 40 m)
    range_bands_m: tuple[float, ...] = (10.0, 20.0, 40.0)
    seed: int = 0


@dataclass(frozen=True)
class ObservedSurface:
    """Points on the true surface that the lidars hit, one per sample cell, and where they were seen from."""

    samples: np.ndarray  # (N, 3) world frame, on the mesh or on a swaying plant
    returns: int  # returns read
    on_surface: int  # of the returns put on the mesh (one per raw cell and batch), those within on_surface_m
    on_plant: np.ndarray | None = None  # (N,) bool: the sample is on a swaying plant (None: no plants)
    on_plants: int = 0  # of the returns put on the truth, those within on_surface_m of a plant and not the mesh


def sim_still_intervals(bag_path: Path) -> list[tuple[float, float]] | None:
    """The twin's still intervals as absolute stamps (s), or None for a bag that is not a twin run."""
    config = bag_path.parent / f"{bag_path.name.removesuffix('.bag')}.sim.json"
    if not config.exists():
        return None
    derived = json.loads(config.read_text())["derived"]
    t0 = float(derived["start_time"])
    return [(t0 + a, t0 + b) for a, b in derived["still_intervals_s"]]


def sim_plants(bag_path: Path) -> tuple[Any, ...]:
    """The swaying plants of a twin run (pipeline.twin.dynamic.SwayingPlant), from its .sim.json; () when the
    bag is no twin run or its scene has none."""
    from lidarbench.pipeline.twin.dynamic import plants_of_run

    config = bag_path.parent / f"{bag_path.name.removesuffix('.bag')}.sim.json"
    return plants_of_run(json.loads(config.read_text())) if config.exists() else ()


def still_interval_coverage(truth: list[tuple[float, float]], found: list[StillPeriod],
                            min_length_s: float = 2.0, needed: float = 0.9) -> dict[str, Any]:
    """Per true interval of at least `min_length_s`: the share of it covered by detected periods."""
    rows = []
    for a, b in truth:
        if b - a < min_length_s:
            continue
        covered = sum(max(0.0, min(b, p.stop) - max(a, p.start)) for p in found)
        rows.append({"start": a, "stop": b, "coverage": covered / (b - a), "found": covered / (b - a) >= needed})
    return {"intervals": rows, "found": sum(r["found"] for r in rows), "of": len(rows)}


def _first_per_cell(points: np.ndarray, cell: float) -> np.ndarray:
    """The first point of each occupied cell of edge `cell` (deterministic; exact positions, no averaging)."""
    return points[_first_per_cell_mask(points, cell)]


def _first_per_cell_mask(points: np.ndarray, cell: float) -> np.ndarray:
    import pandas as pd

    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    cells = np.floor(points / cell).astype(np.int64)
    low = cells.min(axis=0)
    span = cells.max(axis=0) - low + 1
    keys = ((cells[:, 0] - low[0]) * span[1] + (cells[:, 1] - low[1])) * span[2] + (cells[:, 2] - low[2])
    return ~pd.Series(keys).duplicated().to_numpy()


def _clock_offsets(bag_path: Path) -> dict[str, float]:
    """Per lidar key the twin's clock offset (s, realistic preset): bag stamp = true time + offset."""
    config = bag_path.parent / f"{bag_path.name.removesuffix('.bag')}.sim.json"
    if not config.exists():
        return {}
    realism = json.loads(config.read_text())["derived"].get("realism", {})
    return {k: float(v) for k, v in realism.get("clock_offset_s", {}).items()}


def _truth_poses(truth: Any, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (N, 3, 3), positions (N, 3)) of base_link at `times`, interpolated (slerp, linear)."""
    from scipy.spatial.transform import Rotation, Slerp

    t = np.clip(times, truth.stamps[0], truth.stamps[-1])
    rot = Slerp(truth.stamps, Rotation.from_quat(truth.quaternions))(t).as_matrix()
    pos = np.stack([np.interp(t, truth.stamps, truth.positions[:, k]) for k in range(3)], axis=1)
    return rot, pos


def _returns_in_world(bag_path: Path, sensors: list[str], truth: Any,
                      cell: float) -> Iterator[tuple[np.ndarray, int]]:  # fmt: skip
    """Per lidar frame its returns at their exact-truth positions (truth pose at each point's own time, clock
    offset removed, the twin's extrinsics), thinned to one per `cell` to bound memory, and how many it had."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.mapping.odometry import frame_xyz
    from lidarbench.pipeline.mapping.sources import bag_extrinsics

    offsets = _clock_offsets(bag_path)
    with open_bag(bag_path) as bag:
        manifest = bag.manifest
        extrinsics = bag_extrinsics(bag_path, manifest, None)
        for sensor in sensors:
            ext = extrinsics.matrix(manifest, manifest.sensor(sensor).name)
            offset = offsets.get(manifest.sensor(sensor).key, 0.0)
            for frame in bag.frames([sensor]):
                xyz, times = frame_xyz(frame.points)
                if not len(xyz):
                    continue
                base = xyz @ ext[:3, :3].T + ext[:3, 3]
                # per point its own time, rounded to 0.1 ms (a Livox stamps every point, an Ouster every column)
                t, inverse = np.unique(np.round((float(frame.stamp) - offset + times) * 1e4), return_inverse=True)
                rot, pos = _truth_poses(truth, t * 1e-4)
                yield _first_per_cell(np.einsum("nij,nj->ni", rot[inverse], base) + pos[inverse], cell), len(xyz)


def observed_surface(bag_path: Path, mesh_path: Path, truth: Any, sensors: list[str],
                     config: CompletenessConfig | None = None, plants: tuple[Any, ...] = ()) -> ObservedSurface:
    """The part of the true surface the lidars observed: every return of `sensors` in the bag carried to the
    world by the exact truth (trajectory, extrinsics, clock offsets); those within `on_surface_m` of the scene
    mesh replaced by the mesh point nearest to them, which removes the range noise; of the others, those within
    `on_surface_m` of a swaying plant (`plants`, at its nearest pose within its sway range: the true surface the
    map is scored against) put on that plant; people and glass ghosts left out. One point kept per
    `sample_cell_m` cell. A return inside a plant's swept volume is its own sample (the nearest pose passes
    through it), so plant samples keep their range noise."""
    import open3d as o3d
    from lidarbench.pipeline.twin.dynamic import nearest_on_plants

    config = config or CompletenessConfig()
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    chunks, flags, returns, on_surface, on_plants = [], [], 0, 0, 0
    batch: list[np.ndarray] = []

    def flush() -> None:
        nonlocal returns, on_surface, on_plants
        pts = np.concatenate(batch)
        batch.clear()
        returns += counted[0]
        counted[0] = 0
        # consecutive frames hit the same cells: one representative per raw cell is put on the mesh (the
        # closest-point query was 17 of 26 s on a 10 s indoor twin)
        pts = _first_per_cell(pts, config.sample_cell_m)
        hit = scene.compute_closest_points(o3d.core.Tensor(pts.astype(np.float32)))["points"].numpy()
        near = np.linalg.norm(hit - pts, axis=1) <= config.on_surface_m
        on_surface += int(near.sum())
        hit = hit[near].astype(np.float64)
        if plants:
            _, on_plant, index = nearest_on_plants(pts[~near], plants, np.full(int((~near).sum()), config.on_surface_m))
            on_plant = on_plant[index >= 0]
            on_plants += len(on_plant)
            hit = np.concatenate([hit, on_plant])
        flag = np.arange(len(hit)) >= int(near.sum())
        keep = _first_per_cell_mask(hit, config.sample_cell_m)
        chunks.append(hit[keep])
        flags.append(flag[keep])

    counted = [0]  # returns read since the last flush
    for pts, read in _returns_in_world(bag_path, sensors, truth, config.sample_cell_m):
        batch.append(pts)
        counted[0] += read
        if sum(len(b) for b in batch) > 4_000_000:
            flush()
    if batch:
        flush()
    samples = np.concatenate(chunks) if chunks else np.empty((0, 3))
    plant = np.concatenate(flags) if flags else np.zeros(0, dtype=bool)
    keep = _first_per_cell_mask(samples, config.sample_cell_m)
    samples, plant = samples[keep], plant[keep]
    if len(samples) > config.max_samples:
        keep = np.sort(np.random.default_rng(config.seed).choice(len(samples), config.max_samples, replace=False))
        samples, plant = samples[keep], plant[keep]
    return ObservedSurface(samples, returns, on_surface, plant if plants else None, on_plants)


def completeness_by_range(mapped: np.ndarray, from_path: np.ndarray, edges: tuple[float, ...]) -> list[dict[str, Any]]:
    """Per band of the samples' distance from the path (`edges` m, the last band open): its share of the samples,
    its completeness, and the completeness of all samples nearer than its far edge."""
    bounds = (0.0, *edges, float("inf"))
    out = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        band, within = (from_path >= lo) & (from_path < hi), from_path < hi
        out.append({"from_m": lo, "to_m": hi if np.isfinite(hi) else None, "share": float(band.mean()),
                    "completeness": float(mapped[band].mean()) if band.any() else None,
                    "completeness_within": float(mapped[within].mean()) if within.any() else None})  # fmt: skip
    return out


def map_completeness(points_world: np.ndarray, observed: ObservedSurface, truth_positions: np.ndarray,
                     config: CompletenessConfig | None = None) -> dict[str, Any]:
    """Share of the observed true surface (`observed_surface`) that has a map point within `within_m`, overall
    and for the samples within `near_m` of the path."""
    from scipy.spatial import cKDTree

    config = config or CompletenessConfig()
    samples = observed.samples
    truth = "the mesh" if observed.on_plant is None else "the mesh or of a swaying plant in its sway range"
    out: dict[str, Any] = {
        "definition": "share of the true-surface points hit by the lidars' returns (exact-truth positions, within "
        f"{config.on_surface_m} m of {truth}, one per {config.sample_cell_m} m cell) with a map point within "
        f"{config.within_m} m",
        "observed_samples": int(len(samples)), "returns": observed.returns, "returns_on_surface": observed.on_surface,
        "within_m": config.within_m, "completeness": 0.0, "near_m": config.near_m, "completeness_near": 0.0,
    }  # fmt: skip
    if observed.on_plant is not None:
        out["returns_on_plants"] = observed.on_plants
    if not len(samples) or not len(points_world):
        return out
    d, _ = cKDTree(points_world).query(samples, k=1, distance_upper_bound=config.within_m, workers=-1)
    mapped = np.isfinite(d)
    from_path = cKDTree(truth_positions).query(samples, k=1, workers=-1)[0]
    near = from_path <= config.near_m
    out["completeness"] = float(mapped.mean())
    out["completeness_near"] = float(mapped[near].mean()) if near.any() else 0.0
    out["by_range"] = completeness_by_range(mapped, from_path, config.range_bands_m)
    if observed.on_plant is not None:  # the split, so the plants neither hide nor carry the static figure
        plant = observed.on_plant
        out["plant_samples_share"] = float(plant.mean())
        out["completeness_static"] = float(mapped[~plant].mean()) if (~plant).any() else 0.0
        out["completeness_plants"] = float(mapped[plant].mean()) if plant.any() else 0.0
    return out
