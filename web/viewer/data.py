"""What the viewer reads from disk and from the server's database, as plain data.

The viewer shares no code with server/: what a sequence folder (`<data>/sequences/<Name>/`) holds, how a
sequence is scored and how extrinsics are read are pipeline's rules (pipeline.sequence,
pipeline.benchmark.policy, pipeline.calibration.extrinsics), which the server uses too; the `submissions`
table is read through SQLAlchemy Core on the same database URL. Columns used: submissions.id, sequence,
method, sensor, frame, filename, format, raw, status, ape_mean, ape_std, ape_rmse, coverage, deleted_at,
user_id; users.id, name; sequence_settings.name, hidden_ground_truth."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from lidarbench.pipeline.manifest import Manifest, load_manifest
from lidarbench.pipeline.sequence import DataDir, SequenceDir

if TYPE_CHECKING:
    from lidarbench.pipeline.benchmark.policy import Benchmark
    from lidarbench.pipeline.sequence import TwinRun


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
    # Bags opened on their own (`lidarbench view BAG`), any ROS1/ROS2 bag: listed first, named by file.
    bags: tuple[Path, ...] = ()
    verbose: bool = False

    def bag_named(self, name: str) -> Path | None:
        return next((p for p in self.bags if bag_name(p).lower() == name.lower()), None)

    @property
    def database_url(self) -> str:
        return self.db_url or f"sqlite:///{(Path(self.data_dir) / 'lidarbench.db').resolve()}"


def bag_name(path: Path) -> str:
    """A bag's sequence name in the viewer: its file (or ROS2 folder) name without the suffix."""
    return Path(path).stem if Path(path).suffix in (".bag", ".mcap", ".db3") else Path(path).name


@dataclass(frozen=True)
class SequenceFiles:
    """The files the viewer can show for one sequence (None/empty when missing). `ground_truth` is what the
    views draw: generated ground truth of the folder, else the benchmark's; `benchmark` is how the
    leaderboard scores the sequence (None when it cannot be scored), which the Compare view uses."""

    name: str
    directory: Path | None
    bag: Path | None = None
    map: Path | None = None
    ground_truth: Path | None = None
    calibration: Path | None = None
    extrinsics_json: Path | None = None  # the twin run's extrinsics (of a twin sequence)
    in_manifest: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)
    benchmark: Benchmark | None = None
    twin: TwinRun | None = None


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


def sequence_names(settings: ViewerSettings, manifest: Manifest | None = None) -> list[str]:
    """Sequences on disk first (what can be browsed), then the rest of the manifest's."""
    manifest = manifest or load_manifest(settings.manifest_path)
    opened = [bag_name(p) for p in settings.bags]
    on_disk = [f.name for f in DataDir(Path(settings.data_dir)).folders()]
    known = {n.lower() for n in opened + on_disk}
    return opened + on_disk + [s.name for s in manifest.sequences if s.name.lower() not in known]


def sequence_files(settings: ViewerSettings, name: str, manifest: Manifest | None = None) -> SequenceFiles:
    """The sequence's files by pipeline.sequence's rules, and its benchmark by pipeline.benchmark.policy's."""
    from lidarbench.pipeline.benchmark.policy import NotScorable, UnknownSequence, benchmark

    manifest = manifest or load_manifest(settings.manifest_path)
    opened = settings.bag_named(name)
    if opened is not None:  # a bag given on the command line: only what it holds, no benchmark
        return SequenceFiles(name, None, bag=Path(opened), in_manifest=False, notes=(f"bag {opened}",))
    data = DataDir(Path(settings.data_dir))
    folder = data.folder(name)
    try:
        manifest.sequence(name)
        in_manifest = True
    except KeyError:
        in_manifest = False
    twin = data.twin(manifest, name) if folder is not None and not in_manifest else None
    try:
        bench = benchmark(manifest, name, twin)
    except (NotScorable, UnknownSequence):
        bench = None
    shipped = bench.ground_truth.path if bench is not None else None
    if folder is None:
        return SequenceFiles(name, None, ground_truth=shipped, in_manifest=in_manifest, benchmark=bench,
                             notes=(f"no folder {data.sequences_root / name}",))
    bag = folder.bag()
    # The bag's clouds are drawn with the extrinsics they were recorded with (those build-map uses too):
    # the twin run's own when the bag is a twin's, whether or not the folder is scored as a twin sequence.
    run = twin.run if twin is not None else folder.twin()
    run = run if run is not None and run.bag == bag else None
    return SequenceFiles(
        folder.name, folder.path, bag=bag, map=folder.map(),
        ground_truth=folder.generated_ground_truth() or shipped, calibration=folder.calibration(),
        extrinsics_json=run.extrinsics if run is not None else None, in_manifest=in_manifest, benchmark=bench,
        twin=run, notes=_folder_notes(folder, twin is not None, in_manifest),
    )


def _folder_notes(folder: SequenceDir, is_twin: bool, in_manifest: bool) -> tuple[str, ...]:
    sim = folder.newest_twin_sim_json()
    if sim is None or is_twin:
        return ()
    if in_manifest:
        return (f"{sim.name}: a twin run in the folder of a dataset sequence: scored against the dataset's ground "
                "truth with the published extrinsics, as the leaderboard does",)
    return (f"{sim.name}: an incomplete twin run (files missing), not a twin sequence",)


def read_calibration_residuals(path: Path, manifest: Manifest | None = None) -> dict[str, dict]:
    """Sensor key -> {"residuals", "residuals_initial", "vs_published"} as stored by the calibration job ({} for
    a file that cannot be read: the residual table is optional)."""
    from lidarbench.pipeline.calibration.extrinsics import ExtrinsicsError, read_extrinsics

    try:
        calibration = read_extrinsics(path, manifest or load_manifest())
    except ExtrinsicsError:
        return {}
    wanted = ("residuals", "residuals_initial", "vs_published")
    return {key: {k: d[k] for k in wanted if k in d} for key, d in calibration.details.items()}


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
