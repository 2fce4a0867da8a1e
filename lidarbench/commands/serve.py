"""`lidarbench serve`: the web server (leaderboard, upload-and-score, jobs API)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lidarbench.server.settings import Settings


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("serve", help="run the web server: leaderboard, submissions, jobs")
    parser.add_argument("--host", help="interface to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (default 8000)")
    parser.add_argument("--data", help="data directory (default ./var or $LIDARBENCH_DATA)")
    parser.add_argument("--db", help="SQLAlchemy URL (default sqlite:///<data>/lidarbench.db, WAL mode)")
    parser.add_argument("--viewer-url", help="base URL of the viser viewer, for the 3D comparison links")
    parser.add_argument("--daily-limit", type=int, help="submissions per user per UTC day (0: no limit)")
    parser.add_argument("--admin-daily-limit", type=int,
                        help="submissions per admin per UTC day (default 100; 0: no limit)")
    parser.add_argument("--workers", type=int, help="job worker processes at once (default 1)")
    parser.add_argument("--scheduler", help="run jobs on the Dask cluster of this scheduler (tcp://HOST:PORT) "
                        "instead of local worker processes; its workers must reach the database and data directory")
    parser.add_argument("--max-upload-mb", type=float, help="largest accepted trajectory file (default 20)")
    parser.add_argument("--seed-demo", action="store_true", help="create a demo user and scored submissions")
    parser.add_argument("--viewer-port", type=int, default=8080,
                        help="port of the 3D viewer started beside the server (default 8080; the next free port "
                        "is taken when it is busy)")
    parser.add_argument("--no-viewer", action="store_true",
                        help="do not start the 3D viewer (it is not started either when --viewer-url names one)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lidarbench.commands._common import fail
    from lidarbench.server.settings import Settings

    settings = Settings.from_env(host=args.host, port=args.port, data_dir=args.data, db_url=args.db,
                                 viewer_url=args.viewer_url, daily_limit=args.daily_limit,
                                 admin_daily_limit=args.admin_daily_limit,
                                 workers=args.workers, max_upload_mb=args.max_upload_mb, scheduler=args.scheduler)
    if settings.scheduler:
        problem = _reach(settings.scheduler)
        if problem:
            return fail(problem)
    if args.seed_demo:
        from lidarbench.server.seed import seed_demo

        seed_demo(settings)
    return serve(settings, viewer_port=None if args.no_viewer else args.viewer_port)


def _reach(address: str) -> str | None:
    """None when a Dask scheduler answers at `address`, else why not (checked before the server starts)."""
    from distributed import Client

    try:
        Client(address, timeout="10s", set_as_default=False).close()
    except (OSError, TimeoutError, ValueError) as exc:
        return f"cannot reach the Dask scheduler at {address}: {exc}"
    return None


def serve(settings: Settings, viewer_port: int | None = 8080) -> int:
    """Run the web server, and the 3D viewer beside it (its own port: viser cannot be mounted in FastAPI)
    unless `viewer_port` is None or the settings already name an external viewer."""
    from dataclasses import replace

    import uvicorn

    from lidarbench.server.app import create_app
    from lidarbench.server.connections import MAX_HEADER_BYTES, protocol_class

    viewer = None
    if viewer_port is not None and settings.viewer_url is None:
        from lidarbench.web.viewer.app import start_viewer
        from lidarbench.web.viewer.data import ViewerSettings

        leaderboard = f"http://{settings.host}:{settings.port}/"
        viewer = start_viewer(ViewerSettings(data_dir=settings.data_dir, db_url=settings.database_url,
                                             host=settings.host, port=viewer_port, leaderboard_url=leaderboard,
                                             manifest_path=settings.manifest_path))
        settings = replace(settings, viewer_url=viewer.url)
    app = create_app(settings)
    print(f"lidarbench: leaderboard and API  http://{settings.host}:{settings.port}/  "
          f"(data {settings.data_dir.resolve()}, database {settings.database_url})", flush=True)
    if settings.viewer_url:
        print(f"lidarbench: 3D viewer          {settings.viewer_url}", flush=True)
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning",
                    http=protocol_class(settings.header_timeout_s, settings.body_timeout_s),
                    timeout_keep_alive=settings.keep_alive_s, limit_concurrency=settings.max_connections,
                    h11_max_incomplete_event_size=MAX_HEADER_BYTES)
    finally:
        if viewer is not None:
            viewer.stop()
    return 0
