"""The ground-truth pipeline on twin runs the tests never see: every scene x several seeds, each simulated
(OS0 + Avia, 1024x10, the realistic preset when the simulator has it) and run through `lidarbench
groundtruth`. Prints per run and as medians / worst: trajectory and rotation RMSE against the twin's exact
truth, map mean and p95 distance to the true surface (the forest's swaying plants included; beside it the
static-mesh-only mean of the points not on a plant and the share on plants), map completeness, still intervals
found, NDT poor-match share, stage times and the wall time as a multiple of the recording's duration, with the
issue's targets beside them.

    .venv/bin/python bench/groundtruth.py [--scenes indoor_lab,corridor] [--seeds 101,102,103]
        [--duration 25] [--resolution 1024x10] [--realism real] [--out bench/out/groundtruth] [--dense] [--config FILE]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SCENES = ("indoor_lab", "corridor", "hall", "forest", "road")
TARGETS = {"trajectory_mm": 10.0, "rotation_deg": 0.2, "map_mean_mm": 10.0, "completeness": 0.9,
           "poor_share": 0.01, "x_duration": 3.0}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "lidarbench", *args]


def _simulate(scene: str, seed: int, args: argparse.Namespace) -> Path:
    out = args.out / f"{scene}_{seed}"
    cmd = _cli("simulate", "--scene", scene, "--seed", str(seed), "--duration", str(args.duration),
               "--sensors", "OS0,Avia", "--resolution", args.resolution, "--no-images", "--out", str(out), "--reuse")
    if args.realism:
        cmd += ["--realism", args.realism]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return next(p for p in out.iterdir() if p.suffix == ".bag")


def _run(scene: str, seed: int, args: argparse.Namespace) -> dict[str, object]:
    bag = _simulate(scene, seed, args)
    gt_dir = args.out / f"{scene}_{seed}_gt"
    flags = [] if args.dense is None else ["--dense" if args.dense else "--no-dense"]
    if args.config:
        flags += ["--config", str(args.config)]
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(_cli("groundtruth", str(bag), "--out", str(gt_dir), "--json", *flags), capture_output=True,
                          text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU seconds of the run: on a machine other work loads, wall time says more about the others than about us
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    if proc.returncode != 0:
        return {"run": f"{scene}/{seed}", "error": proc.stderr.strip().splitlines()[-1:]}
    report = json.loads((gt_dir / "report.json").read_text())
    truth = report["truth"]
    still = truth.get("still_intervals", {"found": 0, "of": 0})
    return {
        "run": f"{scene}/{seed}",
        "trajectory_mm": 1000 * truth["translation_rmse_m"],
        "rotation_deg": truth["rotation_rmse_deg"],
        # against the true surface (static mesh + the forest's swaying plants, each at its nearest pose in its sway
        # range); beside it the points nearest the static mesh against the mesh alone, and the share on plants
        "map_mean_mm": 1000 * truth["map_surface"]["mean_m"],
        "map_p95_mm": 1000 * truth["map_surface"]["p95_m"],
        "map_static_mm": 1000 * truth["map_surface"].get("static_only", truth["map_surface"])["mean_m"],
        "on_plants": truth["map_surface"].get("on_plants_share", 0.0),
        "completeness": truth["map_completeness"]["completeness"],
        # beside the target figure: the samples within 40 m of the path, where 2 cm is not below what the poses'
        # rotation error alone moves a point (report: completeness per range band)
        "completeness_40m": _within(truth["map_completeness"], 40.0),
        "beyond_40m": 1.0 - _share_within(truth["map_completeness"], 40.0),
        "still": f"{still['found']}/{still['of']}",
        "still_ok": still["found"] == still["of"],
        "poor_share": report["ndt_poor_matches"] / max(report["poses"], 1),
        # the report's twin-only scoring (every return read again for the completeness figure) is evaluation
        "x_duration": (wall - truth.get("twin_checks_s", 0.0)) / args.duration,
        "twin_checks_s": round(truth.get("twin_checks_s", 0.0), 1),
        "x_duration_cpu": cpu / args.duration,  # all of the process, the twin-only scoring included
        "stages_s": {k: round(v, 1) for k, v in report["timings_s"].items()},
        "stages_cpu_s": {k: round(v, 1) for k, v in report.get("cpu_s", {}).items()},
        # imports, reading the bag's header and the report without the twin-only scoring (not in the stages above)
        "other_s": round(wall - truth.get("twin_checks_s", 0.0) - report["timings_s"].get("build-map", 0.0) - sum(
            v for k, v in report["timings_s"].items() if k in ("ndt", "refine", "dense map")), 1),
    }


def _band_to(completeness: dict[str, Any], far_m: float) -> dict[str, Any] | None:
    return next((b for b in completeness.get("by_range", []) if b["to_m"] == far_m), None)


def _within(completeness: dict[str, Any], far_m: float) -> float:
    band = _band_to(completeness, far_m)
    return float("nan") if band is None or band["completeness_within"] is None else band["completeness_within"]


def _share_within(completeness: dict[str, Any], far_m: float) -> float:
    bands = completeness.get("by_range", [])
    return sum(b["share"] for b in bands if b["to_m"] is not None and b["to_m"] <= far_m) if bands else float("nan")


def _table(rows: list[dict[str, object]]) -> None:
    cols = ("trajectory_mm", "rotation_deg", "map_mean_mm", "map_p95_mm", "map_static_mm", "on_plants",
            "completeness", "completeness_40m", "beyond_40m", "poor_share", "x_duration", "x_duration_cpu")
    print("| run | " + " | ".join(cols) + " | still | stages (s) |")
    print("|---" * (len(cols) + 3) + "|")
    for r in rows:
        if "error" in r:
            print(f"| {r['run']} | failed: {r['error']} |")
            continue
        values = " | ".join(f"{r[c]:.3g}" for c in cols)
        print(f"| {r['run']} | {values} | {r['still']} | wall {r['stages_s']}, other {r['other_s']}; "
              f"CPU {r['stages_cpu_s']} |")
    good = [r for r in rows if "error" not in r]
    if not good:
        return
    worst = {c: (min if c.startswith("completeness") else max)(float(r[c]) for r in good) for c in cols}  # type: ignore[arg-type]
    median = {c: statistics.median(float(r[c]) for r in good) for c in cols}  # type: ignore[arg-type]
    print("| median | " + " | ".join(f"{median[c]:.3g}" for c in cols) + " | | |")
    print("| worst | " + " | ".join(f"{worst[c]:.3g}" for c in cols) + " | | |")
    for c, target in TARGETS.items():
        ok = worst[c] >= target if c == "completeness" else worst[c] <= target
        print(f"target {c} {'>=' if c == 'completeness' else '<='} {target}: worst {worst[c]:.3g} "
              f"{'met' if ok else 'MISSED'}")
    print(f"every still interval found: {all(r['still_ok'] for r in good)}; failed runs: {len(rows) - len(good)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--seeds", default="101,102,103")
    parser.add_argument("--duration", type=float, default=25.0)
    parser.add_argument("--resolution", default="1024x10")
    parser.add_argument("--realism", default="real", help="twin preset ('' for a simulator without presets)")
    parser.add_argument("--out", type=Path, default=Path("bench/out/groundtruth"))
    parser.add_argument("--dense", action=argparse.BooleanOptionalAction, default=None,
                        help="pass --dense / --no-dense to lidarbench groundtruth (default: its own default)")
    parser.add_argument("--config", type=Path, help="a GroundTruthConfig file passed to every run (compare settings "
                        "on the same bags: the twins are reused)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene in args.scenes.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            rows.append(_run(scene, seed, args))
            print(json.dumps(rows[-1]), flush=True)
    _table(rows)


if __name__ == "__main__":
    main()
