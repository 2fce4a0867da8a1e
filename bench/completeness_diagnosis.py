"""Where a ground-truth map's missing completeness is: the twin's observed true surface (as
pipeline.mapping.twin_checks counts it) split by sensor, moving vs still and distance from the path, and the share
of each part that candidate maps cover.

    .venv/bin/python bench/completeness_diagnosis.py BAG GT_DIR [NAME=MAP.pcd ...]

GT_DIR is a `lidarbench groundtruth` output (its report.json gives the map -> world transform and map/map.pcd the
prior map); each NAME=MAP.pcd adds a candidate map in the same (map) frame. The labelled samples are cached beside
the bag (BAG.samples.npz).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

RANGES = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0), (20.0, 1e9))


def _first_per_cell(points: np.ndarray, cell: float) -> np.ndarray:
    import pandas as pd

    keys = np.floor(points / cell).astype(np.int64)
    keys = (keys[:, 0] * 1_000_003 + keys[:, 1]) * 1_000_033 + keys[:, 2]
    return ~pd.Series(keys).duplicated().to_numpy()


def labelled_samples(bag_path: Path) -> dict[str, np.ndarray]:
    """Observed samples (on the mesh, one per 2 cm cell and label) with sensor, still and path distance."""
    import open3d as o3d
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.mapping.odometry import frame_xyz
    from lidarbench.pipeline.mapping.sources import bag_extrinsics
    from lidarbench.pipeline.mapping.twin_checks import sim_still_intervals
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation, Slerp

    files = files_beside(bag_path)
    truth = read_trajectory(files["trajectory"], "tum").trajectory
    sim = json.loads(files["trajectory"].with_name(bag_path.name.removesuffix(".bag") + ".sim.json").read_text())
    offsets = {k: float(v) for k, v in sim["derived"].get("realism", {}).get("clock_offset_s", {}).items()}
    still = sim_still_intervals(bag_path) or []
    mesh = o3d.io.read_triangle_mesh(str(files["mesh"]))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    slerp = Slerp(truth.stamps, Rotation.from_quat(truth.quaternions))
    out: dict[str, list[np.ndarray]] = {"xyz": [], "sensor": [], "still": [], "range": []}
    with open_bag(bag_path) as bag:
        manifest = bag.manifest
        extrinsics = bag_extrinsics(bag_path, manifest, None)
        for code, sensor in enumerate(("OS0", "Avia")):
            ext = extrinsics.matrix(manifest, manifest.sensor(sensor).name)
            offset = offsets.get(manifest.sensor(sensor).key, 0.0)
            for frame in bag.frames([sensor]):
                xyz, times = frame_xyz(frame.points)
                t_true = float(frame.stamp) - offset
                base = xyz @ ext[:3, :3].T + ext[:3, 3]
                t, inverse = np.unique(np.round((t_true + times) * 1e4), return_inverse=True)
                tt = np.clip(t * 1e-4, truth.stamps[0], truth.stamps[-1])
                rot = slerp(tt).as_matrix()
                pos = np.stack([np.interp(tt, truth.stamps, truth.positions[:, k]) for k in range(3)], axis=1)
                world = np.einsum("nij,nj->ni", rot[inverse], base) + pos[inverse]
                keep = _first_per_cell(world, 0.02)
                world, rng = world[keep], np.linalg.norm(xyz[keep], axis=1)
                is_still = any(a <= t_true <= b for a, b in still)
                out["xyz"].append(world)
                out["sensor"].append(np.full(len(world), code, np.int8))
                out["still"].append(np.full(len(world), is_still, bool))
                out["range"].append(rng.astype(np.float32))
    data = {k: np.concatenate(v) for k, v in out.items()}
    hit = scene.compute_closest_points(o3d.core.Tensor(data["xyz"].astype(np.float32)))["points"].numpy()
    near = np.linalg.norm(hit - data["xyz"], axis=1) <= 0.06
    data = {k: v[near] for k, v in data.items()}
    data["xyz"] = hit[near].astype(np.float64)
    # one sample per 2 cm cell and label (sensor, still)
    label = data["sensor"].astype(np.int64) * 2 + data["still"]
    keys = np.floor(data["xyz"] / 0.02).astype(np.int64)
    keys = ((keys[:, 0] * 1_000_003 + keys[:, 1]) * 1_000_033 + keys[:, 2]) * 4 + label
    import pandas as pd

    keep = ~pd.Series(keys).duplicated().to_numpy()
    data = {k: v[keep] for k, v in data.items()}
    data["path"] = cKDTree(truth.positions).query(data["xyz"], k=1, workers=-1)[0]
    data["union"] = _first_per_cell(data["xyz"], 0.02)  # the samples the report counts (before its 400k cap)
    return data


def covered(points_world: np.ndarray, samples: np.ndarray, within: float = 0.02) -> np.ndarray:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points_world).query(samples, k=1, distance_upper_bound=within, workers=-1)
    return np.isfinite(d)


def table(data: dict[str, np.ndarray], maps: dict[str, np.ndarray], mesh: Path) -> None:
    from lidarbench.pipeline.mapping.report import map_surface_error

    groups: dict[str, np.ndarray] = {"all (report's union)": data["union"]}
    for code, sensor in enumerate(("OS0", "Avia")):
        for still in (True, False):
            groups[f"{sensor} {'still' if still else 'moving'}"] = (data["sensor"] == code) & (data["still"] == still)
    for a, b in RANGES:
        groups[f"union, {a:.0f}-{b:.0f} m from path"] = data["union"] & (data["path"] >= a) & (data["path"] < b)
    print("| group | samples | " + " | ".join(maps) + " |")
    print("|---|---|" + "---|" * len(maps))
    cover = {name: covered(pts, data["xyz"]) for name, pts in maps.items()}
    for g, mask in groups.items():
        cells = " | ".join(f"{cover[m][mask].mean():.3f}" for m in maps)
        print(f"| {g} | {int(mask.sum())} | {cells} |")
    errors = [map_surface_error(pts, np.eye(4), mesh) for pts in maps.values()]
    means = " | ".join(f"{1e3 * e['mean_m']:.2f} / {1e3 * e['p95_m']:.1f}" for e in errors)
    print(f"| map mean / p95 mm | | {means} |")
    print("| map points | | " + " | ".join(str(e["points"]) for e in errors) + " |")


def main() -> int:
    from lidarbench.pipeline.pointcloud import read_points

    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    bag, gt = Path(sys.argv[1]), Path(sys.argv[2])
    cache = bag.with_suffix(".samples.npz")
    if cache.exists():
        data = dict(np.load(cache))
    else:
        data = labelled_samples(bag)
        np.savez(cache, **data)
    to_world = np.array(json.loads((gt / "report.json").read_text())["truth"]["map_to_world"])
    maps = {"prior": gt / "map" / "map.pcd"}
    maps.update({a.split("=", 1)[0]: Path(a.split("=", 1)[1]) for a in sys.argv[3:]})
    world = {}
    for name, path in maps.items():
        pts = np.asarray(read_points(path))[:, :3].astype(np.float64)
        world[name] = pts @ to_world[:3, :3].T + to_world[:3, 3]
    from lidarbench.pipeline.twin.config import files_beside

    table(data, world, files_beside(bag)["mesh"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
