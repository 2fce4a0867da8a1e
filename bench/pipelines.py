"""Table IV of this machine: every registered pipeline on a 20 s corridor twin run of the OS0-128 at 1024x10.

Prints per pipeline: APE mean/std (SE(3), base_link, against the twin's truth), scans per second of processing,
realtime factor, CPU % (mean, 100 = one core) and peak RSS of the pipeline's process, and the frames/s ratio
against the reference run (the kiss-icp Python package, the odometry the mapping pipeline already uses).
The twin is simulated once into $BENCH_DIR (default var/bench/pipelines) and reused.

    nice -n 10 .venv/bin/python bench/pipelines.py [--duration 20] [--pipelines kiss-icp,dlio]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

REFERENCE = "kiss-icp-py"


def twin(out: Path, duration: float) -> Path:
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, cached, simulate

    config = SimConfig(scene=SceneConfig("corridor", seed=1), duration_s=duration, seed=1, sensors=("OS0",),
                       resolution="1024x10", ouster_images=False)
    found = cached(config, out)
    return found.bag if found else simulate(config, out, overwrite=True).bag


def main() -> None:
    from lidarbench.pipeline.baselines import RunRequest, load_registry, run_baseline

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--pipelines", default="", help="comma-separated (default: every registered one)")
    args = parser.parse_args()
    root = Path(os.environ.get("BENCH_DIR", "var/bench/pipelines"))
    bag = twin(root / "twin", args.duration)
    names = [n for n in args.pipelines.split(",") if n] or load_registry().names()
    rows = []
    for name in names:
        result = run_baseline(RunRequest(name, bag, "OS0", root / f"{name}.tum", timeout_s=1800))
        s = result.summary
        ape = s.get("ape") or {}
        rows.append({"pipeline": name, "version": s["version"], "status": result.status, "error": result.error,
                     "ape_mean_cm": None if ape.get("mean") is None else 100 * ape["mean"],
                     "ape_std_cm": None if ape.get("std") is None else 100 * ape["std"],
                     "frames_per_s": s.get("frames_per_s"), "realtime_factor": s.get("realtime_factor"),
                     "cpu_percent": s.get("cpu_percent"), "rss_peak_mb": s.get("rss_peak_mb"),
                     "pipeline_s": s.get("pipeline_s"), "wall_s": s.get("wall_s")})
        print(json.dumps(rows[-1]), flush=True)
    ref = next((r["frames_per_s"] for r in rows if r["pipeline"] == REFERENCE and r["frames_per_s"]), None)
    plat = s["platform"]
    print(f"\nOS0-128 1024x10, {args.duration:g} s corridor twin; {plat['cpu']}, {plat['logical_cores']} cores, "
          f"{plat['ram_gb']} GB, {plat['os']}")
    print(f"{'pipeline':12s} {'APE mean':>9s} {'std':>6s} {'scans/s':>8s} {'x RT':>6s} {'CPU %':>6s} {'RSS MB':>7s} "
          f"{'vs ' + REFERENCE:>16s}")
    for r in rows:
        def f(v, d=1):
            return "n/a" if v is None else f"{v:.{d}f}"
        ratio = f(r["frames_per_s"] / ref, 2) if ref and r["frames_per_s"] else "n/a"
        line = (f"{r['pipeline']:12s} {f(r['ape_mean_cm']):>7s}cm {f(r['ape_std_cm']):>6s} {f(r['frames_per_s']):>8s} "
                f"{f(r['realtime_factor'], 2):>6s} {f(r['cpu_percent']):>6s} {f(r['rss_peak_mb'], 0):>7s} {ratio:>16s}")
        print(line + ("" if r["status"] == "succeeded" else f"  {r['status']}: {str(r['error'])[:120]}"))


if __name__ == "__main__":
    main()
