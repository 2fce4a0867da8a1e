"""`lidarbench fetch --no-bag` checks and copies a sequence's shipped ground truth (no network)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def _fetch(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lidarbench", "fetch", *args], capture_output=True, text=True,
                          check=False)


def test_copies_ground_truth_of_a_sequence(tmp_path: Path) -> None:
    proc = _fetch("forest01", "--data", str(tmp_path), "--no-bag", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    names = sorted(Path(p).name for p in out["ground_truth"])
    assert names == ["GT_opti_forest01.csv", "forest02_optitrack.csv"]
    assert (tmp_path / "sequences" / "Forest01" / "ground_truth" / "GT_opti_forest01.csv").stat().st_size > 0
    assert out["bag"]["status"] == "skipped" and out["bag"]["url"].startswith("https://")


def test_unknown_sequence_lists_the_known_ones(tmp_path: Path) -> None:
    proc = _fetch("Indoor99", "--data", str(tmp_path), "--no-bag")
    assert proc.returncode == 2
    assert "unknown sequence 'Indoor99'" in proc.stderr and "Indoor06" in proc.stderr
