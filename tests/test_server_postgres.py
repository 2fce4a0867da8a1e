"""The same API smoke against PostgreSQL: a throwaway cluster (tests/conftest.py) on a loopback port."""

from __future__ import annotations

import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.seed import DEMO_RUNS, demo_trajectory
from test_server_support import LiveServer, upload, wait_job

pytestmark = [pytest.mark.postgres, pytest.mark.slow]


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
