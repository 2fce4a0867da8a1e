"""`lidarbench benchmark --submit URL --token T`: each ok cell becomes a *measured* row of the server
(POST /api/submissions/measured, admin tokens only): its trajectory scored there like an upload, with the
resources this benchmark measured, the pipeline's version and parameters, and the worker it ran on.

Rows are sent as cells finish, then once more for every ok row of results.csv this run did not send (cells
done by an earlier run, or a send that failed): the server answers 409 for a row it already has (same
trajectory, or same pipeline, version and parameters on that sequence and lidar), so a rerun never adds a
row twice and a send that failed is retried by rerunning the command. Plain HTTP: pipeline/ does not import
the server."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lidarbench.pipeline.bags.kinds import BAG_SUFFIXES
from lidarbench.pipeline.benchmark.results import row_key
from lidarbench.pipeline.errors import BenchmarkError

ROUTE = "/api/submissions/measured"


@dataclass
class SubmitReport:
    sent: list[int] = field(default_factory=list)  # new measured rows
    present: list[int] = field(default_factory=list)  # rows the server already had
    refused: list[str] = field(default_factory=list)  # why a row was not stored

    def line(self) -> str:
        text = f"submitted {len(self.sent)} measured row(s), {len(self.present)} already on the server"
        return text + (f", {len(self.refused)} refused:\n  " + "\n  ".join(self.refused) if self.refused else "")


@dataclass
class Submitter:
    url: str
    token: str
    out_dir: Path
    report: SubmitReport = field(default_factory=SubmitReport)
    _done: set[str] = field(default_factory=set)

    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def check(self) -> None:
        """Before any cell runs: the server answers and the token is an admin's (measured rows need one)."""
        import httpx

        try:
            response = httpx.get(self.url.rstrip("/") + "/api/users/me", headers=self.headers(), timeout=30)
        except httpx.HTTPError as exc:
            raise BenchmarkError(f"--submit {self.url}: the server does not answer: {exc}") from None
        if response.status_code != 200:
            raise BenchmarkError(f"--submit {self.url}: the token was refused: {response.status_code} "
                                 f"{_detail(response)}")
        me = response.json()
        if not me.get("is_admin"):
            raise BenchmarkError(f"--submit {self.url}: user {me.get('name')} is not an admin; measured rows need "
                                 "an admin's token (lidarbench user add NAME --admin)")

    def __call__(self, row: dict[str, str]) -> None:
        """A finished cell's row (the matrix's on_row): sent at once; a failed send is retried by finish()."""
        if row["status"] == "ok":
            self.send(row)

    def finish(self, rows: list[dict[str, str]]) -> SubmitReport:
        for row in rows:
            if row.get("status") == "ok" and row_key(row) not in self._done:
                self.send(row)
        return self.report

    def send(self, row: dict[str, str]) -> None:
        import httpx

        key = row_key(row)
        what = f"{row['sequence']} x {row['sensor']} x {row['label']}"
        try:
            body = measured_body(row, self.out_dir / "runs" / key)
            response = httpx.post(self.url.rstrip("/") + ROUTE, json=body, headers=self.headers(), timeout=300)
        except (OSError, ValueError, httpx.HTTPError) as exc:
            self.report.refused.append(f"{what}: not sent: {exc}")
            return
        if response.status_code == 201:
            self.report.sent.append(int(response.json()["id"]))
            self._done.add(key)
        elif response.status_code == 409 and (existing := _existing_id(response)) is not None:
            self.report.present.append(existing)
            self._done.add(key)
        else:
            self.report.refused.append(f"{what}: {response.status_code} {_detail(response)}")


def measured_body(row: dict[str, str], run_dir: Path) -> dict[str, Any]:
    """The API's MeasuredRunIn of a results.csv row, with the run's version, parameters and platform from
    runs/<cell>/cell.json."""
    cell = json.loads((run_dir / "cell.json").read_text(encoding="utf-8"))
    summary = cell["outcome"].get("summary") or {}
    return {"sequence": sequence_name(row["sequence"]), "sensor": row["sensor"], "pipeline": row["pipeline"],
            "version": str(summary.get("version") or ""), "label": row["label"],
            "params": summary.get("params") or json.loads(row["params"] or "{}"),
            "trajectory": (run_dir / "trajectory.tum").read_text(encoding="utf-8"),
            "cpu_percent": _float(row["cpu_percent"]), "rss_peak_mb": _float(row["rss_peak_mb"]),
            "pose_rate_hz": _float(row["pose_rate_hz"]), "wall_s": _float(row["wall_s"]), "node": row["node"],
            "platform": {k: v for k, v in (summary.get("platform") or {}).items()
                         if isinstance(v, str | int | float)}}


def sequence_name(sequence: str) -> str:
    """A bag path submits under its folder's name (the data directory's sequences/<Name>/<bag>)."""
    path = Path(sequence)
    return path.parent.name if ("/" in sequence or sequence.endswith(BAG_SUFFIXES)) else sequence


def _float(text: str) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _detail(response: Any) -> str:
    try:
        return str(response.json().get("detail"))[:500]
    except ValueError:
        return str(response.text)[:500]


def _existing_id(response: Any) -> int | None:
    try:
        return next(int(e["submission_id"]) for e in response.json().get("errors") or [] if "submission_id" in e)
    except (ValueError, StopIteration, TypeError):
        return None
