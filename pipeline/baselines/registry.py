"""Pipelines by name: the built-in ones, then any a site or user adds.

A pipeline is named by a factory `module:attr`, called with the name and returning a BaselinePipeline (see
base.py). Add your own in one of three ways, each usable by `lidarbench run` and the server's baseline job:
* an entry point of group `lidarbench.pipelines` in your package (`myslam = "mypkg.slam:MySlam"`);
* the environment variable LIDARBENCH_PIPELINES="myslam=mypkg.slam:MySlam,other=pkg.mod:factory";
* `module:attr` in place of a name (e.g. `lidarbench run mypkg.slam:MySlam BAG ...`).
Nothing is registered at import time: a Registry is built from those sources when asked for."""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from importlib.metadata import entry_points

from lidarbench.pipeline.baselines.base import BaselinePipeline, PipelineInfo
from lidarbench.pipeline.baselines.evalio_pipelines import ENTRIES
from lidarbench.pipeline.errors import BaselineError

ENTRY_POINT_GROUP = "lidarbench.pipelines"
ENV_VAR = "LIDARBENCH_PIPELINES"
_EVALIO = "lidarbench.pipeline.baselines.evalio_pipelines:EvalioPipeline"
_KISS_PY = "lidarbench.pipeline.baselines.kiss_python:KissIcpPython"
BUILTIN: dict[str, str] = {**{e.name: _EVALIO for e in ENTRIES}, "kiss-icp-py": _KISS_PY}


@dataclass(frozen=True)
class Listed:
    """One row of `lidarbench pipelines`: the info, or why the pipeline cannot be loaded here."""

    name: str
    target: str
    info: PipelineInfo | None
    unavailable: str | None


@dataclass(frozen=True)
class Registry:
    targets: dict[str, str]  # name -> module:attr

    def names(self) -> list[str]:
        return list(self.targets)

    def target(self, name: str) -> str:
        if name in self.targets:
            return self.targets[name]
        module, sep, attr = name.partition(":")
        if sep and all(part.isidentifier() for part in module.split(".")) and attr.isidentifier():
            return name
        raise BaselineError(f"unknown pipeline {name!r}; known: {', '.join(self.targets)} "
                            "(or give module:attr of your own)")

    def load(self, name: str) -> BaselinePipeline:
        target = self.target(name)
        module, _, attr = target.partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise BaselineError(f"pipeline {name!r} ({target}) cannot be loaded: {exc}") from None
        return factory(name)  # type: ignore[no-any-return]

    def info(self, name: str) -> PipelineInfo:
        return self.load(name).info()

    def listing(self) -> list[Listed]:
        out = []
        for name, target in self.targets.items():
            try:
                out.append(Listed(name, target, self.info(name), None))
            except BaselineError as exc:
                out.append(Listed(name, target, None, str(exc)))
        return out


def load_registry(extra: str | None = None) -> Registry:
    """Built-ins, then entry points, then LIDARBENCH_PIPELINES, then `extra` (same syntax); later wins."""
    targets = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        targets[ep.name] = ep.value
    for source in (os.environ.get(ENV_VAR, ""), extra or ""):
        for item in filter(None, (part.strip() for part in source.split(","))):
            name, _, target = item.partition("=")
            if ":" not in target:
                raise BaselineError(f"{ENV_VAR} entry {item!r} must look like name=module:attr")
            targets[name.strip()] = target.strip()
    return Registry(targets)
