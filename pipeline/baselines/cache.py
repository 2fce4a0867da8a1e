"""A run done once: its summary is kept beside its trajectory (OUT.tum + OUT.run.json) and reused while the bag,
pipeline version and parameters are the same, so the demo and the twin tables do not rerun what they have."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from lidarbench.pipeline.baselines.run import RunRequest, RunResult, plan, run_baseline
from lidarbench.pipeline.progress import Progress


def _key(request: RunRequest, version: str, params: dict) -> dict:
    bag = Path(request.bag)
    return {"pipeline": request.pipeline, "version": version, "params": params, "sensor": request.sensor,
            "frame": request.frame, "bag": str(bag.resolve()), "bag_mtime": bag.stat().st_mtime,
            "start": request.start, "duration": request.duration}


def cached_run(request: RunRequest, progress: Progress | None = None) -> tuple[RunResult, bool]:
    """(result, reused). Only successful runs are kept; a failed one is tried again next time."""
    p = plan(request)
    key = _key(request, p.info.version, p.params)
    record = Path(request.out).with_suffix(".run.json")
    if record.exists() and Path(request.out).exists():
        try:
            saved = json.loads(record.read_text(encoding="utf-8"))
            if saved.get("key") == key:
                return RunResult("succeeded", Path(request.out), saved["summary"]), True
        except (ValueError, KeyError):
            pass
    result = run_baseline(replace(request), progress)
    if result.ok:
        record.write_text(json.dumps({"key": key, "summary": result.summary}, indent=2, default=str),
                          encoding="utf-8")
    return result, False
