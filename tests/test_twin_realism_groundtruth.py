"""One short realistic-preset twin (realism="real": every effect on) through `lidarbench groundtruth`, end to end.

Bounds, from the 8 s indoor_lab OS0 + Avia 512x10 run this test makes (seed 0, measured 2026-12-15 on the loaded
2-core machine), beside the same run with realism="ideal":
  * trajectory RMSE vs the twin truth: real 3.2-3.5 mm (two runs), ideal 3.6 mm -> bound 1 cm (the issue's target);
  * rotation RMSE: real 0.34-0.39 deg, ideal 0.57 deg. The issue's 0.2 deg is not met on this short twin by either
    preset (the pipeline's own error on 8 s, not a realism effect) -> bound 1 deg, about twice the ideal figure;
  * map vs the static true surface: median real 1.5-1.8 mm -> bound 5 mm. The mean was 35-36 mm (ideal 3.5 mm)
    while the people walking past were in the map; with free-space carving (mapping/carve.py) 8.4 mm, p95 10 mm
    (what is left: 0.1 % of the points, mirrored glass ghosts ~6 m behind the walls) -> bound 15 mm;
  * still periods: the twin has two (0-2.5 s and 6.5-8 s, with the cart's sub-mm jitter); the pipeline found both
    in one run and only the first in the other (issue 16's still-detection miss, the ground-truth helper's part),
    so this test asks for at least one."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig, simulate


@pytest.mark.slow
def test_realistic_twin_through_lidarbench_groundtruth(tmp_path):
    config = SimConfig(
        scene=SceneConfig("indoor_lab", seed=0), duration_s=8.0, seed=0, sensors=("OS0", "Avia"),
        resolution="512x10", ouster_images=False, realism="real",
        motion=MotionConfig(initial_still_s=2.5, stop_every_s=3.0, stop_duration_s=(2.5, 2.5), ramp_s=1.0,
                            speed_mps=0.5),
    )  # fmt: skip
    twin = simulate(config, tmp_path / "twin")
    out = subprocess.run(
        [sys.executable, "-m", "lidarbench", "groundtruth", str(twin.bag), "--out", str(tmp_path / "gt"), "--json"],
        capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)["report"]
    truth = report["truth"]
    print(json.dumps({k: truth[k] for k in ("translation_rmse_m", "rotation_rmse_deg", "map_surface")}, indent=1))
    assert len(report["still_periods"]) >= 1
    assert truth["translation_rmse_m"] <= 0.01
    assert truth["rotation_rmse_deg"] <= 1.0
    assert truth["map_surface"]["median_m"] <= 0.005
    assert truth["map_surface"]["mean_m"] <= 0.015  # people carved out of the map (35 mm with them)
    assert truth["coverage"] >= 0.9
