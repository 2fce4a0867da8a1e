"""The overall ranking: which sequences a row must cover to be ranked, and the rank itself.

A mean over "the sequences a row has" rewards uploading only the easy ones (one Indoor06 run ranked above a
nine-sequence FAST-LIO mean), so a row is ranked only when it has a result on every sequence of the benchmark
set; rows with fewer are listed as "n of N sequences", unranked. Among complete rows, fewer diverged
sequences rank first (a row that fails on a sequence cannot win by averaging only its good ones), then the
lower mean APE. The rank is a property of the row, computed once: sorting the table by another column
re-orders rows but never renumbers them.

The benchmark set is the sequences the dataset paper ranks methods on (Table III of the paper: every
sequence with a published APE), restricted to those the manifest gives ground truth for."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from lidarbench.pipeline.evaluation.diverged import DivergedRule
from lidarbench.pipeline.manifest import PACKAGE_ROOT, Manifest

TABLE3 = PACKAGE_ROOT / "data" / "tiers" / "paper_table3_ape.csv"
RELEASE = "TIERS benchmark v1 (the paper's Table III sequences)"


@dataclass(frozen=True)
class BenchmarkSet:
    release: str
    sequences: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.sequences)


@dataclass(frozen=True)
class RankInput:
    """One row as the ranking sees it: how many benchmark sequences it has a result on (diverged included),
    how many of those diverged, and its mean APE over the others (None when all diverged)."""

    covered: int
    diverged: int
    ape_mean: float | None


def published_sequences(table: Path = TABLE3) -> list[str]:
    with open(table, encoding="utf-8") as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        return sorted({r["sequence"] for r in rows})


def benchmark_set(manifest: Manifest, environment: str | None = None, table: Path = TABLE3) -> BenchmarkSet:
    """The ranked sequences in manifest order (optionally of one environment: the environment filter of the
    overall table ranks against that environment's part of the set)."""
    published = {s.lower() for s in published_sequences(table)}
    names = tuple(s.name for s in manifest.sequences if s.name.lower() in published and s.ground_truth.files
                  and (not environment or s.environment == environment))
    return BenchmarkSet(RELEASE, names)


def is_complete(row: RankInput, size: int) -> bool:
    return size > 0 and row.covered >= size


def ranks(rows: Sequence[RankInput], size: int) -> list[int | None]:
    """Competition ranks (1, 2, 2, 4) of the complete rows with a score; None for the others."""
    keyed = [(i, (r.diverged, r.ape_mean)) for i, r in enumerate(rows)
             if is_complete(r, size) and r.ape_mean is not None]
    keyed.sort(key=lambda item: item[1])
    out: list[int | None] = [None] * len(rows)
    previous: tuple[int, float | None] | None = None
    rank = 0
    for position, (i, key) in enumerate(keyed, start=1):
        if key != previous:
            rank, previous = position, key
        out[i] = rank
    return out


SCORED, DIVERGED, LOW_COVERAGE = "scored", "diverged", "low coverage"


def run_state(diverged: bool, coverage: float | None, matched: int | None, rmse_trans: float | None = None,
              rule: DivergedRule | None = None) -> str:
    """The word for a run's outcome. The policy's DivergedRule decides N/A; this only names why: a run whose
    poses are fine but cover less than the rule's minimum of the ground-truth span is "low coverage" (it
    stopped or started late), not "diverged" (lost: too large an error, or nothing to match)."""
    rule = rule or DivergedRule()
    if not diverged:
        return SCORED
    short = rule.min_coverage is not None and coverage is not None and coverage < rule.min_coverage
    enough = matched is None or matched >= rule.min_matched
    lost = rule.max_rmse is not None and rmse_trans is not None and rmse_trans > rule.max_rmse
    return LOW_COVERAGE if short and enough and not lost else DIVERGED


def coverage_label(covered: int, size: int) -> str:
    return f"{covered} of {size} sequences"


def order_for_display(rows: Iterable[tuple[int | None, str]]) -> list[int]:
    """Indices in the default display order: ranked rows by rank, then unranked ones by name."""
    items = list(rows)
    return sorted(range(len(items)), key=lambda i: (items[i][0] is None, items[i][0] or 0, items[i][1].lower()))
