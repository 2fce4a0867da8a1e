"""The benchmark's output folder: results.csv (one row per cell, appended as cells finish), table.md
(Table III: APE per sequence and pipeline; Table IV: resources), and runs/<cell key>/ per cell."""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from lidarbench.pipeline.benchmark.cell import CellOutcome
from lidarbench.pipeline.benchmark.matrix import Cell, cell_key

COLUMNS = ("sequence", "sensor", "pipeline", "label", "params", "status", "ape_rmse_m", "ape_mean_m", "ape_std_m",
           "cpu_percent", "rss_peak_mb", "pose_rate_hz", "wall_s", "node", "error")


def row_key(row: dict[str, str]) -> str:
    return cell_key(row["sequence"], row["sensor"], row["pipeline"], row["params"])


@dataclass(frozen=True)
class ResultsDir:
    root: Path

    @property
    def csv_path(self) -> Path:
        return self.root / "results.csv"

    @property
    def table_path(self) -> Path:
        return self.root / "table.md"

    def run_dir(self, cell: Cell) -> Path:
        return self.root / "runs" / cell.key

    def rows(self) -> list[dict[str, str]]:
        if not self.csv_path.exists():
            return []
        with open(self.csv_path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))

    def done(self, cells: list[Cell]) -> set[str]:
        """Keys of the cells with an ok row and their trajectory on disk: a rerun skips exactly these."""
        ok = {row_key(r) for r in self.rows() if r.get("status") == "ok"}
        return {c.key for c in cells if c.key in ok and (self.run_dir(c) / "trajectory.tum").exists()}

    def start(self, rerun: set[str]) -> None:
        """Keep every row except those of the cells about to run (each cell keeps exactly one row)."""
        self.root.mkdir(parents=True, exist_ok=True)
        kept = [r for r in self.rows() if row_key(r) not in rerun]
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows({k: r.get(k, "") for k in COLUMNS} for r in kept)
        tmp.replace(self.csv_path)

    def record(self, cell: Cell, outcome: CellOutcome) -> dict[str, str]:
        """The cell's trajectory and summary under runs/, then its row appended (flushed) to results.csv."""
        run = self.run_dir(cell)
        run.mkdir(parents=True, exist_ok=True)
        if outcome.trajectory_tum:
            (run / "trajectory.tum").write_text(outcome.trajectory_tum, encoding="utf-8")
        summary = {k: v for k, v in outcome.to_dict().items() if k != "trajectory_tum"}
        (run / "cell.json").write_text(json.dumps({"cell": {"sequence": cell.sequence, "bag": cell.bag,
                                                            "sensor": cell.sensor, "pipeline": cell.pipeline,
                                                            "label": cell.label, "params": cell.params},
                                                   "outcome": summary}, indent=2, default=str))
        row = {"sequence": cell.sequence, "sensor": cell.sensor, "pipeline": cell.pipeline, "label": cell.label,
               "params": cell.params_json, "status": outcome.status, "ape_rmse_m": _num(outcome.ape_rmse_m),
               "ape_mean_m": _num(outcome.ape_mean_m), "ape_std_m": _num(outcome.ape_std_m),
               "cpu_percent": _num(outcome.cpu_percent), "rss_peak_mb": _num(outcome.rss_peak_mb),
               "pose_rate_hz": _num(outcome.pose_rate_hz), "wall_s": _num(outcome.wall_s), "node": outcome.node,
               "error": outcome.error.replace("\n", " ")[:2000]}
        with open(self.csv_path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, fieldnames=COLUMNS).writerow(row)
        return row

    def write_table(self) -> Path:
        self.table_path.write_text(markdown_tables(self.rows()), encoding="utf-8")
        return self.table_path


def _num(value: float | None) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.6g}"


def _float(text: str) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def markdown_tables(rows: list[dict[str, str]]) -> str:
    """Table III (APE mean / std in m per sequence and pipeline, one table per lidar; N/A when the cell
    failed or diverged) and Table IV (mean CPU %, peak RSS MB and pose rate Hz per pipeline and lidar)."""
    out = ["# Benchmark", ""]
    labels = list(dict.fromkeys(r["label"] for r in rows))
    for sensor in dict.fromkeys(r["sensor"] for r in rows):
        mine = [r for r in rows if r["sensor"] == sensor]
        sequences = list(dict.fromkeys(r["sequence"] for r in mine))
        cells = {(r["sequence"], r["label"]): r for r in mine}
        out += [f"## APE (m, mean / std) on {sensor}", "", "| sequence | " + " | ".join(labels) + " |",
                "|---" * (len(labels) + 1) + "|"]
        for seq in sequences:
            out.append(f"| {seq} | " + " | ".join(_ape_cell(cells.get((seq, label))) for label in labels) + " |")
        out.append("")
    out += ["## Resources (mean over sequences)", "", "| pipeline | lidar | CPU % | peak RSS MB | pose rate Hz |",
            "|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        if r["status"] == "ok":
            groups[(r["label"], r["sensor"])].append(r)
    for (label, sensor), members in groups.items():
        figures = [_mean([_float(r[k]) for r in members]) for k in ("cpu_percent", "rss_peak_mb", "pose_rate_hz")]
        out.append(f"| {label} | {sensor} | " + " | ".join(_fmt(v, 1) for v in figures) + " |")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        out += ["", "## Cells that did not finish", ""]
        out += [f"- {r['sequence']} x {r['sensor']} x {r['label']}: {r['status']}: {r['error']}" for r in failed]
    return "\n".join(out) + "\n"


def _ape_cell(row: dict[str, str] | None) -> str:
    if row is None:
        return ""
    mean, std = _float(row["ape_mean_m"]), _float(row["ape_std_m"])
    if row["status"] != "ok" or mean is None or std is None:
        return "N/A"
    return f"{mean:.3f} / {std:.3f}"


def _mean(values: list[float | None]) -> float | None:
    real = [v for v in values if v is not None]
    return sum(real) / len(real) if real else None


def _fmt(value: float | None, digits: int) -> str:
    return "" if value is None else f"{value:.{digits}f}"

