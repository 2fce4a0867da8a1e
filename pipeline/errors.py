"""The root of every error lidarbench reports to a user, with one subclass per subsystem.

The CLI catches `LidarbenchError` (and `OSError`) and prints its message; anything else is a programming
error and is allowed to raise with its traceback. The server maps each subclass to an HTTP status in one
place (server/errors.py)."""

from __future__ import annotations


class LidarbenchError(Exception):
    """A problem with what the user gave (a file, a flag, a setting), described for that user."""


class ConfigError(LidarbenchError):
    """A configuration file or set of overrides that does not fit its typed model."""


class BagError(LidarbenchError):
    """A bag that cannot be opened or read, or lacks what was asked of it."""


class NoSuchStreamError(BagError, KeyError):
    """A bag (or a release's topic map) without the sensor stream asked for. Also a KeyError: `TiersBag.has`
    and web/viewer (source, calibration and compare views) probe for streams by catching KeyError."""

    def __str__(self) -> str:  # KeyError's own str() would quote the message
        return str(self.args[0]) if self.args else ""


class TrajectoryError(LidarbenchError):
    """A trajectory file that cannot be read."""


class MappingError(LidarbenchError):
    """The prior-map pipeline (Algorithm 1) cannot go on with this input."""


class LocalizationError(LidarbenchError):
    """NDT localisation cannot go on with this input."""


class CalibrationError(LidarbenchError):
    """A calibration that cannot be run or read."""


class TwinError(LidarbenchError):
    """A digital-twin setting that cannot be simulated."""


class SequenceError(LidarbenchError):
    """A sequence or sensor name that the manifest and the data directory do not know."""


class UnknownNameError(SequenceError, KeyError):
    """A sequence, sensor or extrinsic the manifest has no entry for. Also a KeyError: it is a failed lookup
    by name, and server/ (catalog, views, leaderboard, submitting) and web/viewer catch such lookups as
    KeyError to answer 404 or to skip an entry."""

    def __str__(self) -> str:  # KeyError's own str() would quote the message
        return str(self.args[0]) if self.args else ""


class ManifestError(LidarbenchError):
    """A data manifest (data_manifest.json or $LIDARBENCH_MANIFEST) that is not valid JSON or not the schema."""


class PointCloudError(LidarbenchError):
    """A point-cloud file (.pcd / .ply) that cannot be read, or holds no points."""


class BaselineError(LidarbenchError):
    """A SLAM pipeline that cannot be run as asked, or that failed."""


class BenchmarkError(LidarbenchError):
    """A benchmark matrix that cannot be run as configured."""
