"""The benchmark matrix: a YAML config (sequences x sensors x pipelines, with parameter sweeps) checked up
front and expanded into cells, each with a stable identity so a rerun skips what is done.

Config (YAML)::

    sequences: [Indoor06, /data/bags/twin_corridor_1.bag]   # data-directory names or bag paths
    sensors: [OS0, OS1]                                      # manifest keys
    pipelines:
      - kiss-icp                                             # a name: its default parameters
      - {name: kiss-icp, label: kiss-coarse, params: {voxel_size: 1.0}}
      - {name: kiss-icp, label: kiss, sweep: {voxel_size: [0.5, 1.0], max_range: [50, 100]}}
    retries: 2            # re-runs of a cell whose worker was lost (default 2)
    timeout_s: 7200       # per cell (default 2 h)
    locality: shared      # shared (bags at the same path everywhere) or resources (bag-<sequence> workers)
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

from lidarbench.pipeline.bags.kinds import BAG_SUFFIXES
from lidarbench.pipeline.errors import BenchmarkError, LidarbenchError

TOP_KEYS = ("sequences", "sensors", "pipelines", "retries", "timeout_s", "locality")
ENTRY_KEYS = ("name", "label", "params", "sweep")


class PipelineInfo(Protocol):
    """What the matrix needs to know of a pipeline to check a config before anything runs (the baselines'
    PipelineInfo fits)."""

    name: str
    default_params: Mapping[str, Any]

    def refusal(self, sensor: str) -> str | None:
        """None when the pipeline can run on this lidar, else why not."""


class PipelineLookup(Protocol):
    def __call__(self, name: str) -> PipelineInfo:
        """The pipeline's info; raises LidarbenchError naming the known pipelines when it is unknown."""


@dataclass(frozen=True)
class Located:
    """Where the config's sources are: manifest sensor keys and the data directory's sequences."""

    sensors: tuple[str, ...]
    data_dir: Path

    def sequence_bags(self) -> dict[str, Path]:
        """Sequence folder name -> its bag (the newest when there are several), by the data directory's rules."""
        from lidarbench.pipeline.sequence import DataDir

        bags = {folder.name: folder.bag() for folder in DataDir(self.data_dir).folders()}
        return {name: bag for name, bag in bags.items() if bag is not None}


@dataclass(frozen=True)
class Cell:
    """One task: a pipeline with fixed parameters on one lidar of one sequence."""

    sequence: str  # as written in the config (a data-directory name or a bag path)
    bag: str  # absolute path of the bag, as the workers see it (shared filesystem or same path per node)
    sensor: str
    pipeline: str
    label: str
    params: dict[str, Any] = field(hash=False)

    @property
    def params_json(self) -> str:
        return canonical(self.params)

    @property
    def key(self) -> str:
        """Stable identity: the same sequence, sensor, pipeline and parameters give the same key."""
        return cell_key(self.sequence, self.sensor, self.pipeline, self.params_json)

    @property
    def resource(self) -> str:
        """The Dask worker resource a node holding this cell's bag advertises."""
        return bag_resource(self.sequence)


def canonical(params: Mapping[str, Any]) -> str:
    return json.dumps(dict(params), sort_keys=True, separators=(",", ":"))


def cell_key(sequence: str, sensor: str, pipeline: str, params_json: str) -> str:
    digest = hashlib.sha1(f"{sequence}\n{sensor}\n{pipeline}\n{params_json}".encode()).hexdigest()[:10]
    return f"{_short(sequence)}__{_slug(sensor)}__{_slug(pipeline)}__{digest}"


def bag_resource(sequence: str) -> str:
    return f"bag-{_short(sequence)}"


def _short(sequence: str) -> str:
    return _slug(Path(sequence).stem if _is_path(sequence) else sequence)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def _is_path(text: str) -> bool:
    return "/" in text or text.endswith(BAG_SUFFIXES)


@dataclass(frozen=True)
class PipelineEntry:
    name: str
    label: str
    params: dict[str, Any]
    sweep: dict[str, list[Any]]

    def settings(self) -> list[tuple[str, dict[str, Any]]]:
        """(label, params) per combination of the sweep (one, without a sweep)."""
        if not self.sweep:
            return [(self.label, dict(self.params))]
        keys = list(self.sweep)
        out = []
        for values in itertools.product(*(self.sweep[k] for k in keys)):
            combo = dict(zip(keys, values, strict=True))
            tag = ",".join(f"{k}={v}" for k, v in combo.items())
            out.append((f"{self.label}[{tag}]", {**self.params, **combo}))
        return out


@dataclass(frozen=True)
class BenchmarkConfig:
    sequences: tuple[str, ...]
    sensors: tuple[str, ...]
    pipelines: tuple[PipelineEntry, ...]
    retries: int = 2
    timeout_s: float = 7200.0
    locality: Literal["shared", "resources"] = "shared"
    source: str = "<config>"
    node: Any = field(default=None, compare=False, repr=False)  # the YAML node tree: line numbers for errors

    @classmethod
    def load(cls, path: Path) -> BenchmarkConfig:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise BenchmarkError(f"{path}: cannot read the config: {exc.strerror or exc}") from None
        return cls.parse(text, str(path))

    @classmethod
    def parse(cls, text: str, source: str = "<config>") -> BenchmarkConfig:
        import yaml

        try:
            node = yaml.compose(text)
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
            raise BenchmarkError(f"{where}: invalid YAML: {getattr(exc, 'problem', exc)}") from None
        return _Parser(source, node).config(data)


@dataclass
class _Parser:
    """Builds the config; every error names the file, the line and the accepted values."""

    source: str
    root: Any  # the yaml node tree, for line numbers

    def fail(self, path: tuple[Any, ...], message: str) -> BenchmarkError:
        return BenchmarkError(f"{self.source}:{self._line(path)}: {message}")

    def _line(self, path: tuple[Any, ...]) -> int:
        """1-based line of the node at `path` (keys and list indices), or of its deepest existing parent."""
        node, line = self.root, 1
        for part in path:
            if node is None or not isinstance(getattr(node, "value", None), list):
                break
            items = node.value
            if isinstance(part, int) and part < len(items) and not isinstance(items[part], tuple):
                node = items[part]
            else:
                node = next((v for k, v in items if isinstance(k.value, str) and k.value == part), None)
            line = node.start_mark.line + 1 if node is not None else line
        return line

    def config(self, data: Any) -> BenchmarkConfig:
        if not isinstance(data, dict):
            raise self.fail((), "the config must be a mapping with sequences, sensors and pipelines")
        unknown = [k for k in data if k not in TOP_KEYS]
        if unknown:
            raise self.fail((unknown[0],), f"unknown key {unknown[0]!r}; accepted: {', '.join(TOP_KEYS)}")
        for key in ("sequences", "sensors", "pipelines"):
            value = data.get(key)
            if not isinstance(value, list) or not value:
                raise self.fail((key,), f"{key!r} must be a non-empty list")
        entries = tuple(self.entry(i, e) for i, e in enumerate(data["pipelines"]))
        locality = data.get("locality", "shared")
        if locality not in ("shared", "resources"):
            raise self.fail(("locality",), f"locality {locality!r}; accepted: shared, resources")
        retries, timeout = data.get("retries", 2), data.get("timeout_s", 7200.0)
        if not isinstance(retries, int) or retries < 0:
            raise self.fail(("retries",), f"retries must be a whole number >= 0, got {retries!r}")
        if not isinstance(timeout, (int, float)) or timeout <= 0:
            raise self.fail(("timeout_s",), f"timeout_s must be a positive number, got {timeout!r}")
        return BenchmarkConfig(tuple(str(s) for s in data["sequences"]), tuple(str(s) for s in data["sensors"]),
                               entries, retries, float(timeout), locality, self.source, self.root)

    def entry(self, i: int, raw: Any) -> PipelineEntry:
        where = ("pipelines", i)
        if isinstance(raw, str):
            return PipelineEntry(raw, raw, {}, {})
        if not isinstance(raw, dict) or "name" not in raw:
            raise self.fail(where, "a pipeline is a name or a mapping with 'name' (and label, params, sweep)")
        unknown = [k for k in raw if k not in ENTRY_KEYS]
        if unknown:
            raise self.fail(where, f"unknown key {unknown[0]!r} in pipeline {raw['name']!r}; "
                                   f"accepted: {', '.join(ENTRY_KEYS)}")
        params, sweep = raw.get("params") or {}, raw.get("sweep") or {}
        if not isinstance(params, dict) or not isinstance(sweep, dict):
            raise self.fail(where, "params and sweep must be mappings")
        for key, values in sweep.items():
            if not isinstance(values, list) or not values:
                raise self.fail(where, f"sweep {key!r} must be a non-empty list of values, got {values!r}")
        return PipelineEntry(str(raw["name"]), str(raw.get("label") or raw["name"]), dict(params),
                             {str(k): list(v) for k, v in sweep.items()})


def expand(config: BenchmarkConfig, located: Located, pipelines: PipelineLookup,
           advertised: Iterable[str] | None = None) -> list[Cell]:
    """Check every name of the config against what exists, then the cells in config order.
    `advertised`: the worker resources of the cluster (needed when locality is 'resources')."""
    parser = _Parser(config.source, config.node)
    bags = _resolve_sequences(config, located, parser, set(advertised or ()))
    for i, sensor in enumerate(config.sensors):
        if sensor not in located.sensors:
            raise parser.fail(("sensors", i), f"unknown sensor {sensor!r}; accepted (manifest keys): "
                                              f"{', '.join(located.sensors)}")
    settings: list[tuple[PipelineEntry, str, dict[str, Any]]] = []
    for i, entry in enumerate(config.pipelines):
        try:
            info = pipelines(entry.name)
        except LidarbenchError as exc:
            raise parser.fail(("pipelines", i), str(exc)) from None
        defaults = dict(info.default_params)
        for key in [*entry.params, *entry.sweep]:
            if key not in defaults:
                raise parser.fail(("pipelines", i), f"unknown parameter {key!r} of pipeline {entry.name!r}; "
                                                    f"accepted: {', '.join(defaults) or '(none)'}")
        for key, value in [*entry.params.items(), *((k, v) for k, vs in entry.sweep.items() for v in vs)]:
            if not _same_kind(defaults[key], value):
                raise parser.fail(("pipelines", i), f"parameter {key!r} of pipeline {entry.name!r} takes a "
                                                    f"{type(defaults[key]).__name__} (default {defaults[key]!r}), "
                                                    f"not {value!r}")
        for sensor in config.sensors:
            reason = info.refusal(sensor)
            if reason:
                raise parser.fail(("pipelines", i), f"pipeline {entry.name!r} cannot run on {sensor}: {reason}")
        settings += [(entry, label, params) for label, params in entry.settings()]
    cells = [Cell(seq, str(bags[seq]), sensor, entry.name, label, params)
             for seq in config.sequences for sensor in config.sensors for entry, label, params in settings]
    seen: dict[str, Cell] = {}
    for cell in cells:
        if cell.key in seen:
            raise BenchmarkError(f"{config.source}: the cell {cell.sequence} x {cell.sensor} x {cell.label} repeats "
                                 f"{seen[cell.key].label} (same pipeline and parameters)")
        seen[cell.key] = cell
    return cells


def _same_kind(default: Any, value: Any) -> bool:
    """A value fits a parameter whose default is `default` (None defaults take a number or None)."""
    if default is None:
        return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool))
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, (int, float)):  # None too: a numeric setting may be optional ("off")
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        return value is None or (number and (isinstance(default, float) or isinstance(value, int)))
    return isinstance(value, type(default))


def _resolve_sequences(config: BenchmarkConfig, located: Located, parser: _Parser,
                       advertised: set[str]) -> dict[str, Path]:
    known = located.sequence_bags()
    out: dict[str, Path] = {}
    for i, seq in enumerate(config.sequences):
        if config.locality == "resources" and bag_resource(seq) not in advertised:
            have = ", ".join(sorted(r for r in advertised if r.startswith("bag-"))) or "none"
            raise parser.fail(("sequences", i), f"no worker holds sequence {seq!r} (resource {bag_resource(seq)}); "
                                                f"the cluster's workers advertise: {have}")
        if _is_path(seq):
            path = Path(seq).expanduser().resolve()
            if not path.exists() and config.locality == "shared":
                raise parser.fail(("sequences", i), f"bag {seq} does not exist")
            out[seq] = path
        elif seq in known:
            out[seq] = known[seq].resolve()
        elif config.locality == "resources":
            out[seq] = (located.data_dir / "sequences" / seq).resolve()  # the node holding it resolves the bag
        else:
            listed = ", ".join(known) or f"none (no bags under {located.data_dir / 'sequences'})"
            raise parser.fail(("sequences", i), f"unknown sequence {seq!r}; the data directory has: {listed} "
                                                "(or give a bag path)")
    return out
