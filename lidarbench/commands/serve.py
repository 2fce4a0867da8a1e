"""`lidarbench serve`: the web server (leaderboard, upload-and-score, jobs API)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("serve", help="run the web server: leaderboard, submissions, jobs")
    parser.add_argument("--host", help="interface to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (default 8000)")
    parser.add_argument("--data", help="data directory (default ./var or $LIDARBENCH_DATA)")
    parser.add_argument("--db", help="SQLAlchemy URL (default sqlite:///<data>/lidarbench.db, WAL mode)")
    parser.add_argument("--viewer-url", help="base URL of the viser viewer, for the 3D comparison links")
    parser.add_argument("--daily-limit", type=int, help="submissions per user per UTC day (0: no limit)")
    parser.add_argument("--workers", type=int, help="job worker processes at once (default 1)")
    parser.add_argument("--max-upload-mb", type=float, help="largest accepted trajectory file (default 20)")
    parser.add_argument("--seed-demo", action="store_true", help="create a demo user and scored submissions")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from lidarbench.commands._common import fail
    from server.app import create_app
    from server.settings import Settings

    try:
        settings = Settings.from_env(host=args.host, port=args.port, data_dir=args.data, db_url=args.db,
                                     viewer_url=args.viewer_url, daily_limit=args.daily_limit,
                                     workers=args.workers, max_upload_mb=args.max_upload_mb)
    except ValueError as e:
        return fail(str(e))
    if args.seed_demo:
        from server.seed import seed_demo

        seed_demo(settings)
    app = create_app(settings)
    print(f"lidarbench: serving http://{settings.host}:{settings.port}/ (data {settings.data_dir.resolve()}, "
          f"database {settings.database_url})", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    return 0
