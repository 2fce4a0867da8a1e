"""The one loader of every dataclass config (MapConfig, NdtConfig, GroundTruthConfig, SimConfig, ...).

`load_config(cls, source, overrides)` builds `cls` from a mapping or a JSON file, then applies overrides (the
flags a user passed); nested dataclasses start from their field's default instance, so a section that names
one key keeps the rest of that default. Values are checked against the field's annotation and an unknown key
is a ConfigError naming it and the accepted ones; a default lives only in its dataclass."""

from __future__ import annotations

import dataclasses
import enum
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from lidarbench.pipeline.errors import ConfigError

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class Where:
    """Where a value came from, for messages: the file (or "config") and the key path inside it."""

    origin: str
    keys: tuple[str, ...] = ()

    def child(self, key: str) -> Where:
        return Where(self.origin, (*self.keys, key))

    def __str__(self) -> str:
        return f"{self.origin}: {'.'.join(self.keys)}" if self.keys else self.origin


def load_config(cls: type[T], source: Mapping[str, Any] | str | Path | None = None,
                overrides: Mapping[str, Any] | None = None, *, where: str | None = None) -> T:
    """`cls` from `source` (a mapping, a JSON file's path, or None for the defaults) with `overrides` on top.
    Override keys may be dotted ("fill.enabled") or nested mappings. `where` names the source in messages
    (default: the file, else "config")."""
    if isinstance(source, str | Path):
        data = read_json(Path(source))
        where = where or str(source)
    else:
        data = dict(source or {})
    origin = Where(where or "config")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{origin}: expected a JSON object of settings, got {type(data).__name__}")
    merged = merge(dict(data), nest(overrides or {}))
    return build(cls, merged, origin)


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") from None


def config_dict(config: Any) -> dict[str, Any]:
    """Plain JSON-ready data of a config (enums by value, paths and tuples as str and lists), which
    `load_config` reads back to an equal config."""
    return _plain(config)


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """{"a.b": 1, "c": 2} -> {"a": {"b": 1}, "c": 2}."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = nest(value) if isinstance(value, Mapping) else value
    return out


def merge(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), Mapping):
            base[key] = merge(dict(base[key]), value)
        else:
            base[key] = value
    return base


def build(cls: type[T], data: Mapping[str, Any], where: Where, base: T | None = None) -> T:
    """`cls` from `data` over `base` (default: `cls()`), each value checked against its annotation."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected an object of {cls.__name__} settings, got {_shown(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        names = ", ".join(repr(k) for k in unknown)
        raise ConfigError(f"{where}: unknown setting {names}; {cls.__name__} accepts: {', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    values = {name: getattr(base, name) for name in fields} if base is not None else _defaults(fields.values())
    missing = [name for name in fields if name not in values and name not in data]
    if missing:
        raise ConfigError(f"{where}: missing setting {', '.join(repr(m) for m in missing)} of {cls.__name__}")
    for name, value in data.items():
        values[name] = _convert(hints[name], value, where.child(name), values.get(name))
    try:
        return cls(**values)
    except ConfigError as exc:  # a __post_init__ check on the combination of values
        raise ConfigError(f"{where}: {exc}") from None


def _defaults(fields: typing.Iterable[dataclasses.Field]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields:
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _convert(hint: Any, value: Any, where: Where, default: Any) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:  # X | None: X's own message
            return _convert(options[0], value, where, default)
        for option in options:
            try:
                return _convert(option, value, where, default)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {' or '.join(_name(a) for a in args)}, got {_shown(value)}")
    if origin is typing.Literal:
        if value in args:
            return value
        raise ConfigError(f"{where}: expected one of {', '.join(repr(a) for a in args)}, got {_shown(value)}")
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint):
            return value
        return build(hint, value, where, default if isinstance(default, hint) else None)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in hint)
            raise ConfigError(f"{where}: expected one of {choices}, got {_shown(value)}") from None
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {_shown(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, where.child(str(i)), None) for i, v in enumerate(value))
        if args and len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, where.child(str(i)), None) for i, (a, v) in pairs)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected an object, got {_shown(value)}")
        key_hint, value_hint = args or (Any, Any)
        return {_convert(key_hint, k, where, None): _convert(value_hint, v, where.child(str(k)), None)
                for k, v in value.items()}
    return _scalar(hint, value, where)


def _scalar(hint: Any, value: Any, where: Where) -> Any:
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is Path:
        if isinstance(value, str | Path):
            return Path(value)
    elif hint is type(None):
        if value is None:
            return None
    elif isinstance(hint, type):  # any other class (e.g. a numpy array): an instance of it, given in code
        if isinstance(value, hint):
            return value
    else:
        raise TypeError(f"{where}: load_config cannot check values of type {hint!r}")  # a config we wrote
    raise ConfigError(f"{where}: expected {_name(hint)}, got {_shown(value)}")


def _name(hint: Any) -> str:
    return "null" if hint is type(None) else getattr(hint, "__name__", str(hint))


def _shown(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    return value
