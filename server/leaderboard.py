"""Leaderboard rows: the paper's published figures (Table III APE, Table IV resources) beside users'
latest submission per (user, method, sensor), per sequence or over the benchmark set.

Overall = for each row, the mean over the benchmark sequences it has a non-diverged score on of each column,
and its APE on each sequence. Only rows with a result on every benchmark sequence are ranked
(pipeline.benchmark.ranking); the others are listed as "n of N sequences". The rank is computed once per
row: sorting by another column re-orders the table without renumbering it. Overall covers the dataset
manifest's sequences only: a digital-twin sequence (server.twins) has its own per-sequence ranking, but
simulated scores never enter the real dataset's averages.

Every row says where its figures come from (`origin`): "published" (the paper), "user" (uploaded; its
resources are self-reported) or "measured" (run by lidarbench itself)."""

from __future__ import annotations

import csv
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from lidarbench.pipeline.benchmark.ranking import (
    LOW_COVERAGE,
    RankInput,
    benchmark_set,
    coverage_label,
    ranks,
    run_state,
)
from lidarbench.pipeline.manifest import PACKAGE_ROOT, Manifest
from lidarbench.server.catalog import Catalog, modality
from lidarbench.server.models import Submission
from sqlalchemy import func, select
from sqlalchemy.orm import Session

TIERS = PACKAGE_ROOT / "data" / "tiers"
METHOD_NAMES = {"FLIO": "FAST-LIO", "LLOM": "LiLi-OM", "LLOMR": "LiLi-OM (rotating)", "LIOL": "LIO-Livox",
                "LVXM": "Livox Mapping", "LEGO": "LeGO-LOAM"}
# The paper's methods (Table III/IV): its reference for each, for the method pages of published rows.
PUBLISHED_METHODS: dict[str, dict[str, str]] = {
    "FAST-LIO": {"paper_url": "https://arxiv.org/abs/2010.08196", "code_url": "https://github.com/hku-mars/FAST_LIO",
                 "description": "tightly coupled lidar-inertial odometry with an iterated Kalman filter"},
    "LiLi-OM": {"paper_url": "https://arxiv.org/abs/2010.13150", "code_url": "https://github.com/KIT-ISAS/lili-om",
                "description": "lidar-inertial odometry and mapping with keyframe-based sliding-window optimisation"},
    "LiLi-OM (rotating)": {"paper_url": "https://arxiv.org/abs/2010.13150",
                           "code_url": "https://github.com/KIT-ISAS/lili-om",
                           "description": "LiLi-OM's variant for spinning lidars"},
    "LIO-Livox": {"code_url": "https://github.com/Livox-SDK/LIO-Livox",
                  "description": "Livox's lidar-inertial odometry for solid-state lidars"},
    "Livox Mapping": {"code_url": "https://github.com/Livox-SDK/livox_mapping",
                      "description": "Livox's lidar-only mapping (LOAM-style) for solid-state lidars"},
    "LeGO-LOAM": {"code_url": "https://github.com/RobustFieldAutonomyLab/LeGO-LOAM",
                  "description": "lightweight, ground-optimised lidar odometry and mapping"},
}
PLATFORMS = ("Intel PC", "AGX MAX", "AGX 30W", "UP Xtreme", "NX 15W")
LOWER_IS_BETTER = ("ape_mean", "ape_std", "ape_rmse", "rpe_mean", "kitti_t_percent", "cpu_percent", "ram_mb")
HIGHER_IS_BETTER = ("coverage", "pose_rate_hz")
SORTABLE = ("rank", "method", "sensor", "user", "sequences", *LOWER_IS_BETTER, *HIGHER_IS_BETTER)
OVERALL = "overall"
RESOURCE_ORIGIN = {"published": "published", "user": "self-reported", "measured": "measured"}


@dataclass(frozen=True)
class Query:
    sequence: str = OVERALL
    environment: str | None = None
    modality: str | None = None
    sort: str = "rank"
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
    rpe_mean: float | None = None
    kitti_t_percent: float | None = None
    coverage: float | None = None
    cpu_percent: float | None = None
    ram_mb: float | None = None
    pose_rate_hz: float | None = None
    platform: str | None = None
    submission_id: int | None = None
    sequence: str | None = None
    low_coverage: bool = False
    rank: int | None = None
    covered_label: str | None = None  # "n of N sequences" for an unranked overall row
    per_sequence: dict[str, float | None] = field(default_factory=dict)  # overall: APE mean per sequence
    bold: list[str] = field(default_factory=list)

    @property
    def na(self) -> bool:
        return self.ape_mean is None

    @property
    def resources_origin(self) -> str | None:
        if self.cpu_percent is None and self.ram_mb is None and self.pose_rate_hz is None:
            return None
        return RESOURCE_ORIGIN.get(self.origin, self.origin)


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
        latest[(s.user_id, submission_origin(s), s.method.lower(), s.sensor)] = s
    return [_submission_row(manifest, s) for s in latest.values()]


def method_rows(session: Session, catalog: Catalog, method: str, platform: str) -> list[Row]:
    """Everything ranked under one method name: the paper's rows and every live scored submission (not only
    the newest per user), on every sequence and sensor, in manifest sequence order."""
    manifest = catalog.manifest
    order = {s.name: i for i, s in enumerate(catalog.sequences)}
    published = [r for s in manifest.sequences for r in published_rows(manifest, s.name, platform)
                 if r.method.lower() == method.lower()]
    subs = session.scalars(select(Submission).where(
        Submission.deleted_at.is_(None), Submission.status == "scored",
        func.lower(Submission.method) == method.lower()).order_by(Submission.id)).all()
    mine = [_submission_row(manifest, s) for s in subs]
    return sorted(published + mine, key=lambda r: (order.get(r.sequence or "", 999), r.sensor, r.submission_id or 0))


def _submission_row(manifest: Manifest, s: Submission) -> Row:
    return Row(
        method=s.method, sensor=s.sensor, modality=modality(manifest, s.sensor), source="submission",
        origin=submission_origin(s), user=s.user.name, sequences=1, diverged=int(s.diverged),
        ape_mean=s.ape_mean, ape_std=s.ape_std, ape_rmse=s.ape_rmse, rpe_mean=s.rpe_mean,
        kitti_t_percent=s.kitti_t_percent, coverage=s.coverage, cpu_percent=s.cpu_percent, ram_mb=s.ram_mb,
        pose_rate_hz=s.pose_rate_hz, platform=s.platform, submission_id=s.id, sequence=s.sequence,
        low_coverage=run_state(s.diverged, s.coverage, s.matched) == LOW_COVERAGE,
    )


def submission_origin(sub: Submission) -> str:
    """"measured" for rows lidarbench ran itself (the baselines' origin column, when present), else "user"."""
    origin = getattr(sub, "origin", None)
    return str(origin) if origin in ("measured", "published", "user") else "user"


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
    """The sequences of the overall ranking: the benchmark set (never a digital twin)."""
    return list(benchmark_set(manifest, environment).sequences)


def build(session: Session, catalog: Catalog, query: Query) -> tuple[list[str], list[Row]]:
    """(sequences covered, rows sorted and with rank and best value per column marked)."""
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
    _rank(rows, len(names), overall=query.sequence.lower() == OVERALL)
    _mark_best([r for r in rows if r.covered_label is None])  # a partial row's mean is not comparable
    return names, sort_rows(rows, query.sort, query.order)


def _rank(rows: list[Row], size: int, overall: bool) -> None:
    inputs = [RankInput(r.sequences, r.diverged, r.ape_mean) for r in rows]
    for row, rank in zip(rows, ranks(inputs, size), strict=True):
        row.rank = rank
        if overall and row.sequences < size:
            row.covered_label = coverage_label(row.sequences, size)


def _combine(rows: list[Row]) -> list[Row]:
    groups: dict[tuple[str, str, str | None], list[Row]] = defaultdict(list)
    for r in rows:
        groups[(r.origin + ":" + r.method.lower(), r.sensor, r.user)].append(r)
    out = []
    for group in groups.values():
        ok = [r for r in group if not r.na]
        newest = max(group, key=lambda r: r.submission_id or 0)
        means = ("ape_mean", "ape_std", "ape_rmse", "rpe_mean", "kitti_t_percent", "coverage")
        out.append(replace(
            group[0], sequences=len(group), diverged=len(group) - len(ok), sequence=newest.sequence,
            submission_id=newest.submission_id, low_coverage=any(r.low_coverage for r in group),
            per_sequence={str(r.sequence): r.ape_mean for r in group},
            **{c: _mean([getattr(r, c) for r in ok]) for c in means},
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
    """Rows with a value first (ascending or descending), rows without (N/A, unranked) last either way."""
    if column not in SORTABLE:
        column = "rank"
    with_value = [r for r in rows if getattr(r, column) is not None]
    without = [r for r in rows if getattr(r, column) is None]

    def key(r: Row) -> object:
        v = getattr(r, column)
        return v.lower() if isinstance(v, str) else v

    with_value.sort(key=key, reverse=order == "desc")
    return with_value + sorted(without, key=lambda r: (-r.sequences, r.ape_mean is None, r.ape_mean or 0.0,
                                                       r.method.lower(), r.sensor))


EXPORT_COLUMNS = ("rank", "method", "sensor", "modality", "origin", "user", "sequences", "diverged", "ape_mean",
                  "ape_std", "ape_rmse", "rpe_mean", "kitti_t_percent", "coverage", "cpu_percent", "ram_mb",
                  "pose_rate_hz", "resources_origin", "platform", "submission_id")


def export_rows(rows: list[Row], names: list[str]) -> list[dict[str, object]]:
    """The table as plain records (CSV/JSON export): the shown columns, and the per-sequence APE overall."""
    out = []
    for r in rows:
        record: dict[str, object] = {c: getattr(r, c) for c in EXPORT_COLUMNS}
        if len(names) > 1:
            record.update({f"ape_mean_{n}": r.per_sequence.get(n) for n in names})
        out.append(record)
    return out
