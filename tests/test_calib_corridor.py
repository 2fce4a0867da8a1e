"""Calibration where the geometry does not allow it: a corridor seen through the Horizon's narrow field of
view barely constrains some directions of its extrinsic. The calibration must say which, keep the initial
guess along them, and estimate the rest to 1 cm, instead of reporting a small residual for a drifted result."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.calibration import CalibrationConfig, load_extrinsics
from lidarbench.pipeline.calibration.run import calibrate_bag
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def corridor(tmp_path_factory: pytest.TempPathFactory):
    config = SimConfig(scene=SceneConfig("corridor", seed=4), duration_s=8.0, seed=4, resolution="512x10",
                       sensors=("OS0", "Hori"), extrinsics="perturbed", ouster_images=False)
    return simulate(config, tmp_path_factory.mktemp("corridor"))


def test_a_corridor_reports_what_it_cannot_constrain(corridor) -> None:
    manifest = load_manifest()
    truth = load_extrinsics(corridor.extrinsics, manifest)["Hori"]  # keyed by the manifest's sensor key
    result, warnings = calibrate_bag(corridor.bag, CalibrationConfig(initial="nominal", sensors=("Horizon",)))
    horizon = result.sensors[0]
    assert horizon.weak, "the corridor should leave a direction of the Horizon's extrinsic unconstrained"
    assert any("Horizon" in w and "unconstrained" in w for w in warnings)
    weak = [np.array(d["vector"]) for d in horizon.weak_directions if d["kind"] == "translation"]
    error = horizon.extrinsic[:3, 3] - truth[:3, 3]
    moved = horizon.extrinsic[:3, 3] - horizon.initial[:3, 3]
    basis = np.linalg.qr(np.array(weak).T)[0] if weak else np.zeros((3, 0))
    along, across = basis @ (basis.T @ error), error - basis @ (basis.T @ error)
    print(f"error {100 * error} cm: across the weak directions {100 * np.linalg.norm(across):.2f} cm, "
          f"along them {100 * np.linalg.norm(along):.2f} cm; moved along them "
          f"{100 * np.linalg.norm(basis.T @ moved):.2f} cm")
    assert np.linalg.norm(across) <= 0.01  # what the corridor constrains is estimated
    # what it does not constrain stays at the guess (rotation increments move the translation a little: w x t)
    assert np.linalg.norm(basis.T @ moved) <= 0.005
