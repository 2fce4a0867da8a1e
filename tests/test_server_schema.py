"""Schema migrations match the models, keep data on re-run, and settings read the environment."""

from __future__ import annotations

from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from lidarbench.pipeline.errors import ConfigError
from lidarbench.server.accounts import add_user, user_for_token
from lidarbench.server.db import prepare
from lidarbench.server.models import Base
from lidarbench.server.settings import Settings
from sqlalchemy import inspect


def test_migrations_create_exactly_the_models_schema(tmp_path):
    engine, _ = prepare(f"sqlite:///{tmp_path / 'x.db'}")
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []
    assert set(inspect(engine).get_table_names()) == {*Base.metadata.tables, "alembic_version"}


def test_upgrading_again_keeps_the_rows(tmp_path):
    url = f"sqlite:///{tmp_path / 'keep.db'}"
    engine, sessions = prepare(url)
    with sessions() as s:
        _, token = add_user(s, "kept")
    engine.dispose()
    engine, sessions = prepare(url)
    with sessions() as s:
        assert user_for_token(s, token).name == "kept"


def test_settings_from_environment_and_flags(tmp_path):
    env = {"LIDARBENCH_DATA": str(tmp_path), "LIDARBENCH_DAILY_LIMIT": "3", "LIDARBENCH_MAX_UPLOAD_MB": "0.5",
           "LIDARBENCH_VIEWER_URL": "http://h:8080"}
    s = Settings.from_env(env, port=9000, daily_limit=None)
    assert (s.data_dir, s.daily_limit, s.max_upload_bytes, s.port) == (Path(tmp_path), 3, 512 * 1024, 9000)
    assert s.database_url == f"sqlite:///{(Path(tmp_path) / 'lidarbench.db').resolve()}"
    assert Settings.from_env(env, db_url="postgresql+psycopg://u@h/db").database_url == "postgresql+psycopg://u@h/db"
    assert "sequence=Indoor06" in s.viewer_link("Indoor06", 4) and "submission=4" in s.viewer_link("Indoor06", 4)
    assert Settings.from_env({}).viewer_link("Indoor06", 4) is None
    with pytest.raises(ConfigError, match="LIDARBENCH_DAILY_LIMIT"):
        Settings.from_env({"LIDARBENCH_DAILY_LIMIT": "ten"})
