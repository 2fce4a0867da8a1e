"""Pydantic request/response schemas of the JSON API (the SQLAlchemy models are in server.models)."""

from __future__ import annotations

import unicodedata
from datetime import datetime, timezone
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictBool, field_validator

Frame = Literal["sensor", "base_link"]
Environment = Literal["indoor", "forest", "road"]
Modality = Literal["spinning", "solid-state"]
Order = Literal["asc", "desc"]

# Unicode categories no name or link needs: control characters (NUL breaks PostgreSQL text, ESC starts terminal
# escapes, CR/LF forge lines in logs and CSV exports), line/paragraph separators and lone surrogates (which
# cannot be stored as UTF-8); and the bidirectional overrides that make a name render as another one.
REFUSED_CATEGORIES = {"Cc": "a control character", "Zl": "a line separator", "Zp": "a paragraph separator",
                      "Cs": "a lone surrogate"}
BIDI_CONTROLS = set("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def text_problem(value: str) -> str | None:
    """Why a text field cannot be stored as given, or None."""
    for i, char in enumerate(value):
        what = REFUSED_CATEGORIES.get(unicodedata.category(char))
        if what is None and char in BIDI_CONTROLS:
            what = "a bidirectional override"
        if what is not None:
            return f"contains {what} (U+{ord(char):04X}) at position {i + 1}; use printable text only"
    return None


def _plain_text(value: str | None) -> str | None:
    problem = text_problem(value) if value else None
    if problem:
        raise ValueError(problem)
    return value


def _utc(value: datetime) -> datetime:
    """Stored times are naive UTC; the API sends them as RFC 3339 with the UTC offset."""
    return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


PlainText = Annotated[str, AfterValidator(_plain_text)]
UtcDatetime = Annotated[datetime, AfterValidator(_utc)]


def _http_url(value: str | None) -> str | None:
    if value and not value.startswith(("http://", "https://")):
        raise ValueError("must be an http:// or https:// link")
    return value or None


class ErrorOut(BaseModel):
    """Every 4xx body, validation errors (422) included."""

    detail: str = Field(description="what went wrong and what to do about it")
    errors: list[dict[str, Any]] = Field(default_factory=list, description="per-field problems (field, message) "
                                         "or per-line problems of a file (line, column, severity, message, text)")


ERROR_TEXT = {
    400: "the request body cannot be parsed (e.g. a broken multipart form)",
    401: "no valid API token (send `Authorization: Bearer <token>`)",
    403: "not allowed: not the owner or not an admin, hidden ground truth, or a cookie-authenticated change "
         "from another origin",
    404: "no such sequence, submission or job",
    409: "not possible in the current state (e.g. the sequence has no ground truth, the job has finished)",
    413: "the upload is larger than the server's limit",
    422: "invalid parameters, form fields or file (the errors name the field or the file's line)",
    429: "too many requests: the daily submission limit, or too many invalid tokens (see Retry-After)",
}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for the error statuses a route can send, all with the ErrorOut body."""
    out: dict[int | str, dict[str, Any]] = {}
    for code in codes:
        entry: dict[str, Any] = {"model": ErrorOut, "description": ERROR_TEXT[code]}
        if code == 429:
            entry["headers"] = {"Retry-After": {"description": "seconds to wait (after invalid tokens)",
                                                "schema": {"type": "integer"}}}
        out[code] = entry
    return out


class SubmissionMeta(BaseModel):
    """The form fields of an upload (everything but the file)."""

    model_config = ConfigDict(str_strip_whitespace=True)

    sequence: PlainText = Field(min_length=1, max_length=40, description="sequence name, e.g. Indoor06")
    method: PlainText = Field(min_length=1, max_length=80,
                              description="method name as it should appear in the ranking")
    sensor: PlainText = Field(min_length=1, max_length=16, description="lidar the trajectory was computed from "
                              "(OS0, OS1, Velo, Avia, Hori)")
    frame: Frame = Field("sensor", description="frame the poses describe: 'sensor' (the lidar's own frame; the "
                         "server applies the sensor->base_link extrinsic) or 'base_link'")
    format: PlainText | None = Field(None, max_length=32, description="file format; empty = detect")
    paper_url: PlainText | None = Field(None, max_length=500)
    code_url: PlainText | None = Field(None, max_length=500)
    cpu_percent: float | None = Field(None, ge=0, le=10000, description="self-reported CPU, % of one core")
    ram_mb: float | None = Field(None, ge=0, le=1e7, description="self-reported RAM in MB")
    pose_rate_hz: float | None = Field(None, ge=0, le=1e5, description="self-reported pose output rate")
    platform: PlainText | None = Field(None, max_length=80, description="e.g. Intel PC, AGX MAX, NX 15W")

    @field_validator("paper_url", "code_url")
    @classmethod
    def _urls(cls, value: str | None) -> str | None:
        return _http_url(value)

    @field_validator("format", "platform")
    @classmethod
    def _empty_is_none(cls, value: str | None) -> str | None:
        return value or None


MeasuredNumber = Annotated[float, Field(ge=0, le=1e7, allow_inf_nan=False)]
PlatformValue = Annotated[str, Field(max_length=200)] | int | float | None


class MeasuredRunIn(BaseModel):
    """A pipeline run lidarbench measured itself elsewhere (a `lidarbench benchmark` cell on a cluster), posted by
    an admin: scored like an upload and stored with origin 'measured', its resources as measured by that run."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)

    sequence: PlainText = Field(min_length=1, max_length=40, description="sequence name, e.g. Indoor06")
    sensor: PlainText = Field(min_length=1, max_length=16, description="lidar the pipeline ran on (OS0, ...)")
    pipeline: PlainText = Field(min_length=1, max_length=60, description="pipeline name (lidarbench pipelines)")
    version: PlainText = Field("", max_length=40, description="the pipeline package's version")
    label: PlainText | None = Field(None, max_length=60, description="the benchmark's label of this setting; "
                                    "the ranking's method name is '<label or pipeline> <version>'")
    params: dict[str, Any] = Field(default_factory=dict, max_length=64,
                                   description="the pipeline's parameters as run (defaults and overrides)")
    trajectory: str = Field(min_length=1, description="the trajectory as TUM text (stamp x y z qx qy qz qw), "
                            "poses of the lidar's own frame")
    cpu_percent: MeasuredNumber | None = Field(None, description="mean CPU over the run, % of one core")
    rss_peak_mb: MeasuredNumber | None = Field(None, description="peak resident memory of the pipeline, MB")
    pose_rate_hz: MeasuredNumber | None = Field(None, description="poses per second of wall time")
    wall_s: MeasuredNumber | None = Field(None, description="wall time of the run, s")
    node: PlainText = Field("", max_length=200, description="the Dask worker (or host) the run was measured on")
    platform: dict[str, PlatformValue] = Field(default_factory=dict, max_length=16,
                                               description="cpu, logical_cores, ram_gb, os of that node")

    @field_validator("params", "platform")
    @classmethod
    def _finite_json(cls, value: dict[str, Any]) -> dict[str, Any]:
        """Stored and served as JSON, which has no NaN or infinity (Python's parser accepts them)."""
        import json

        try:
            json.dumps(value, allow_nan=False)
        except ValueError:
            raise ValueError("must not contain NaN or infinite numbers") from None
        return value


class SubmissionPatch(BaseModel):
    """Editable after upload (the file and its score are not)."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)

    method: PlainText | None = Field(None, min_length=1, max_length=80)
    paper_url: PlainText | None = Field(None, max_length=500)
    code_url: PlainText | None = Field(None, max_length=500)
    cpu_percent: float | None = Field(None, ge=0, le=10000)
    ram_mb: float | None = Field(None, ge=0, le=1e7)
    pose_rate_hz: float | None = Field(None, ge=0, le=1e5)
    platform: PlainText | None = Field(None, max_length=80)

    @field_validator("paper_url", "code_url")
    @classmethod
    def _urls(cls, value: str | None) -> str | None:
        return _http_url(value)


class SubmissionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    user: str
    sequence: str
    method: str
    sensor: str
    frame: str
    filename: str
    format: str
    status: str
    gt_file: str | None
    ape_mean: float | None
    ape_std: float | None
    ape_rmse: float | None
    coverage: float | None
    matched: int | None
    diverged: bool
    diverged_reason: str | None
    paper_url: str | None
    code_url: str | None
    cpu_percent: float | None
    ram_mb: float | None
    pose_rate_hz: float | None
    platform: str | None
    origin: str = Field("user", description="'user' (uploaded; resources self-reported) or 'measured' (a baseline "
                        "job ran the pipeline here; resources measured)")
    run: dict[str, Any] | None = Field(None, description="measured rows: the pipeline, version, parameters, "
                                       "sensor, measured resources, platform and job that produced it")
    job_url: str | None = None
    warnings: list[str]
    created_at: UtcDatetime
    page_url: str
    viewer_url: str | None


class TwinOut(BaseModel):
    """What a digital-twin sequence was simulated with (its *.sim.json). For a twin whose ground truth is hidden
    only what cannot regenerate the truth is sent: no seeds, config, file names (they carry the seed) or path
    length (`redacted`: true)."""

    scene: str
    scene_seed: int | None
    seed: int | None
    sensors: list[str]
    resolution: str | None
    extrinsics: str = Field(description="published, nominal or perturbed: the extrinsics the twin used")
    mocap: bool
    gnss: bool
    path_length_m: float | None
    summary: str
    files: dict[str, str] = Field(description="bag, trajectory (ground truth), mesh, extrinsics, config: file "
                                  "names in the sequence folder (empty when redacted)")
    config: dict[str, Any] | None = Field(description="the full SimConfig (lidarbench simulate can repeat the "
                                          "run); null when redacted")
    redacted: bool = False


class SequenceOut(BaseModel):
    name: str
    release: str = Field(description="previous or enhanced (the dataset's releases), or 'digital twin'")
    environment: str
    description: str
    duration_s: float
    ground_truth_kind: str
    scorable: bool
    hidden_ground_truth: bool
    bags: list[str]
    maps: list[str]
    generated_ground_truth: list[str]
    calibration: list[str]
    digital_twin: bool = False
    twin: TwinOut | None = None


class SequencePatch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    hidden_ground_truth: StrictBool


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: PlainText = Field(max_length=32, description="score, build-map, localize, groundtruth, calibrate "
                            "(GET /api/jobs/kinds)")
    sequence: PlainText | None = Field(None, max_length=40)
    params: dict[str, Any] = Field(default_factory=dict)


class JobOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    kind: str
    sequence: str | None
    params: dict[str, Any]
    status: str
    progress: float
    stage: str | None
    message: str | None
    log_tail: str = Field(description="the job's last log lines (admins only; empty for others)")
    error: str | None
    result: dict[str, Any] | None = Field(description="what the job produced (admins only)")
    artifacts_dir: str | None = Field(description="server folder of the job's outputs (admins only)")
    rerun_of: int | None
    cancel_requested: bool
    pid: int | None = Field(description="worker process id while it runs (admins only)")
    created_at: UtcDatetime
    started_at: UtcDatetime | None
    finished_at: UtcDatetime | None


class JobKindOut(BaseModel):
    name: str
    description: str
    needs_sequence: bool
    available: bool
    unavailable_reason: str | None


class UserOut(BaseModel):
    id: int
    name: str
    is_admin: bool
    submissions_today: int
    daily_limit: int


def _blank_is_none(value: object) -> object:
    return None if value == "" else value


class LeaderboardParams(BaseModel):
    """The leaderboard's query, shared by GET /api/leaderboard's types and the HTML page's plain GET form
    (a form sends "" for "all", which means not given)."""

    sequence: str = Field("overall", description="a sequence name, or 'overall'")
    environment: Environment | None = None
    modality: Modality | None = None
    sort: str = "rank"
    order: Order = "asc"
    platform: str = Field("Intel PC", description="Table IV platform for the published resource figures")

    @field_validator("environment", "modality", mode="before")
    @classmethod
    def _blank(cls, value: object) -> object:
        return _blank_is_none(value)


class LeaderboardRowOut(BaseModel):
    method: str
    sensor: str
    modality: str
    source: str = Field(description="'published' (the paper's Table III/IV) or 'submission'")
    origin: str = Field("user", description="where the figures come from: 'published' (the paper), 'user' "
                        "(uploaded; resources self-reported) or 'measured' (run by lidarbench)")
    rank: int | None = Field(None, description="stable rank; None when the row does not cover the benchmark set "
                             "(overall) or diverged")
    covered_label: str | None = Field(None, description="'n of N sequences' for an unranked overall row")
    user: str | None
    sequences: int
    diverged: int
    low_coverage: bool = False
    ape_mean: float | None
    ape_std: float | None
    ape_rmse: float | None
    rpe_mean: float | None = Field(None, description="RPE translation over 1 m of path (m)")
    kitti_t_percent: float | None = Field(None, description="KITTI segment metric, translation (%)")
    per_sequence: dict[str, float | None] = Field(default_factory=dict, description="overall: APE mean per "
                                                  "sequence (null: diverged)")
    coverage: float | None
    cpu_percent: float | None
    ram_mb: float | None
    pose_rate_hz: float | None
    resources_origin: str | None = Field(None, description="'published', 'self-reported' or 'measured'")
    platform: str | None
    submission_id: int | None
    page_url: str | None
    viewer_url: str | None
    bold: list[str]


class LeaderboardOut(BaseModel):
    sequence: str
    environment: str | None
    modality: str | None
    sort: str
    order: str
    sequences: list[str]
    digital_twin: bool = Field(False, description="the ranked sequence is a local digital twin")
    sequence_environment: str | None = Field(None, description="environment of the ranked sequence")
    twins: list[str] = Field(default_factory=list, description="digital-twin sequences: ranked per sequence "
                             "only, never in the overall ranking (simulated scores stay out of the dataset's means)")
    rows: list[LeaderboardRowOut]
