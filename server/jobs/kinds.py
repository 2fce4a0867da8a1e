"""Job kinds: each maps to an importable function `fn(ctx: JobContext) -> dict` (the job's result).

The built-in kinds are thin adapters in server.jobs.runners over the pipeline functions; a site can add
its own with the LIDARBENCH_EXTRA_JOB_KINDS setting ("name=module:function,...")."""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class JobKind:
    name: str
    target: str  # "module:function" of the job function
    needs_sequence: bool
    requires: str | None  # the pipeline module the job needs, reported when it is missing
    description: str

    def available(self) -> str | None:
        """None when the job can run here, else why not."""
        if self.requires and importlib.util.find_spec(self.requires) is None:
            return f"job kind {self.name!r} needs {self.requires}, which is not installed in this build"
        try:
            resolve(self.target)
        except (ImportError, AttributeError) as e:
            return f"job kind {self.name!r} cannot be loaded: {e}"
        return None


BUILTIN = (
    JobKind("score", "lidarbench.server.jobs.runners:score", False, "lidarbench.pipeline.evaluation",
            "re-score one submission (params.submission_id) or every submission of a sequence"),
    JobKind("build-map", "lidarbench.server.jobs.runners:build_map", True, "lidarbench.pipeline.mapping.build",
            "build the prior map of a sequence from its bag (Algorithm 1)"),
    JobKind("localize", "lidarbench.server.jobs.runners:localize", True, "lidarbench.pipeline.ndt.sources",
            "localise every scan of a bag in the sequence's built map with NDT"),
    JobKind("groundtruth", "lidarbench.server.jobs.runners:groundtruth", True,
            "lidarbench.pipeline.mapping.groundtruth",
            "build the map, then localise: a regenerated ground-truth trajectory"),
    JobKind("calibrate", "lidarbench.server.jobs.runners:calibrate", True, "lidarbench.pipeline.calibration.run",
            "estimate the lidar extrinsics of a sequence's bag against OS0"),
    JobKind("baseline", "lidarbench.server.jobs.runners:baseline", True, "evalio",
            "run a SLAM pipeline (params.pipeline, sensor, parameters) on the sequence's bag; its trajectory "
            "becomes a measured submission"),
)


def job_kinds(extra: str = "") -> dict[str, JobKind]:
    kinds = {k.name: k for k in BUILTIN}
    for item in filter(None, (part.strip() for part in extra.split(","))):
        name, _, target = item.partition("=")
        if not target or ":" not in target:
            raise ValueError(f"extra job kind {item!r} must look like name=module:function")
        kinds[name.strip()] = JobKind(name.strip(), target.strip(), False, None, f"site job {target.strip()}")
    return kinds


def resolve(target: str) -> Callable[..., dict[str, Any]]:
    module, _, function = target.partition(":")
    return getattr(importlib.import_module(module), function)  # type: ignore[no-any-return]
