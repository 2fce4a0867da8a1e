"""Checks of a generated ground truth that only a digital twin allows, from what `lidarbench simulate` wrote
beside its bag: still intervals found against the twin's own, and how much of the visible true surface the
map covers (the map-to-surface distance scores closeness only, a map of one wall would score perfectly)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.mapping.still import StillPeriod


@dataclass(frozen=True)
class CompletenessConfig:
    within_m: float = 0.02  # a true-surface sample counts as mapped when a map point is this close
    sample_spacing_m: float = 0.05  # about one surface sample per spacing^2
    max_samples: int = 400_000
    sensor_range_m: float = 40.0  # samples farther from every viewpoint are not "visible"
    viewpoint_step_s: float = 0.5  # viewpoints along the true trajectory
    sensor_height_m: float = 0.0  # base_link is the OS0 frame turned, so its origin is at the lidar
    seed: int = 0


def sim_still_intervals(bag_path: Path) -> list[tuple[float, float]] | None:
    """The twin's still intervals as absolute stamps (s), or None for a bag that is not a twin run."""
    config = bag_path.parent / f"{bag_path.name.removesuffix('.bag')}.sim.json"
    if not config.exists():
        return None
    derived = json.loads(config.read_text())["derived"]
    t0 = float(derived["start_time"])
    return [(t0 + a, t0 + b) for a, b in derived["still_intervals_s"]]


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


def _sample_surface(vertices: np.ndarray, triangles: np.ndarray, config: CompletenessConfig) -> np.ndarray:
    """Area-uniform surface samples, seeded so the figure is reproducible."""
    corners = vertices[triangles]
    areas = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    count = int(min(config.max_samples, max(1000, areas.sum() / config.sample_spacing_m**2)))
    rng = np.random.default_rng(config.seed)
    which = rng.choice(len(triangles), size=count, p=areas / areas.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    c = corners[which]
    return c[:, 0] + u[:, None] * (c[:, 1] - c[:, 0]) + v[:, None] * (c[:, 2] - c[:, 0])


def _visible(scene: Any, samples: np.ndarray, viewpoints: np.ndarray, config: CompletenessConfig) -> np.ndarray:
    """A sample is visible when the ray from its nearest viewpoint (within range) reaches it unobstructed."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    dist, nearest = cKDTree(viewpoints).query(samples, k=1)
    origin = viewpoints[nearest]
    direction = (samples - origin) / np.maximum(dist, 1e-9)[:, None]
    rays = np.concatenate([origin, direction], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return (dist <= config.sensor_range_m) & (hit >= dist - 0.01)


def map_completeness(points_world: np.ndarray, mesh_path: Path, truth_positions: np.ndarray,
                     truth_stamps: np.ndarray, config: CompletenessConfig | None = None) -> dict[str, float]:
    """Share of the true surface visible from the trajectory that has a map point within `within_m`."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    config = config or CompletenessConfig()
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    step = max(1, int(round(config.viewpoint_step_s / max(float(np.median(np.diff(truth_stamps))), 1e-6))))
    viewpoints = truth_positions[::step] + np.array([0.0, 0.0, config.sensor_height_m])
    samples = _sample_surface(vertices, triangles, config)
    visible = samples[_visible(scene, samples, viewpoints, config)]
    if not len(visible) or not len(points_world):
        return {"visible_samples": int(len(visible)), "completeness": 0.0, "within_m": config.within_m}
    d, _ = cKDTree(points_world).query(visible, k=1, distance_upper_bound=config.within_m)
    return {"visible_samples": int(len(visible)), "completeness": float(np.mean(np.isfinite(d))),
            "within_m": config.within_m}
