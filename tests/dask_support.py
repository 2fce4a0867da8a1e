"""A real Dask cluster on loopback for the tests (no tests here): `dask scheduler --host 127.0.0.1` and
`dask worker --host 127.0.0.1` processes, each the leader of its own process group and stopped by killing
that group (never a broad kill)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil
from repo import REPO_ROOT

# `python -m dask`, not the `dask` script: a venv that reuses another's packages (tools/mkvenv) has no script
DASK = (sys.executable, "-m", "dask")
LOOPBACK_HTTP = ("--no-dashboard", "--dashboard-address", "127.0.0.1:0")


@dataclass
class LoopbackCluster:
    root: Path
    scheduler: subprocess.Popen[bytes] | None = None
    workers: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    stopped: list[subprocess.Popen[bytes]] = field(default_factory=list)

    @property
    def scheduler_file(self) -> Path:
        return self.root / "scheduler.json"

    @property
    def address(self) -> str:
        return str(json.loads(self.scheduler_file.read_text())["address"])

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.root / f"{name}.log", "wb")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT / "tests"), str(REPO_ROOT)]),
               "PYTHONUNBUFFERED": "1"}
        return subprocess.Popen([*DASK, *args], cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)

    def start(self, workers: int = 2, timeout: float = 60.0) -> LoopbackCluster:
        self.root.mkdir(parents=True, exist_ok=True)
        self.scheduler_file.unlink(missing_ok=True)  # a stale file would send the workers elsewhere
        # --dashboard-address too: the HTTP server (health, metrics) starts without the dashboard, on 0.0.0.0
        self.scheduler = self._spawn("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0", *LOOPBACK_HTTP,
                                                   "--scheduler-file", str(self.scheduler_file)])
        _wait(lambda: self.scheduler_file.exists(), timeout, "the scheduler file", self)
        for i in range(workers):
            self.add_worker(f"w{i + 1}")
        self.wait_workers(workers, timeout)
        return self

    def add_worker(self, name: str, resources: str | None = None) -> None:
        args = ["worker", "--scheduler-file", str(self.scheduler_file), "--host", "127.0.0.1", "--nthreads", "1",
                *LOOPBACK_HTTP, "--name", name, "--local-directory", str(self.root / name)]
        self.workers[name] = self._spawn(name, args + (["--resources", resources] if resources else []))

    def worker_addresses(self) -> dict[str, str]:
        from distributed import Client

        with Client(self.address, timeout="10s") as client:
            info = client.scheduler_info(n_workers=-1)["workers"]
        return {str(w["name"]): addr for addr, w in info.items()}

    def wait_workers(self, n: int, timeout: float = 60.0) -> None:
        _wait(lambda: len(self.worker_addresses()) >= n, timeout, f"{n} workers", self)

    def kill_worker(self, name: str) -> None:
        """SIGKILL the worker's whole process group (nanny and worker): a node lost, not a shutdown."""
        proc = self.workers.pop(name)
        _killpg(proc)
        self.stopped.append(proc)

    def processes(self) -> list[psutil.Process]:
        """Every live process of the cluster's process groups."""
        leaders = [p for p in [self.scheduler, *self.workers.values()] if p is not None]
        groups = {p.pid for p in leaders}
        out = []
        for proc in psutil.process_iter():
            try:
                if os.getpgid(proc.pid) in groups:
                    out.append(proc)
            except (ProcessLookupError, psutil.Error):
                continue
        return out

    def listening(self) -> list[tuple[int, str, int]]:
        """(pid, address, port) of every listening socket of the cluster's processes."""
        out = []
        for proc in self.processes():
            try:
                conns = proc.net_connections(kind="inet")
            except psutil.Error:
                continue
            out += [(proc.pid, c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN]
        return out

    def log(self) -> str:
        logs = sorted(self.root.glob("*.log"))
        return "\n".join(f"== {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in logs)

    def stop(self) -> None:
        for name in list(self.workers):
            _killpg(self.workers.pop(name))
        if self.scheduler is not None:
            _killpg(self.scheduler)
            self.scheduler = None


def _killpg(proc: subprocess.Popen[bytes]) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


def _wait(ready: object, timeout: float, what: str, cluster: LoopbackCluster) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if ready():  # type: ignore[operator]
                return
        except OSError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"no {what} after {timeout} s:\n{cluster.log()}")
