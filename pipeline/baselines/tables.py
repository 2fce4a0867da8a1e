"""The paper's Table III (APE mean/std per sequence and method, N/A when diverged) and Table IV (resources) from
baseline runs, as CSV and Markdown. `lidarbench benchmark` and scripts/twin_tables.py both write them with
`write_tables`; the leaderboard page shows the files it finds under <data>/tables/."""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from statistics import mean
from typing import Any

TABLE3 = "table3_ape"
TABLE4 = "table4_resources"
RESOURCE_COLUMNS = ("cpu_percent", "rss_peak_mb", "pose_rate_hz", "realtime_factor")


@dataclass(frozen=True)
class Cell:
    """One run of the matrix: which sequence, and its summary (RunResult.summary; status failed counts as N/A)."""

    sequence: str
    summary: dict[str, Any]

    @property
    def method(self) -> str:
        return f"{self.summary['pipeline']} ({self.summary['sensor']})"

    def ape(self) -> tuple[float | None, float | None]:
        ape = self.summary.get("ape") or {}
        if self.summary.get("status") != "succeeded" or ape.get("diverged") or ape.get("mean") is None:
            return None, None
        return float(ape["mean"]), float(ape["std"])


def table3(cells: Iterable[Cell]) -> tuple[list[str], list[dict[str, str]]]:
    """Rows = sequences, columns = method (sensor); each cell 'mean / std' in metres or N/A."""
    cells = list(cells)
    methods = sorted({c.method for c in cells})
    by_seq: dict[str, dict[str, str]] = defaultdict(dict)
    for c in cells:
        m, s = c.ape()
        by_seq[c.sequence][c.method] = "N/A" if m is None else f"{m:.3f} / {s:.3f}"
    rows = [{"sequence": seq, **{m: cells_.get(m, "") for m in methods}} for seq, cells_ in by_seq.items()]
    return ["sequence", *methods], rows


def table4(cells: Iterable[Cell], platform: str) -> tuple[list[str], list[dict[str, str]]]:
    """One row per method (sensor): mean over its runs of CPU %, peak RSS, pose rate and realtime factor."""
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for c in cells:
        if c.summary.get("status") == "succeeded":
            groups[c.method].append(c.summary)
    rows = []
    for method, runs in sorted(groups.items()):
        row = {"method": method, "runs": str(len(runs)), "platform": platform}
        for col in RESOURCE_COLUMNS:
            values = [float(r[col]) for r in runs if r.get(col) is not None]
            row[col] = f"{mean(values):.1f}" if values else "n/a"
        rows.append(row)
    return ["method", "runs", *RESOURCE_COLUMNS, "platform"], rows


def write_tables(cells: Iterable[Cell], out_dir: Path, platform: str) -> dict[str, Path]:
    """table3_ape.{csv,md} and table4_resources.{csv,md} in out_dir."""
    cells = list(cells)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, (header, rows) in ((TABLE3, table3(cells)), (TABLE4, table4(cells, platform))):
        with open(out_dir / f"{name}.csv", "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, header)
            writer.writeheader()
            writer.writerows(rows)
        (out_dir / f"{name}.md").write_text(markdown(header, rows), encoding="utf-8")
        written[f"{name}_csv"], written[f"{name}_md"] = out_dir / f"{name}.csv", out_dir / f"{name}.md"
    return written


def markdown(header: list[str], rows: list[dict[str, str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(r.get(h, "")) for h in header) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def read_table(path: Path) -> tuple[list[str], list[dict[str, str]]] | None:
    """A written CSV table (for the leaderboard page), None when absent or unreadable."""
    try:
        with open(path, encoding="utf-8", newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            return list(reader.fieldnames or []), rows
    except (OSError, csv.Error):
        return None
