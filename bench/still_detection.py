"""Still detection alone (no submaps, merge, fill or NDT) on many twin runs against the twin's own still intervals.

Per run (scene x seed x preset, OS0 + Avia): the twin is simulated (reused when its files are there), the OS0
odometry run once and cached beside the bag (the veto's input, keyed by the odometry settings), then
`detect_still` with the current settings. Printed per run: true still intervals of >= 2 s found at >= 90 % of
their length, each one's coverage, false-still seconds (detected still while the truth moves) and how far the
platform really moved within a detected period (what blurs an Avia submap); then the totals.

    .venv/bin/python bench/still_detection.py [--scenes indoor_lab,corridor,hall,forest,road] [--seeds 301-306]
        [--presets ideal,real] [--duration 15] [--resolution 1024x10] [--imu-only] [--config still.json]
        [--odometry deskew=true,convergence=1e-4] [--out bench/out/still_detection]

`--odometry` overrides odometry settings to stress the veto: `deskew=true,convergence=1e-4` is the ground truth's
odometry before 2026-12-15, which oscillated by up to +-1 m about a standing cart on the realistic twins.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lidarbench.pipeline.bags.frames import ImuSeries
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.mapping.config import MapConfig, StillConfig
from lidarbench.pipeline.mapping.odometry import Odometry, run_odometry
from lidarbench.pipeline.mapping.sources import bag_extrinsics, read_imu
from lidarbench.pipeline.mapping.still import StillPeriod, detect_still
from lidarbench.pipeline.mapping.twin_checks import sim_still_intervals, still_interval_coverage
from lidarbench.pipeline.twin.config import SCENES, SceneConfig, SimConfig
from lidarbench.pipeline.twin.simulate import cached, simulate

MIN_INTERVAL_S = 2.0  # the "every interval of 2 s or more, at >= 90 % of its length"
NEEDED = 0.9


@dataclass(frozen=True)
class RunScore:
    run: str
    found: int
    of: int
    coverage: list[float]
    false_still_s: float
    moved_mm: float  # largest true displacement of base_link within any detected period
    periods: int


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _twin(scene: str, seed: int, preset: str, args: argparse.Namespace, map_config: MapConfig) -> Path:
    """The run's bag path; once scored, only the IMU, odometry and truth files stay (a 15 s 1024x10 bag is ~1 GB,
    60 runs would fill the shared disk), so a run is simulated again only when they are missing."""
    config = SimConfig(scene=SceneConfig(name=scene, seed=seed), seed=seed, duration_s=args.duration,  # type: ignore[arg-type]
                       sensors=("OS0", "Avia"), resolution=args.resolution, ouster_images=False,
                       realism=preset)  # type: ignore[arg-type]
    out = args.out / f"{scene}_{seed}_{preset}_{args.resolution}_{args.duration:g}s"
    kept = sorted(out.glob("*.sim.json"))
    if kept and (out / "imu.npz").exists() and (args.imu_only or _odometry_path(out, map_config).exists()):
        return out / kept[0].name.replace(".sim.json", ".bag")
    return (cached(config, out) or simulate(config, out)).bag


def _odometry_path(run_dir: Path, config: MapConfig) -> Path:
    key = hashlib.sha1(json.dumps(config.odometry.__dict__, sort_keys=True, default=str).encode()).hexdigest()[:10]
    return run_dir / f"odometry_{key}.npz"


def _odometry(bag: Path, config: MapConfig) -> Odometry:
    """The OS0 odometry of the bag, computed once per odometry setting (it is the slow part, and not ours)."""
    path = _odometry_path(bag.parent, config)
    if path.exists():
        data = np.load(path)
        return Odometry(data["stamps"], data["poses"])
    with open_bag(bag) as b:
        manifest = b.manifest
        spin = manifest.sensor(config.spinning).name
        ext = bag_extrinsics(bag, manifest, None).matrix(manifest, spin)
        odometry = run_odometry(b.frames([spin]), ext, config.odometry, None, total=b.count(spin))
    np.savez(path, stamps=odometry.stamps, poses=odometry.poses)
    return odometry


def _truth_positions(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    table = np.loadtxt(bag.parent / f"{bag.name.removesuffix('.bag')}.base_link.tum")
    return table[:, 0], table[:, 1:4]


def _moved(periods: list[StillPeriod], stamps: np.ndarray, positions: np.ndarray) -> float:
    worst = 0.0
    for p in periods:
        inside = positions[(stamps >= p.start) & (stamps <= p.stop)]
        if len(inside):
            worst = max(worst, float(np.linalg.norm(inside - inside[0], axis=1).max()))
    return worst


def _false_still(periods: list[StillPeriod], truth: list[tuple[float, float]]) -> float:
    total = 0.0
    for p in periods:
        inside = sum(max(0.0, min(b, p.stop) - max(a, p.start)) for a, b in truth)
        total += p.duration - inside
    return total


def _imu(bag: Path, config: MapConfig) -> ImuSeries:
    path = bag.parent / "imu.npz"
    if path.exists():
        data = np.load(path)
        return ImuSeries(data["stamps"], data["angular_velocity"], data["linear_acceleration"])
    with open_bag(bag) as b:
        imu = read_imu(b, config.imu)
    np.savez(path, stamps=imu.stamps, angular_velocity=imu.angular_velocity,
             linear_acceleration=imu.linear_acceleration)
    return imu


def score(run: str, bag: Path, still: StillConfig, map_config: MapConfig, imu_only: bool) -> RunScore:
    imu = _imu(bag, map_config)
    odometry = None if imu_only else _odometry(bag, map_config)
    periods = detect_still(imu, odometry, still)
    truth = sim_still_intervals(bag) or []
    cover = still_interval_coverage(truth, periods, MIN_INTERVAL_S, NEEDED)
    stamps, positions = _truth_positions(bag)
    return RunScore(run, cover["found"], cover["of"], [r["coverage"] for r in cover["intervals"]],
                    _false_still(periods, truth), 1000 * _moved(periods, stamps, positions), len(periods))


def _print(rows: list[RunScore]) -> None:
    print("| run | found / of | coverage | false-still s | moved within a period mm | periods |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        cov = ", ".join(f"{c:.0%}" for c in r.coverage) or "-"
        print(f"| {r.run} | {r.found}/{r.of} | {cov} | {r.false_still_s:.2f} | {r.moved_mm:.1f} | {r.periods} |")
    for preset in sorted({r.run.rsplit("/", 1)[1] for r in rows}):
        sel = [r for r in rows if r.run.endswith("/" + preset)]
        found, of = sum(r.found for r in sel), sum(r.of for r in sel)
        covs = [c for r in sel for c in r.coverage]
        print(f"{preset}: {found}/{of} intervals found, runs with all found {sum(r.found == r.of for r in sel)}/"
              f"{len(sel)}, worst coverage {min(covs, default=float('nan')):.0%}, false-still "
              f"{sum(r.false_still_s for r in sel):.2f} s in all (worst run {max(r.false_still_s for r in sel):.2f} s)"
              f", worst motion within a period {max(r.moved_mm for r in sel):.1f} mm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--seeds", default="301-306", help="comma list, ranges allowed (301-306)")
    parser.add_argument("--presets", default="ideal,real")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--resolution", default="1024x10")
    parser.add_argument("--imu-only", action="store_true", help="no odometry veto (no OS0 odometry needed)")
    parser.add_argument("--config", type=Path, help="JSON of StillConfig settings to use instead of the defaults")
    parser.add_argument("--odometry", default="", help="odometry overrides, KEY=VALUE,... (values as JSON)")
    parser.add_argument("--keep-bags", action="store_true", help="keep each run's bag and mesh (~1 GB per run)")
    parser.add_argument("--out", type=Path, default=Path("bench/out/still_detection"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    overrides = dict(kv.split("=", 1) for kv in args.odometry.split(",") if kv)
    map_config = MapConfig.from_dict({"odometry": {k: json.loads(v) for k, v in overrides.items()}})
    print(f"odometry settings: {map_config.odometry}")
    still = map_config.still
    if args.config:
        still = MapConfig.from_dict({"still": json.loads(args.config.read_text())}).still
    print(f"still settings: {still}", flush=True)
    rows: list[RunScore] = []
    for preset in args.presets.split(","):
        for scene in args.scenes.split(","):
            for seed in _seeds(args.seeds):
                start = time.perf_counter()
                bag = _twin(scene, seed, preset, args, map_config)
                rows.append(score(f"{scene}/{seed}/{preset}", bag, still, map_config, args.imu_only))
                if not args.keep_bags:
                    for big in (bag, *bag.parent.glob("*.scene.ply")):
                        big.unlink(missing_ok=True)
                print(json.dumps(rows[-1].__dict__), f"({time.perf_counter() - start:.0f} s)", flush=True)
    _print(rows)


if __name__ == "__main__":
    main()
