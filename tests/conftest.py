"""Shared fixtures of the test suite."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_server_support import free_port


def _pg_bin(name: str) -> str | None:
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return found[-1] if found else shutil.which(name)


@pytest.fixture(scope="session")
def postgres_cluster() -> Iterator[str]:
    """A throwaway PostgreSQL cluster (initdb + pg_ctl) on a loopback port, for the whole session; yields the
    libpq address `host=127.0.0.1 port=N user=postgres`. Skips when the server binaries are missing."""
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    if not initdb or not pg_ctl:
        pytest.skip("PostgreSQL server binaries not found (apt-get install postgresql)")
    as_user: list[str] = []
    if os.geteuid() == 0:  # initdb refuses to run as root: run the cluster as the postgres system user
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no 'postgres' user to own the cluster")
        as_user = ["runuser", "-u", "postgres", "--"]
    # Under /tmp itself: pytest's tmp_path is private to root, the postgres user could not enter it.
    root = Path(tempfile.mkdtemp(prefix="lidarbench-pg-"))
    os.chmod(root, 0o755)
    if as_user:
        shutil.chown(root, "postgres", "postgres")
    data, port = root / "cluster", free_port()
    subprocess.run([*as_user, initdb, "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8"],
                   check=True, capture_output=True)
    options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off"
    subprocess.run([*as_user, pg_ctl, "-D", str(data), "-o", options, "-l", str(root / "log"), "-w", "start"],
                   check=True, capture_output=True)
    try:
        yield f"host=127.0.0.1 port={port} user=postgres"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def postgres_url(postgres_cluster: str) -> str:
    """A fresh, empty database in the session's cluster for each test module, as a SQLAlchemy URL."""
    import psycopg

    name = f"lidarbench_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(f"{postgres_cluster} dbname=postgres", autocommit=True) as con:
        con.execute(f"CREATE DATABASE {name}")
    port = postgres_cluster.split("port=")[1].split()[0]
    return f"postgresql+psycopg://postgres@127.0.0.1:{port}/{name}"
