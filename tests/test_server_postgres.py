"""The same API smoke against PostgreSQL: a throwaway cluster (initdb + pg_ctl) on a loopback port."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.seed import DEMO_RUNS, demo_trajectory
from test_server_support import LiveServer, free_port, upload, wait_job

pytestmark = [pytest.mark.postgres, pytest.mark.slow]


def _bin(name: str) -> str | None:
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return found[-1] if found else shutil.which(name)


@pytest.fixture(scope="module")
def postgres_url():
    initdb, pg_ctl = _bin("initdb"), _bin("pg_ctl")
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
        import psycopg

        with psycopg.connect(f"host=127.0.0.1 port={port} user=postgres dbname=postgres", autocommit=True) as con:
            con.execute("CREATE DATABASE lidarbench")
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/lidarbench"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def test_api_smoke_on_postgresql(tmp_path, postgres_url):
    server = LiveServer(tmp_path / "data", db_url=postgres_url).start()
    try:
        admin = server.add_user("pgadmin", admin=True)
        user = server.add_user("pguser")
        text = demo_trajectory(load_manifest(), DEMO_RUNS[0])
        with server.client(user) as c:
            sub = upload(c, text, method="PgSLAM")
            assert sub.status_code == 201, sub.text
            sid = sub.json()["id"]
            assert c.get(f"/api/submissions/{sid}/score").json()["matched"] == sub.json()["matched"]
            assert upload(c, "1 2 3\n", "bad.tum").status_code == 422
            assert c.get("/api/submissions/99999999999999").status_code == 422  # beyond a 32-bit id
            assert c.get("/api/submissions/2147483647").status_code == 404
        with server.client(admin) as c:
            job = c.post("/api/jobs", json={"kind": "score", "params": {"submission_id": sid}}).json()
            assert wait_job(c, job["id"], ("succeeded", "failed"))["status"] == "succeeded"
            board = c.get("/api/leaderboard?sequence=Indoor06").json()
            assert sid in [r["submission_id"] for r in board["rows"]]
        assert not (server.data / "lidarbench.db").exists()  # nothing went to SQLite
        server.stop()
        server.start()  # migrations run again at start and keep the data
        with server.client(user) as c:
            assert c.get(f"/api/submissions/{sid}").json()["method"] == "PgSLAM"
            assert c.get("/leaderboard?sequence=Indoor06").text.count('data-method="pgslam"') == 1  # one row
    finally:
        server.stop()
    assert "Traceback" not in server.log()
