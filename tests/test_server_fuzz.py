"""A bounded schemathesis run against a real `lidarbench serve` (SQLite), anonymous and with a user's token:
no server errors, and every response conforms to the OpenAPI document (status codes, content types, headers,
bodies). About a minute: 10 examples per operation, one worker (schemathesis' threads trip a CPython 3.11 AST
bug in hypothesis' lambda descriptions)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_server_support import LiveServer, upload

pytestmark = pytest.mark.slow

CHECKS = ("not_a_server_error,status_code_conformance,content_type_conformance,response_headers_conformance,"
          "response_schema_conformance")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("fuzz") / "data", env={"LIDARBENCH_DAILY_LIMIT": "5"}).start()
    yield srv
    srv.stop()


def schemathesis(server, *args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("schemathesis", path=str(Path(sys.executable).parent)) or shutil.which("schemathesis")
    if exe is None:
        pytest.skip("schemathesis is not installed (pip install -e .[test])")
    cmd = [exe, "--no-color", "run", f"{server.url}/openapi.json", "--checks", CHECKS, "--max-examples", "10",
           "--workers", "1", "--seed", "10", "--request-timeout", "30", *args]
    # in the server's folder: schemathesis writes its .schemathesis/ cache into the working directory
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=server.data)


def assert_clean(run: subprocess.CompletedProcess[str]) -> None:
    tail = run.stdout[-4000:]
    assert run.returncode == 0, tail + run.stderr[-2000:]
    assert " passed" in tail and "failures" not in tail.split("SUMMARY")[-1].lower(), tail


def test_schemathesis_anonymous(server):
    assert_clean(schemathesis(server))


def test_schemathesis_authenticated(server):
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.server.seed import DEMO_RUNS, demo_trajectory

    token = server.add_user("fuzzer")
    with server.client(token) as c:  # something of the user's to read, edit and delete
        assert upload(c, demo_trajectory(load_manifest(), DEMO_RUNS[0]), method="Fuzzed").status_code == 201
    assert_clean(schemathesis(server, "--header", f"Authorization: Bearer {token}"))


def test_the_fuzzed_server_logged_no_traceback(server):
    assert "Traceback" not in server.log()
