"""Alembic environment: uses the connection handed over by server.db.upgrade, or sqlalchemy.url."""

from __future__ import annotations

from alembic import context
from lidarbench.server.models import Base
from sqlalchemy import create_engine

config = context.config


def _run(connection: object) -> None:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    with create_engine(config.get_main_option("sqlalchemy.url") or "").connect() as conn:
        _run(conn)
        conn.commit()
