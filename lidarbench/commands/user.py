"""`lidarbench user add NAME [--admin]`: accounts and API tokens for the server."""

from __future__ import annotations

import argparse

from lidarbench.commands._common import print_json


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("user", help="manage server accounts and API tokens")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    add = actions.add_parser("add", help="create a user and print its API token")
    add.add_argument("name")
    add.add_argument("--admin", action="store_true", help="may moderate all submissions and run jobs")
    token = actions.add_parser("token", help="print a new token for a user (the old one stops working)")
    token.add_argument("name")
    actions.add_parser("list", help="list users")
    for p in (add, token, actions.choices["list"]):
        p.add_argument("--data", help="data directory (default ./var or $LIDARBENCH_DATA)")
        p.add_argument("--db", help="SQLAlchemy URL (default sqlite:///<data>/lidarbench.db)")
        p.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from lidarbench.server.accounts import add_user, rotate_token
    from lidarbench.server.db import prepare
    from lidarbench.server.models import User
    from lidarbench.server.settings import Settings

    settings = Settings.from_env(data_dir=args.data, db_url=args.db)
    engine, sessions = prepare(settings.database_url)
    try:
        with sessions() as session:
            if args.action == "list":
                users = session.scalars(select(User).order_by(User.id)).all()
                rows = [{"id": u.id, "name": u.name, "admin": u.is_admin} for u in users]
                if args.json:
                    print_json(rows)
                for r in [] if args.json else rows:
                    print(r["id"], r["name"], "admin" if r["admin"] else "", sep="\t")
                return 0
            if args.action == "add":
                user, tok = add_user(session, args.name, args.admin)
            else:
                tok = rotate_token(session, args.name)
                user = session.scalar(select(User).where(User.name == args.name))
    finally:
        engine.dispose()
    if args.json:
        print_json({"id": user.id, "name": user.name, "admin": user.is_admin, "token": tok})
    else:
        print(tok)
    return 0
