"""Server settings: one frozen dataclass, read from LIDARBENCH_* environment variables and CLI flags.

Environment variables (all optional):
  LIDARBENCH_DATA            data directory (default ./var)
  LIDARBENCH_DB              SQLAlchemy URL (default sqlite:///<data>/lidarbench.db, WAL mode)
  LIDARBENCH_DAILY_LIMIT     submissions per user per UTC day (default 10; 0 = unlimited)
  LIDARBENCH_ADMIN_DAILY_LIMIT  submissions per admin per UTC day (default 100; 0 = unlimited)
  LIDARBENCH_SESSION_HOURS   lifetime of a browser login (default 168 = one week)
  LIDARBENCH_AUTH_FAILURES   failed logins / bad tokens per client (and per account) within
                             LIDARBENCH_AUTH_WINDOW_S seconds (default 10 in 60) before answering 429
  LIDARBENCH_HEADER_TIMEOUT_S  seconds a client may take to send a request's headers (default 10)
  LIDARBENCH_BODY_TIMEOUT_S  longest pause inside a request body, in seconds (default 30)
  LIDARBENCH_KEEP_ALIVE_S    idle keep-alive connections are closed after this many seconds (default 5)
  LIDARBENCH_MAX_CONNECTIONS connections and requests at once; beyond it new requests get 503 (default 200)
  LIDARBENCH_MAX_UPLOAD_MB   largest accepted trajectory file in MB (default 20)
  LIDARBENCH_VIEWER_URL      base URL of the viser viewer, e.g. http://localhost:8080/ (default: no link)
  LIDARBENCH_WORKERS         job worker processes running at once (default 1)
  LIDARBENCH_CANCEL_GRACE_S  seconds a cancelled job may keep running before it is terminated (default 10)
  LIDARBENCH_MANIFEST        path of data_manifest.json (default: the repository's)
  LIDARBENCH_EXTRA_JOB_KINDS extra job kinds as "name=module:function,..." (site-specific pipelines)
  LIDARBENCH_SCHEDULER       Dask scheduler address (tcp://HOST:PORT): jobs run on that cluster, not locally
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from lidarbench.pipeline.errors import ConfigError

_ENV = {
    "data_dir": "LIDARBENCH_DATA",
    "db_url": "LIDARBENCH_DB",
    "daily_limit": "LIDARBENCH_DAILY_LIMIT",
    "admin_daily_limit": "LIDARBENCH_ADMIN_DAILY_LIMIT",
    "session_hours": "LIDARBENCH_SESSION_HOURS",
    "auth_failures": "LIDARBENCH_AUTH_FAILURES",
    "auth_window_s": "LIDARBENCH_AUTH_WINDOW_S",
    "header_timeout_s": "LIDARBENCH_HEADER_TIMEOUT_S",
    "body_timeout_s": "LIDARBENCH_BODY_TIMEOUT_S",
    "keep_alive_s": "LIDARBENCH_KEEP_ALIVE_S",
    "max_connections": "LIDARBENCH_MAX_CONNECTIONS",
    "max_upload_mb": "LIDARBENCH_MAX_UPLOAD_MB",
    "viewer_url": "LIDARBENCH_VIEWER_URL",
    "workers": "LIDARBENCH_WORKERS",
    "cancel_grace_s": "LIDARBENCH_CANCEL_GRACE_S",
    "manifest_path": "LIDARBENCH_MANIFEST",
    "extra_job_kinds": "LIDARBENCH_EXTRA_JOB_KINDS",
    "scheduler": "LIDARBENCH_SCHEDULER",
}


@dataclass(frozen=True)
class Settings:
    data_dir: Path = Path("var")
    db_url: str | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    daily_limit: int = 10
    # Admins are trusted, but an admin token that leaks must not be able to tune a method to the test set.
    admin_daily_limit: int = 100
    session_hours: float = 168.0
    # 10 failures a minute lets a person mistype a token several times; a guesser gets 10 tries a minute.
    auth_failures: int = 10
    auth_window_s: float = 60.0
    # A slow client holds a file descriptor: headers must arrive within header_timeout_s of the connection (or
    # of the previous response); a body may pause at most body_timeout_s (uploads are at most a few MB).
    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0
    keep_alive_s: int = 5
    max_connections: int = 200  # well under the usual 1024 open files per process
    max_upload_mb: float = 20.0
    viewer_url: str | None = None
    workers: int = 1
    cancel_grace_s: float = 10.0
    manifest_path: Path | None = None
    extra_job_kinds: str = ""
    scheduler: str | None = None  # a Dask scheduler address; None: local worker processes
    job_poll_s: float = field(default=0.3, repr=False)

    @property
    def database_url(self) -> str:
        return self.db_url or f"sqlite:///{(self.data_dir / 'lidarbench.db').resolve()}"

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    def sequence_dir(self, name: str) -> Path:
        return self.data_dir / "sequences" / name

    def viewer_link(self, sequence: str, submission_id: int | None = None) -> str | None:
        """The 3D comparison URL served by the viewer, or None when no viewer is configured.
        The URL pattern is the viewer's (web.viewer.links: the selection travels in viser's websocket path)."""
        if not self.viewer_url:
            return None
        from lidarbench.web.viewer.links import viewer_link

        return viewer_link(self.viewer_url, sequence, [submission_id] if submission_id is not None else [],
                           view="Compare")

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides: object) -> Settings:
        """Defaults, then environment variables, then explicit overrides (CLI flags; None = not given)."""
        env = os.environ if env is None else env
        types = {f.name: f.type for f in fields(cls)}
        values: dict[str, object] = {}
        for name, var in _ENV.items():
            if env.get(var):
                values[name] = _convert(types[name], env[var], var)
        values.update({k: v for k, v in overrides.items() if v is not None})
        if "data_dir" in values:
            values["data_dir"] = Path(str(values["data_dir"]))
        if values.get("manifest_path"):
            values["manifest_path"] = Path(str(values["manifest_path"]))
        return replace(cls(), **values)


def _convert(type_name: object, raw: str, var: str) -> object:
    text = str(type_name)
    try:
        if text.startswith("int"):
            return int(raw)
        if text.startswith("float"):
            return float(raw)
    except ValueError:
        raise ConfigError(f"{var}={raw!r} is not a number") from None
    return raw
