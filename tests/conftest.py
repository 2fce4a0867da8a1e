"""Shared fixtures of the test suite: a PostgreSQL cluster per session, and the digital-twin runs.

Digital-twin runs are the suite's most expensive input, so they are simulated once per session: `short_twin`
is THE shared run (what most modules need: every lidar but the Horizon, 3 s, IMUs, MOCAP, published
extrinsics), `perturbed_twin` the one for scoring tests that must tell the twin's own extrinsics from the
published ones. `twin_factory` caches any other config, and `place_twin` copies a cached run into a test's own
data directory (a test that writes beside a run must not change the shared one)."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from lidarbench.pipeline.twin import SceneConfig, SimConfig, SimResult, cached, simulate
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


# What `lidarbench simulate --scene indoor_lab --duration 3 --seed 1 --resolution 1024x10
# --sensors OS0,OS1,Velo,Avia` writes (1024 columns: the viewer's calibration residuals need the density).
SHORT_TWIN = SimConfig(scene=SceneConfig("indoor_lab", seed=1), duration_s=3.0, seed=1,
                       sensors=("OS0", "OS1", "Velo", "Avia"), resolution="1024x10")
# Perturbed extrinsics: scoring with the manifest's instead of the twin's own gives another figure.
PERTURBED_TWIN = SimConfig(scene=SceneConfig("indoor_lab", seed=3), duration_s=4.0, seed=3, sensors=("OS0", "Avia"),
                           resolution="512x10", ouster_images=False, mocap=False, extrinsics="perturbed")

TwinFactory = Callable[[SimConfig], SimResult]


@pytest.fixture(scope="session")
def twin_factory(tmp_path_factory: pytest.TempPathFactory) -> TwinFactory:
    """config -> its run, simulated the first time a config is asked for in the session. Read-only: use
    `place_twin` to get a copy to write beside."""
    root = tmp_path_factory.mktemp("twins")
    runs: dict[str, SimResult] = {}

    def make(config: SimConfig) -> SimResult:
        key = repr(config)
        if key not in runs:
            out = root / f"run{len(runs)}"
            runs[key] = cached(config, out) or simulate(config, out)
        return runs[key]

    return make


@pytest.fixture(scope="session")
def place_twin(twin_factory: TwinFactory) -> Callable[[SimConfig, Path], SimResult]:
    """(config, folder) -> the cached run copied into `folder` (e.g. <data>/sequences/<Name>/)."""

    def place(config: SimConfig, folder: Path) -> SimResult:
        run = twin_factory(config)
        shutil.copytree(run.bag.parent, folder, dirs_exist_ok=True)
        placed = cached(config, folder)
        assert placed is not None, f"copy of the twin run in {folder} is incomplete"
        return placed

    return place


@pytest.fixture(scope="session")
def short_twin(twin_factory: TwinFactory) -> SimResult:
    return twin_factory(SHORT_TWIN)


@pytest.fixture(scope="session")
def perturbed_twin(twin_factory: TwinFactory) -> SimResult:
    return twin_factory(PERTURBED_TWIN)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """Headless Debian Chromium through Playwright (tests/headless.py), one per test module."""
    pytest.importorskip("playwright.sync_api")
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (scripts/install-os-deps.sh installs it)")
    from headless import chromium

    with chromium() as b:
        yield b
