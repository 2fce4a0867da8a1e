"""The parameters of each job kind as a pydantic model: the jobs page generates its form from the model
(names, types, defaults, help), and the inputs a job needs on disk are checked before it is queued, so a job
that cannot start is refused at submit (4xx with the reason) instead of failing in a worker."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from lidarbench.server.catalog import local_artifacts
from pydantic import BaseModel, ConfigDict, Field, ValidationError


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)


class ScoreParams(_Params):
    submission_id: int | None = Field(None, ge=1, description="re-score this submission; empty: every submission "
                                      "of the chosen sequence")


class BagParams(_Params):
    bag: str | None = Field(None, description="bag file, relative to the sequence folder; empty: the newest bag "
                            "found there")
    config: dict[str, Any] = Field(default_factory=dict, description="configuration overrides as a JSON object "
                                   "(empty: the defaults)")


class GroundtruthParams(BagParams):
    chunk_scans: int | None = Field(None, ge=0, le=10**7, description="with `serve --scheduler`: split the NDT of "
                                    "a sequence longer than this many scans into chunks run across the cluster "
                                    "(0: one piece; empty: 600)")


class LocalizeParams(_Params):
    bag: str | None = Field(None, description="bag file, relative to the sequence folder; empty: the newest")
    map: str | None = Field(None, description="built map (.pcd/.ply), relative to the sequence folder; empty: the "
                            "newest (run build-map first)")
    sensor: str = Field("OS0", description="lidar whose scans are localised")
    initial: Literal["map-origin", "bag"] = Field("map-origin", description="initial pose: the map's origin, or "
                                                  "the bag's first pose")
    ndt: dict[str, Any] = Field(default_factory=dict, description="NDT settings overrides as a JSON object")


class BaselineParams(_Params):
    pipeline: str = Field(description="SLAM pipeline name (`lidarbench pipelines` lists them)")
    sensor: str = Field("OS0", description="lidar the pipeline runs on")
    parameters: dict[str, Any] = Field(default_factory=dict, description="pipeline parameter overrides (JSON)")
    bag: str | None = Field(None, description="bag file, relative to the sequence folder; empty: the newest")
    imu: str | None = Field(None, description="IMU to feed (empty: the pipeline's default)")
    start: float | None = Field(None, ge=0, description="seconds into the bag to start at")
    duration: float | None = Field(None, gt=0, description="seconds of the bag to run (empty: all)")
    timeout_s: float | None = Field(None, gt=0, description="stop the run after this many seconds")


class GenericParams(_Params):
    """A site's own job kind: its parameters as one JSON object."""


PARAMS: dict[str, type[_Params]] = {
    "score": ScoreParams, "build-map": BagParams, "groundtruth": GroundtruthParams, "calibrate": BagParams,
    "localize": LocalizeParams, "baseline": BaselineParams,
}
NEEDS_BAG = ("build-map", "groundtruth", "calibrate", "localize", "baseline")


class ParamsError(ValueError):
    """Form values that do not make the kind's parameters, keyed by field."""

    def __init__(self, fields: dict[str, str]) -> None:
        self.fields = fields
        super().__init__("; ".join(f"{k}: {v}" for k, v in fields.items()))


def params_model(kind: str) -> type[_Params] | None:
    """The kind's model; None for a kind without one (its parameters are a JSON object)."""
    return PARAMS.get(kind)


def form_fields(model: type[BaseModel]) -> list[dict[str, Any]]:
    """What the page needs to draw one input per parameter."""
    out = []
    for name, info in model.model_fields.items():
        annotation = str(info.annotation)
        kind = ("json" if "dict" in annotation else "int" if "int" in annotation else
                "number" if "float" in annotation else "choice" if "Literal" in annotation else "text")
        choices = list(getattr(info.annotation, "__args__", ())) if kind == "choice" else []
        default = None if info.is_required() else info.get_default(call_default_factory=True)
        out.append({"name": name, "kind": kind, "choices": choices, "required": info.is_required(),
                    "default": json.dumps(default) if kind == "json" else ("" if default is None else default),
                    "help": info.description or ""})
    return out


def params_from_form(kind: str, values: Mapping[str, str]) -> dict[str, Any]:
    """The job's params from the form's `param.<name>` fields (empty = the default); ParamsError naming each
    bad field."""
    model = params_model(kind)
    if model is None:
        return _json_object("params", values.get("params") or "{}")
    data: dict[str, Any] = {}
    errors: dict[str, str] = {}
    for field in form_fields(model):
        raw = (values.get(f"param.{field['name']}") or "").strip()
        if not raw:
            continue
        try:
            data[field["name"]] = _json_object(field["name"], raw) if field["kind"] == "json" else raw
        except ParamsError as e:
            errors.update(e.fields)
    if errors:
        raise ParamsError(errors)
    try:
        return model.model_validate(data).model_dump(exclude_none=True, exclude_defaults=True)
    except ValidationError as e:
        raise ParamsError({str(err["loc"][0]) if err.get("loc") else "params":
                           str(err.get("msg", "invalid")) for err in e.errors()}) from None


def _json_object(name: str, text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ParamsError({name: f"not JSON (line {e.lineno}, column {e.colno}: {e.msg})"}) from None
    if not isinstance(value, dict):
        raise ParamsError({name: "must be a JSON object, e.g. {\"key\": 1}"})
    return value


def missing_inputs(kind: str, sequence: str | None, params: Mapping[str, Any], data_dir: Path) -> str | None:
    """Why the job cannot start for lack of files (None when its inputs are there)."""
    if kind not in NEEDS_BAG or sequence is None:
        return None
    root = data_dir / "sequences" / sequence
    found = local_artifacts(data_dir, sequence)
    for key, listed, what, hint in (
            ("bag", found.bags, "bag (.bag, .db3, .mcap)", f"`lidarbench fetch {sequence}` or `lidarbench simulate`"),
            ("map", found.maps, "built map (.pcd, .ply)", "run a build-map job first")):
        if key == "map" and kind != "localize":
            continue
        named = params.get(key)
        if named:
            path = Path(str(named)) if Path(str(named)).is_absolute() else root / str(named)
            if not path.exists():
                return f"{kind} on {sequence}: {key} {named!r} does not exist under {root}"
        elif not listed:
            return f"{kind} needs a {what} of {sequence}, and {root} has none; {hint}, or name one in '{key}'"
    return None
