"""Leaderboard rows: the paper's published figures (Table III APE, Table IV resources) beside users'
latest submission per (user, method, sensor), per sequence or over all sequences.

Overall = for each row, the mean over the sequences it has a non-diverged score on of each column; the
`sequences` and `diverged` columns say how many sequences that is, since rows may cover different sets.
Overall covers the dataset manifest's sequences only: a digital-twin sequence (server.twins) has its own
per-sequence ranking, but simulated scores never enter the real dataset's averages."""

from __future__ import annotations

import csv
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from lidarbench.pipeline.manifest import PACKAGE_ROOT, Manifest
from lidarbench.server.catalog import Catalog, modality
from lidarbench.server.models import Submission
from sqlalchemy import select
from sqlalchemy.orm import Session

TIERS = PACKAGE_ROOT / "data" / "tiers"
METHOD_NAMES = {"FLIO": "FAST-LIO", "LLOM": "LiLi-OM", "LLOMR": "LiLi-OM (rotating)", "LIOL": "LIO-Livox",
                "LVXM": "Livox Mapping", "LEGO": "LeGO-LOAM"}
PLATFORMS = ("Intel PC", "AGX MAX", "AGX 30W", "UP Xtreme", "NX 15W")
LOWER_IS_BETTER = ("ape_mean", "ape_std", "ape_rmse", "cpu_percent", "ram_mb")
HIGHER_IS_BETTER = ("coverage", "pose_rate_hz")
SORTABLE = ("method", "sensor", "sequences", *LOWER_IS_BETTER, *HIGHER_IS_BETTER)
OVERALL = "overall"


@dataclass(frozen=True)
class Query:
    sequence: str = OVERALL
    environment: str | None = None
    modality: str | None = None
    sort: str = "ape_mean"
    order: str = "asc"
    platform: str = "Intel PC"


@dataclass
class Row:
    method: str
    sensor: str
    modality: str
    source: str  # "published" | "submission"
    origin: str = "user"  # "published" | "measured" | "user" (the label every page and the API show)
    user: str | None = None
    sequences: int = 0
    diverged: int = 0
    ape_mean: float | None = None
    ape_std: float | None = None
    ape_rmse: float | None = None
    coverage: float | None = None
    cpu_percent: float | None = None
    ram_mb: float | None = None
    pose_rate_hz: float | None = None
    platform: str | None = None
    submission_id: int | None = None
    sequence: str | None = None
    bold: list[str] = field(default_factory=list)

    @property
    def na(self) -> bool:
        return self.ape_mean is None


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _num(text: str | None) -> float | None:
    return None if text in (None, "", "NA") else float(text)  # type: ignore[arg-type]


def published_rows(manifest: Manifest, sequence: str, platform: str) -> list[Row]:
    resources = {(r["method"], r["sensor"]): r for r in _csv_rows(TIERS / "paper_table4_resources.csv")
                 if r["platform"] == platform}
    rows = []
    for r in _csv_rows(TIERS / "paper_table3_ape.csv"):
        if r["sequence"].lower() != sequence.lower():
            continue
        res = resources.get((r["method"], r["sensor"]), {})
        mean = _num(r["ape_mean_m"])
        rows.append(Row(
            method=METHOD_NAMES.get(r["method"], r["method"]), sensor=r["sensor"],
            modality=modality(manifest, r["sensor"]), source="published", origin="published", sequences=1,
            diverged=int(mean is None), ape_mean=mean, ape_std=_num(r["ape_std_m"]),
            cpu_percent=_num(res.get("cpu_percent")), ram_mb=_num(res.get("ram_mb")),
            pose_rate_hz=_num(res.get("pose_rate_hz")), platform=platform if res else None, sequence=r["sequence"],
        ))
    return rows


def submission_rows(session: Session, catalog: Catalog, sequence: str) -> list[Row]:
    manifest = catalog.manifest
    subs = session.scalars(select(Submission).where(
        Submission.deleted_at.is_(None), Submission.status == "scored",
        Submission.sequence == catalog.sequence(sequence).name).order_by(Submission.id)).all()
    latest: dict[tuple[int, str, str, str], Submission] = {}
    for s in subs:  # ordered by id: the newest submission of a (user, origin, method, sensor) wins
        latest[(s.user_id, s.origin or "user", s.method.lower(), s.sensor)] = s
    return [Row(
        method=s.method, sensor=s.sensor, modality=modality(manifest, s.sensor), source="submission",
        origin=s.origin or "user", user=s.user.name, sequences=1, diverged=int(s.diverged), ape_mean=s.ape_mean,
        ape_std=s.ape_std,
        ape_rmse=s.ape_rmse, coverage=s.coverage, cpu_percent=s.cpu_percent, ram_mb=s.ram_mb,
        pose_rate_hz=s.pose_rate_hz, platform=s.platform, submission_id=s.id, sequence=s.sequence,
    ) for s in latest.values()]


def measured_tables(data_dir: Path) -> list[tuple[str, list[str], list[dict[str, str]]]]:
    """The Table III / Table IV reproductions written under <data>/tables/ (scripts/twin_tables.py, `lidarbench
    benchmark`), as (title, header, rows); empty when none were written."""
    from lidarbench.pipeline.baselines.tables import TABLE3, TABLE4, read_table

    out = []
    for name, title in ((TABLE3, "Table III measured here: APE mean / std (m) per sequence and method"),
                        (TABLE4, "Table IV measured here: resources per method on this server's platform")):
        table = read_table(Path(data_dir) / "tables" / f"{name}.csv")
        if table is not None and table[1]:
            out.append((title, *table))
    return out


def sequence_names(manifest: Manifest, environment: str | None) -> list[str]:
    """The sequences of the overall ranking: the manifest's with ground truth (never a digital twin)."""
    return [s.name for s in manifest.sequences
            if s.ground_truth.files and (not environment or s.environment == environment)]


def build(session: Session, catalog: Catalog, query: Query) -> tuple[list[str], list[Row]]:
    """(sequences covered, rows sorted and with the best value per column marked)."""
    manifest = catalog.manifest
    if query.sequence.lower() == OVERALL:
        names = sequence_names(manifest, query.environment)
        per_seq = [r for n in names for r in published_rows(manifest, n, query.platform)
                   + submission_rows(session, catalog, n)]
        rows = _combine(per_seq)
    else:
        names = [catalog.sequence(query.sequence).name]
        rows = published_rows(manifest, names[0], query.platform) + submission_rows(session, catalog, names[0])
    if query.modality:
        rows = [r for r in rows if r.modality == query.modality]
    _mark_best(rows)
    return names, sort_rows(rows, query.sort, query.order)


def _combine(rows: list[Row]) -> list[Row]:
    groups: dict[tuple[str, str, str | None], list[Row]] = defaultdict(list)
    for r in rows:
        groups[(r.origin + ":" + r.method.lower(), r.sensor, r.user)].append(r)
    out = []
    for group in groups.values():
        ok = [r for r in group if not r.na]
        newest = max(group, key=lambda r: r.submission_id or 0)
        out.append(replace(
            group[0], sequences=len(group), diverged=len(group) - len(ok), sequence=newest.sequence,
            submission_id=newest.submission_id,
            **{c: _mean([getattr(r, c) for r in ok]) for c in ("ape_mean", "ape_std", "ape_rmse", "coverage")},
            **{c: _mean([getattr(r, c) for r in group]) for c in ("cpu_percent", "ram_mb", "pose_rate_hz")},
        ))
    return out


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _mark_best(rows: list[Row]) -> None:
    for col in (*LOWER_IS_BETTER, *HIGHER_IS_BETTER):
        values = [getattr(r, col) for r in rows if getattr(r, col) is not None]
        if not values:
            continue
        best = min(values) if col in LOWER_IS_BETTER else max(values)
        for r in rows:
            if getattr(r, col) is not None and np.isclose(getattr(r, col), best, rtol=0, atol=1e-12):
                r.bold.append(col)


def sort_rows(rows: list[Row], column: str, order: str) -> list[Row]:
    """Rows with a value first (ascending or descending), rows without (N/A) last either way."""
    if column not in SORTABLE:
        column = "ape_mean"
    with_value = [r for r in rows if getattr(r, column) is not None]
    without = [r for r in rows if getattr(r, column) is None]

    def key(r: Row) -> object:
        v = getattr(r, column)
        return v.lower() if isinstance(v, str) else v

    with_value.sort(key=key, reverse=order == "desc")
    return with_value + sorted(without, key=lambda r: (r.method.lower(), r.sensor))
