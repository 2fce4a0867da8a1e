"""`lidarbench benchmark --submit URL --token T`: each ok cell's trajectory and measured resources are posted
to the server's submissions API (POST /api/submissions), where it is scored like any upload.

The rows carry the figures this benchmark measured (CPU, peak RSS, pose rate) and the platform they were
measured on; until the server has its own kind for measured rows they arrive as the token owner's rows."""

from __future__ import annotations

import platform as _platform
from dataclasses import dataclass, field
from pathlib import Path

from lidarbench.pipeline.benchmark.matrix import BAG_SUFFIXES, cell_key
from lidarbench.pipeline.errors import BenchmarkError


@dataclass
class Submitter:
    url: str
    token: str
    out_dir: Path
    sent: list[int] = field(default_factory=list)

    def __call__(self, row: dict[str, str]) -> None:
        if row["status"] != "ok":
            return
        import httpx

        key = cell_key(row["sequence"], row["sensor"], row["pipeline"], row["params"])
        trajectory = self.out_dir / "runs" / key / "trajectory.tum"
        fields = {"sequence": _sequence_name(row["sequence"]), "method": row["label"], "sensor": row["sensor"],
                  "frame": "sensor", "format": "tum", "cpu_percent": row["cpu_percent"],
                  "ram_mb": row["rss_peak_mb"], "pose_rate_hz": row["pose_rate_hz"],
                  "platform": f"{_platform.node()} ({row['node']})"[:80]}
        response = httpx.post(self.url.rstrip("/") + "/api/submissions", data=fields,
                              files={"file": (trajectory.name, trajectory.read_bytes(), "text/plain")},
                              headers={"Authorization": f"Bearer {self.token}"}, timeout=120)
        if response.status_code >= 400:
            raise BenchmarkError(f"{self.url}: the server refused the row of {row['sequence']} x {row['sensor']} x "
                                 f"{row['label']}: {response.status_code} {response.text[:300]}")
        self.sent.append(int(response.json()["id"]))


def _sequence_name(sequence: str) -> str:
    """A bag path submits under its folder's name (the data directory's sequences/<Name>/<bag>)."""
    path = Path(sequence)
    return path.parent.name if ("/" in sequence or sequence.endswith(BAG_SUFFIXES)) else sequence
