"""What the viewer reads from disk and from the server's database, as plain data.

The viewer shares no code with server/: it reads the data directory (`<data>/sequences/<Name>/`:
bags, built maps, generated ground truth, calibration.json) and the `submissions` table through
SQLAlchemy Core on the same database URL. Columns used: submissions.id, sequence, method, sensor,
frame, filename, format, raw, status, ape_mean, ape_std, ape_rmse, coverage, deleted_at, user_id;
users.id, name; sequence_settings.name, hidden_ground_truth."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lidarbench.pipeline.manifest import Manifest, load_manifest

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
MAP_SUFFIXES = (".pcd", ".ply")
GT_PATTERNS = ("groundtruth*.tum", "ground_truth*.tum", "gt*.tum", "*truth*.tum", "*.base_link.tum")
NOT_MAPS = (".scene.ply",)  # the digital twin's scene mesh is not a built map


@dataclass(frozen=True)
class ViewerSettings:
    """How the viewer is started: by `lidarbench view` or by `lidarbench serve` (start_viewer)."""

    data_dir: Path = Path("var")
    db_url: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    leaderboard_url: str | None = None
    manifest_path: Path | None = None
    # Extra trajectory files to offer in the comparison view, as (label, path).
    trajectories: tuple[tuple[str, Path], ...] = ()
    verbose: bool = False

    @property
    def database_url(self) -> str:
        return self.db_url or f"sqlite:///{(Path(self.data_dir) / 'lidarbench.db').resolve()}"


@dataclass(frozen=True)
class SequenceFiles:
    """The files the viewer can show for one sequence (None/empty when missing)."""

    name: str
    directory: Path | None
    bag: Path | None = None
    map: Path | None = None
    ground_truth: Path | None = None
    calibration: Path | None = None
    extrinsics_json: Path | None = None
    in_manifest: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class SubmissionInfo:
    id: int
    sequence: str
    method: str
    user: str
    sensor: str
    frame: str
    filename: str
    format: str
    status: str
    ape_rmse: float | None
    # The figures the server's leaderboard publishes even for hidden-ground-truth sequences.
    ape_mean: float | None = None
    ape_std: float | None = None
    coverage: float | None = None

    @property
    def label(self) -> str:
        return f"#{self.id} {self.method} ({self.user})"


def _sequence_dirs(data_dir: Path) -> dict[str, Path]:
    root = Path(data_dir) / "sequences"
    if not root.is_dir():
        return {}
    return {p.name.lower(): p for p in sorted(root.iterdir()) if p.is_dir()}


def sequence_names(settings: ViewerSettings, manifest: Manifest | None = None) -> list[str]:
    """Sequences on disk first (what can be browsed), then the rest of the manifest's."""
    manifest = manifest or load_manifest(settings.manifest_path)
    on_disk = [p.name for p in _sequence_dirs(settings.data_dir).values()]
    known = {n.lower() for n in on_disk}
    return on_disk + [s.name for s in manifest.sequences if s.name.lower() not in known]


def _first(paths: list[Path]) -> Path | None:
    return sorted(paths, key=lambda p: (len(p.parts), str(p)))[0] if paths else None


def find_bag(directory: Path) -> Path | None:
    """A ROS1 .bag file, or a ROS2 bag (a folder with metadata.yaml, or a lone .mcap/.db3)."""
    ros2 = [p.parent for p in directory.rglob("metadata.yaml")]
    if ros2:
        return _first(ros2)
    return _first([p for p in directory.rglob("*") if p.suffix in BAG_SUFFIXES and p.is_file()])


def find_map(directory: Path) -> Path | None:
    """The built ground-truth map: prefer a name with "map" in it, then any .pcd/.ply."""
    clouds = [p for p in directory.rglob("*") if p.suffix.lower() in MAP_SUFFIXES and p.is_file()
              and not p.name.endswith(NOT_MAPS)]
    named = [p for p in clouds if "map" in p.name.lower()]
    return _first(named or clouds)


def find_ground_truth(directory: Path | None, name: str, manifest: Manifest) -> Path | None:
    """Generated ground truth under the sequence folder, else the shipped TIERS file."""
    if directory is not None:
        for pattern in GT_PATTERNS:
            hits = list(directory.rglob(pattern))
            if hits:
                return _first(hits)
    try:
        seq = manifest.sequence(name)
    except KeyError:
        return None
    files = seq.ground_truth.files
    return manifest.resolve(files[0].path) if files else None


def sequence_files(settings: ViewerSettings, name: str, manifest: Manifest | None = None) -> SequenceFiles:
    manifest = manifest or load_manifest(settings.manifest_path)
    directory = _sequence_dirs(settings.data_dir).get(name.lower())
    try:
        manifest.sequence(name)
        in_manifest = True
    except KeyError:
        in_manifest = False
    if directory is None:
        gt = find_ground_truth(None, name, manifest)
        return SequenceFiles(name, None, ground_truth=gt, in_manifest=in_manifest,
                             notes=(f"no folder {Path(settings.data_dir) / 'sequences' / name}",))
    calib = sorted(directory.rglob("calibration.json"), key=lambda p: p.stat().st_mtime)
    extr = [p for p in directory.rglob("*extrinsic*.json")]
    return SequenceFiles(
        directory.name, directory, bag=find_bag(directory), map=find_map(directory),
        ground_truth=find_ground_truth(directory, name, manifest),
        calibration=calib[-1] if calib else None, extrinsics_json=_first(extr), in_manifest=in_manifest,
    )


def _matrix_from_entry(entry: dict) -> np.ndarray:
    from lidarbench.pipeline.geometry import pose_matrix

    if "matrix" in entry:
        return np.array(entry["matrix"], dtype=float).reshape(4, 4)
    q = entry.get("quaternion_xyzw") or entry.get("rotation_xyzw") or entry.get("quaternion")
    return pose_matrix(np.array(entry["translation"], dtype=float), np.array(q, dtype=float))


def read_extrinsics_json(path: Path) -> dict[str, np.ndarray]:
    """Sensor -> 4x4 (sensor -> base_link) from a calibration.json or an extrinsics JSON: a list of
    entries, {"sensors": [...]}, {"extrinsics": [...]} or {sensor: entry}; entries carry "matrix"
    or "translation" + "quaternion_xyzw"."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if isinstance(data, dict):
            for key in ("sensors", "extrinsics"):
                if isinstance(data.get(key), list | dict):
                    data = data[key]
                    break
        if isinstance(data, dict):
            return {str(k): _matrix_from_entry(v) for k, v in data.items() if isinstance(v, dict)}
        return {str(e["sensor"]): _matrix_from_entry(e) for e in data}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: cannot read extrinsics ({exc})") from exc


def read_calibration_residuals(path: Path) -> dict[str, dict]:
    """Sensor -> {"residuals", "residuals_initial", "vs_published"} as stored by the calibration job."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        out = {}
        for s in data.get("sensors", []):
            out[str(s["sensor"])] = {k: s[k] for k in ("residuals", "residuals_initial", "vs_published") if k in s}
        return out
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


# --- the server's database (read only) -------------------------------------------------------------


def _tables():  # noqa: ANN202 - sqlalchemy Table objects
    from sqlalchemy import Column, DateTime, Float, Integer, LargeBinary, MetaData, String, Table

    meta = MetaData()
    users = Table("users", meta, Column("id", Integer, primary_key=True), Column("name", String))
    subs = Table(
        "submissions", meta, Column("id", Integer, primary_key=True), Column("user_id", Integer),
        Column("sequence", String), Column("method", String), Column("sensor", String),
        Column("frame", String), Column("filename", String), Column("format", String),
        Column("raw", LargeBinary), Column("status", String), Column("ape_rmse", Float),
        Column("ape_mean", Float), Column("ape_std", Float), Column("coverage", Float),
        Column("deleted_at", DateTime),
    )
    return users, subs


def _settings_table():  # noqa: ANN202 - sqlalchemy Table
    from sqlalchemy import Boolean, Column, MetaData, String, Table

    return Table("sequence_settings", MetaData(), Column("name", String, primary_key=True),
                 Column("hidden_ground_truth", Boolean))


def _engine(url: str):  # noqa: ANN202
    from sqlalchemy import create_engine

    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).exists():
        return None
    return create_engine(url)


def _info_columns(users, subs) -> tuple:  # noqa: ANN001 - sqlalchemy Tables
    c = subs.c
    return (c.id, c.sequence, c.method, users.c.name, c.sensor, c.frame, c.filename, c.format, c.status,
            c.ape_rmse, c.ape_mean, c.ape_std, c.coverage)


def _info(r) -> SubmissionInfo:  # noqa: ANN001 - a result row of _info_columns (+ extras after)
    return SubmissionInfo(r[0], r[1], r[2], r[3] or "?", r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11], r[12])


def ground_truth_hidden(db_url: str, sequence: str) -> bool:
    """Whether an admin marked the sequence's ground truth hidden (benchmark test set).

    No database, or a database without the sequence_settings table (the server never ran its
    migrations): not hidden. A database that has the table but cannot be read: hidden, so that a
    read failure never shows what the server withholds."""
    from sqlalchemy import func, inspect, select
    from sqlalchemy.exc import SQLAlchemyError

    engine = _engine(db_url)
    if engine is None:
        return False
    table = _settings_table()
    query = select(table.c.hidden_ground_truth).where(func.lower(table.c.name) == sequence.lower())
    try:
        with engine.connect() as conn:
            if not inspect(conn).has_table(table.name):
                return False
            return any(bool(v) for v in conn.execute(query).scalars())
    except SQLAlchemyError:
        return True
    finally:
        engine.dispose()


def list_submissions(db_url: str, sequence: str | None = None) -> list[SubmissionInfo]:
    """Live submissions (not deleted), newest first; [] when the database does not exist yet."""
    from sqlalchemy import func, select
    from sqlalchemy.exc import SQLAlchemyError

    engine = _engine(db_url)
    if engine is None:
        return []
    users, subs = _tables()
    query = (
        select(*_info_columns(users, subs))
        .select_from(subs.outerjoin(users, users.c.id == subs.c.user_id))
        .where(subs.c.deleted_at.is_(None))
        .order_by(subs.c.id.desc())
    )
    if sequence:
        query = query.where(func.lower(subs.c.sequence) == sequence.lower())
    try:
        with engine.connect() as conn:
            rows = conn.execute(query).all()
    except SQLAlchemyError:
        return []
    finally:
        engine.dispose()
    return [_info(r) for r in rows]


def submission_file(db_url: str, submission_id: int) -> tuple[SubmissionInfo, bytes]:
    """The submission's metadata and its raw uploaded trajectory file."""
    from sqlalchemy import select

    engine = _engine(db_url)
    if engine is None:
        raise KeyError(f"no database at {db_url}")
    users, subs = _tables()
    query = (
        select(*_info_columns(users, subs), subs.c.raw)
        .select_from(subs.outerjoin(users, users.c.id == subs.c.user_id))
        .where(subs.c.id == int(submission_id), subs.c.deleted_at.is_(None))
    )
    try:
        with engine.connect() as conn:
            r = conn.execute(query).first()
    finally:
        engine.dispose()
    if r is None:
        raise KeyError(f"no submission #{submission_id}")
    return _info(r), bytes(r[-1])
