"""`lidarbench ape` against evo 1.38.1's evo_ape: the same job, timed side by side.

Cases
  * indoor06: data/tiers/ground_truth/GT_indoor06.csv (14,872 poses, 8,445 repeated stamps) against
    a 7,436-pose estimate made from every other pose (2 cm position noise, 2 ms stamp jitter), TUM.
  * synthetic 1M: a 1,000,000-pose 100 Hz random drive and a noisy copy, TUM.
Measurements (medians of --runs runs, ours and evo interleaved so both see the same machine load)
  * whole process: `lidarbench ape REF EST --json` vs `evo_ape tum REF EST -a` (start-up, imports,
    reading, association, SE(3) Umeyama alignment, APE translation, output), and each process's peak
    resident memory (os.wait4). Both run with the same interpreter, after one untimed warm-up run
    each, with bytecode caching on (PYTHONDONTWRITEBYTECODE removed, as on a normal install: pip
    compiles evo's modules, and without caching our editable checkout would recompile per run).
    Both get this script's environment; `lidarbench ape` itself then sets OPENBLAS_THREAD_TIMEOUT=4 for
    its own process (lidarbench/commands/ape.py: the same BLAS threads, without their start-up spin),
    pauses the garbage collector and freezes it before the exit (lidarbench/cli.py), as for any user;
  * in process: parse + score inside one Python process, imports done: read_trajectory x2 +
    evaluate_ape vs evo's file_interface.read_tum_trajectory_file x2 + sync.associate_trajectories +
    PoseTrajectory3D.align + metrics.APE.
It also checks that both report the same RMSE and matched count, and prints every ratio
(ours / evo). Goals (issue 11): whole process <= 0.2 on both pairs, peak memory <= evo's.

    .venv/bin/python bench/ape_vs_evo.py [--runs 7] [--big-runs 3] [--big-poses 1000000] [--skip-big]
                                         [--workdir /tmp/lidarbench-bench-ape]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
INDOOR06 = REPO / "data" / "tiers" / "ground_truth" / "GT_indoor06.csv"
GOAL_WHOLE = 0.2
GOAL_IN_PROCESS = 0.5
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


@dataclass
class Timing:
    case: str
    what: str
    ours: list[float]
    evo: list[float]
    goal: float = GOAL_WHOLE

    @property
    def ratio(self) -> float:
        return statistics.median(self.ours) / statistics.median(self.evo)


def _write_tum(path: Path, stamps: np.ndarray, positions: np.ndarray, quats: np.ndarray) -> None:
    np.savetxt(path, np.column_stack([stamps, positions, quats]), fmt="%.6f " + " ".join(["%.9f"] * 7))


def _noisy_copy(rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    out = rows.copy()
    out[:, 1:4] += rng.normal(0.0, 0.02, (len(rows), 3))
    out[:, 0] += np.clip(rng.normal(0.0, 0.002, len(rows)), -0.004, 0.004)
    out[:, 0] = np.maximum.accumulate(out[:, 0])
    return out


def prepare_indoor06(workdir: Path) -> tuple[Path, Path]:
    est = workdir / "indoor06_est7k.tum"
    if not est.exists():
        rows = np.loadtxt(INDOOR06)[::2]
        noisy = _noisy_copy(rows, np.random.default_rng(6))
        _write_tum(est, noisy[:, 0], noisy[:, 1:4], noisy[:, 4:8])
    return INDOOR06, est


def prepare_big(workdir: Path, n: int) -> tuple[Path, Path]:
    ref, est = workdir / f"synthetic{n}_ref.tum", workdir / f"synthetic{n}_est.tum"
    if ref.exists() and est.exists():
        return ref, est
    rng = np.random.default_rng(1)
    stamps = 1.7e9 + np.arange(n) * 0.01
    yaw = np.cumsum(rng.normal(0.0, 0.002, n))
    step = np.column_stack([np.cos(yaw), np.sin(yaw), rng.normal(0.0, 0.01, n)]) * 0.015
    quats = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)])
    rows = np.column_stack([stamps, np.cumsum(step, axis=0), quats])
    _write_tum(ref, rows[:, 0], rows[:, 1:4], rows[:, 4:8])
    noisy = _noisy_copy(rows, rng)
    _write_tum(est, noisy[:, 0], noisy[:, 1:4], noisy[:, 4:8])
    return ref, est


def _evo_ape_command() -> list[str]:
    """evo_ape beside this interpreter, on PATH, or its entry point run by this interpreter."""
    found = BIN / "evo_ape"
    if found.exists():
        return [str(found)]
    on_path = shutil.which("evo_ape")
    if on_path:
        return [on_path]
    return [sys.executable, "-c", "import sys; from evo.cli.entry_points import ape; sys.argv[0] = 'evo_ape'; ape()"]


def _timed(cmd: list[str]) -> tuple[float, subprocess.CompletedProcess[str]]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=ENV)
    return time.perf_counter() - t0, proc


_PEAK_HELPER = (
    "import os, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
    "print(os.wait4(p.pid, 0)[2].ru_maxrss)\n"
)


def _peak_kib(cmd: list[str]) -> int:
    """Peak resident memory (KiB) of one run of `cmd`, from the kernel's accounting of that child.

    A small helper process starts it: a child forked from this process would be charged this
    process's own resident pages (the generated 1M-pose arrays) until it execs."""
    out = subprocess.run([sys.executable, "-c", _PEAK_HELPER, *cmd], capture_output=True, text=True, cwd=REPO, env=ENV)
    return int(out.stdout.strip())


def whole_process(case: str, ref: Path, est: Path, runs: int) -> tuple[Timing, Timing]:
    ours_cmd = [str(BIN / "lidarbench"), "ape", str(ref), str(est), "--json"]
    evo_cmd = [*_evo_ape_command(), "tum", str(ref), str(est), "-a"]
    timing = Timing(case, "whole process", [], [])
    memory = Timing(case, "peak memory", [float(_peak_kib(ours_cmd))], [float(_peak_kib(evo_cmd))], 1.0)
    for _ in range(runs):
        t, ours = _timed(ours_cmd)
        timing.ours.append(t)
        t, evo = _timed(evo_cmd)
        timing.evo.append(t)
    if ours.returncode != 0:
        raise SystemExit(f"lidarbench ape failed ({ours.returncode}):\n{ours.stderr}")
    if evo.returncode != 0:
        print(f"  evo_ape failed on {case} (exit {evo.returncode}): {evo.stderr.strip()[-300:]}")
        return timing, memory
    ours_rmse = json.loads(ours.stdout)["rmse"]
    match = re.search(r"rmse\s+([0-9.eE+-]+)", evo.stdout)
    evo_rmse = float(match.group(1)) if match else float("nan")
    print(f"  {case}: RMSE lidarbench {ours_rmse:.6f} m, evo_ape {evo_rmse:.6f} m (evo prints 6 decimals); "
          f"peak memory lidarbench {memory.ours[0] / 1024:.0f} MiB, evo_ape {memory.evo[0] / 1024:.0f} MiB")
    return timing, memory


def _ours_in_process(ref: Path, est: Path) -> tuple[float, int]:
    from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
    from lidarbench.pipeline.trajectory import read_trajectory

    result = evaluate_ape(read_trajectory(ref).trajectory, read_trajectory(est).trajectory, ApeConfig(align="se3"))
    return result.stats["rmse"], result.matched


def _evo_in_process(ref: Path, est: Path) -> tuple[float, int]:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    traj_ref = file_interface.read_tum_trajectory_file(str(ref))
    traj_est = file_interface.read_tum_trajectory_file(str(est))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.01)
    traj_est.align(traj_ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    return ape.get_statistic(metrics.StatisticsType.rmse), traj_ref.num_poses


def in_process(case: str, ref: Path, est: Path, runs: int) -> Timing:
    timing = Timing(case, "in process", [], [], GOAL_IN_PROCESS)
    results: dict[str, tuple[float, int]] = {}
    for _ in range(runs):
        for name, fn, into in (("ours", _ours_in_process, timing.ours), ("evo", _evo_in_process, timing.evo)):
            t0 = time.perf_counter()
            results[name] = fn(ref, est)
            into.append(time.perf_counter() - t0)
    (o_rmse, o_n), (e_rmse, e_n) = results["ours"], results["evo"]
    print(f"  {case}: in-process RMSE ours {o_rmse!r} evo {e_rmse!r} (diff {abs(o_rmse - e_rmse):.1e}); "
          f"matched ours {o_n} evo {e_n}")
    return timing


def _warm_up(ref: Path, est: Path) -> None:
    """Imports and first-call costs stay out of the in-process figures (both libraries)."""
    _ours_in_process(ref, est)
    _evo_in_process(ref, est)


def report(timings: list[Timing]) -> None:
    print()
    print(f"{'case':<16} {'measurement':<14} {'lidarbench':>12} {'evo':>10} {'ratio':>7}  goal")
    for t in timings:
        ok = "met" if t.ratio <= t.goal else "MISSED"
        unit = "MiB" if t.what == "peak memory" else "s"
        scale = 1024.0 if unit == "MiB" else 1.0
        print(f"{t.case:<16} {t.what:<14} {statistics.median(t.ours) / scale:>9.3f} {unit:<3}"
              f"{statistics.median(t.evo) / scale:>9.3f} {t.ratio:>7.3f}  <= {t.goal} {ok}"
              + (f"   (runs: {len(t.ours)}; ours {_fmt(t.ours)}; evo {_fmt(t.evo)})" if unit == "s" else ""))


def _fmt(values: list[float]) -> str:
    return " ".join(f"{v:.2f}" for v in values)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=7, help="runs per measurement on indoor06 (default 7)")
    parser.add_argument("--big-runs", type=int, default=3, help="runs per measurement on the 1M pair (default 3)")
    parser.add_argument("--big-poses", type=int, default=1_000_000)
    parser.add_argument("--skip-big", action="store_true", help="indoor06 only")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/lidarbench-bench-ape"),
                        help="where the generated estimates are written (and reused)")
    args = parser.parse_args(argv)
    args.workdir.mkdir(parents=True, exist_ok=True)
    cases: list[tuple[str, Path, Path, int]] = [("indoor06", *prepare_indoor06(args.workdir), args.runs)]
    if not args.skip_big:
        cases.append((f"synthetic {args.big_poses // 1000}k", *prepare_big(args.workdir, args.big_poses),
                      args.big_runs))
    timings: list[Timing] = []
    print("whole process (lidarbench ape --json  vs  evo_ape tum -a):")
    for _case, ref, est, _ in cases:  # untimed warm-up: bytecode caches, page cache
        _timed([str(BIN / "lidarbench"), "ape", str(ref), str(est), "--json"])
        _timed([*_evo_ape_command(), "tum", str(ref), str(est), "-a"])
    for case, ref, est, runs in cases:
        timings.extend(whole_process(case, ref, est, runs))
    print("in process (parse + score):")
    _warm_up(*cases[0][1:3])
    for case, ref, est, runs in cases:
        timings.append(in_process(case, ref, est, runs))
    report(timings)
    return 0 if all(t.ratio <= t.goal for t in timings) else 1



if __name__ == "__main__":
    sys.exit(main())
