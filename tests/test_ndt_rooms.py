"""NDT on furnished rooms made independently of the pipeline (tests/ndt_rooms.py): OS0-128-like scans with
1.5 cm range noise, unmapped people in them, a map from only three viewpoints with 1 cm noise, one initial
guess per scan 5 cm / 1 deg from the truth. The ground-truth pipeline's NDT settings must register nearly
all of them accurately and flag honestly: a scan is either flagged or within 2 cm."""

import numpy as np
import pytest
from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig
from lidarbench.pipeline.ndt.config import NdtConfig
from lidarbench.pipeline.ndt.sequence import localize_each, pose_difference
from lidarbench.pipeline.ndt.voxel_map import NdtMap
from ndt_rooms import room_case


@pytest.mark.slow
def test_ndt_registers_furnished_rooms_from_perturbed_guesses():
    ndt = GroundTruthConfig().ndt
    config = ndt if isinstance(ndt, NdtConfig) else NdtConfig(**ndt)
    errors, flagged = [], 0
    for seed in (21, 22):
        case = room_case(seed, scans=15, map_views=3, map_noise=0.01, people=8)
        result = localize_each(NdtMap.build(case.map_points, config),
                               [(float(i), s) for i, s in enumerate(case.scans)], case.initials, config)
        for pose, truth, poor in zip(result.poses, case.truths, result.poor, strict=True):
            flagged += bool(poor)
            if not poor:
                errors.append(pose_difference(pose, truth)[0])
    errors = np.array(errors)
    print(f"flagged {flagged} of 30, unflagged RMSE {1000 * np.sqrt(np.mean(errors**2)):.2f} mm, "
          f"max {1000 * errors.max():.2f} mm")
    assert flagged <= 1
    assert np.sqrt(np.mean(errors**2)) <= 0.005
    assert errors.max() <= 0.02
