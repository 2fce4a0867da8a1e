"""Helpers for the server tests (no tests here): a real `lidarbench serve` subprocess on a loopback port
with a real SQLite file (or any --db URL), accounts through the real CLI, and a job function for tests."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

# not `from repo import REPO_ROOT`: job workers import this module as tests.test_server_support, without tests/
# on their path
REPO_ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LiveServer:
    data: Path
    db_url: str | None = None
    env: dict[str, str] = field(default_factory=dict)
    port: int = field(default_factory=free_port)
    process: subprocess.Popen[bytes] | None = None
    starts: int = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _args(self) -> list[str]:
        args = ["--data", str(self.data)]
        return args + (["--db", self.db_url] if self.db_url else [])

    def start(self, timeout: float = 60.0) -> LiveServer:
        self.data.mkdir(parents=True, exist_ok=True)
        self.starts += 1
        log = open(self.data / f"server-{self.starts}.log", "wb")
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "lidarbench", "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--no-viewer", *self._args()],  # `--no-viewer` is serve's alone: `user add` rejects it
            cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/api/jobs/kinds", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server did not start in {timeout} s:\n{self.log()}")

    def log(self) -> str:
        return "\n".join(p.read_text(errors="replace") for p in sorted(self.data.glob("server-*.log")))

    def kill(self) -> None:
        """SIGKILL the server process only (not its worker processes): a crash, not a shutdown."""
        assert self.process is not None
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=10)

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        try:  # anything left in the server's own process group (its job workers), started by this test
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.process = None

    def add_user(self, name: str, admin: bool = False) -> str:
        cmd = [sys.executable, "-m", "lidarbench", "user", "add", name, "--json", *self._args()]
        out = subprocess.run(cmd + (["--admin"] if admin else []), cwd=REPO_ROOT, capture_output=True, text=True,
                             env={**os.environ, **self.env}, check=True)
        return str(json.loads(out.stdout)["token"])

    def client(self, token: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60)


def upload(client: httpx.Client, data: bytes | str, filename: str = "est.tum", **fields: Any) -> httpx.Response:
    form = {"sequence": "Indoor06", "method": "TestSLAM", "sensor": "OS0", "frame": "sensor", **fields}
    body = data.encode() if isinstance(data, str) else data
    return client.post("/api/submissions", data={k: str(v) for k, v in form.items()},
                       files={"file": (filename, body, "text/plain")})


def variant(text: str, n: int) -> str:
    """The same run, nudged by n*10 µm in x on its last pose: a different trajectory for the duplicate rule
    (guards.fingerprint rounds to 1 µm), the same scores to the printed digit."""
    lines = text.rstrip("\n").split("\n")
    last = max(i for i, line in enumerate(lines) if line.strip() and not line.startswith("#"))
    cols = lines[last].split()
    cols[1] = f"{float(cols[1]) + n * 1e-5:.9f}"
    lines[last] = " ".join(cols)
    return "\n".join(lines) + "\n"


def wait_job(client: httpx.Client, job_id: int, statuses: tuple[str, ...], timeout: float = 60) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    job: dict[str, Any] = {}
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["status"] in statuses:
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} not in {statuses} after {timeout} s: {job}")


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited; only its parent (gone) could reap it
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def steps_job(ctx: Any) -> dict[str, Any]:
    """A job for the executor tests: `steps` steps of `step_s` seconds, reporting progress and logging each
    step (so cancellation is honoured between steps); `ignore_cancel` sleeps without reporting; `fail` raises."""
    steps = int(ctx.params.get("steps", 20))
    step_s = float(ctx.params.get("step_s", 0.1))
    if ctx.params.get("fail"):
        raise RuntimeError("asked to fail")
    for i in range(steps):
        if not ctx.params.get("ignore_cancel"):
            ctx.progress.update("steps", i / steps, f"step {i + 1} of {steps}")
            ctx.progress.log(f"step {i + 1}")
        time.sleep(step_s)
    (ctx.artifacts / "done.txt").write_text(f"{steps} steps\n")
    return {"steps": steps}


STEPS_KIND = "steps=tests.test_server_support:steps_job"
