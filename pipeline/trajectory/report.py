"""Turning many occurrences of one problem into a few findings a person can read.

A real file can repeat a problem thousands of times (GT_indoor06.csv has 8445 duplicate stamps);
listing each would bury everything else, so each problem lists its first few lines and then one
summary finding with the total count.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from lidarbench.pipeline.diagnostics import Finding, Severity

MAX_LISTED = 5


def report_rows(
    findings: list[Finding],
    severity: Severity,
    path: str | None,
    rows: Sequence[int],
    line_of: Callable[[int], int],
    describe: Callable[[int], str],
    summary: str,
    column: int | None = None,
) -> None:
    """Append findings for `rows` (0-based data rows) that share one problem.

    The first MAX_LISTED rows get a finding each, located at their line; when there are more,
    one extra finding (no line) says how many there are in total, e.g. "and 8440 more".
    `summary` names the problem, e.g. "duplicate stamps (all poses kept)"; `describe(row)` is the message for one row.
    """
    for row in rows[:MAX_LISTED]:
        findings.append(Finding(severity, describe(row), path, line_of(row), column))
    if len(rows) > MAX_LISTED:
        first = ", ".join(str(line_of(r)) for r in rows[:MAX_LISTED])
        findings.append(
            Finding(
                severity,
                f"{summary}: {len(rows)} in total, on lines {first} and {len(rows) - MAX_LISTED} more",
                path,
            )
        )


def group_by_message(findings: list[Finding], items: Sequence[tuple[str, Finding]]) -> None:
    """Append (kind, finding) pairs from a line-by-line pass, keeping MAX_LISTED per kind.

    Findings beyond MAX_LISTED of one kind are folded into a summary "... and N more" finding.
    """
    by_kind: dict[str, list[Finding]] = {}
    for kind, finding in items:
        by_kind.setdefault(kind, []).append(finding)
    for kind, group in by_kind.items():
        findings.extend(group[:MAX_LISTED])
        if len(group) > MAX_LISTED:
            first = group[0]
            lines = ", ".join(str(f.line) for f in group[:MAX_LISTED])
            findings.append(
                Finding(
                    first.severity,
                    f"{kind}: {len(group)} lines in total, on lines {lines} and {len(group) - MAX_LISTED} more",
                    first.path,
                )
            )
