"""Fixtures shared by the whole suite.

Digital-twin runs are the suite's most expensive input, so they are simulated once per session: `short_twin`
is THE shared run (what most modules need: every lidar but the Horizon, 3 s, IMUs, MOCAP, published
extrinsics), `perturbed_twin` the one for scoring tests that must tell the twin's own extrinsics from the
published ones. `twin_factory` caches any other config, and `place_twin` copies a cached run into a test's own
data directory (a test that writes beside a run must not change the shared one)."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from lidarbench.pipeline.twin import SceneConfig, SimConfig, SimResult, cached, simulate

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
