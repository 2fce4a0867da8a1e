"""One loader for every dataclass config: nested sections over their defaults, type checks, unknown keys
named with the accepted ones, overrides from flags; and the CLI flags override only what was passed."""

from __future__ import annotations

import json
import math

import pytest
from lidarbench.pipeline.calibration.config import CalibrationConfig
from lidarbench.pipeline.calibration.gicp import GicpStage
from lidarbench.pipeline.config import config_dict, load_config
from lidarbench.pipeline.errors import ConfigError, LidarbenchError
from lidarbench.pipeline.mapping.config import MapConfig
from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig
from lidarbench.pipeline.ndt.config import NdtConfig, NeighborSearch
from lidarbench.pipeline.twin.config import SimConfig

ALL = [MapConfig, GroundTruthConfig, NdtConfig, CalibrationConfig, SimConfig]


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_every_config_round_trips_through_json(cls):
    config = cls()
    text = json.dumps(config_dict(config))
    assert load_config(cls, json.loads(text)) == config


def test_unknown_key_names_it_and_the_accepted_ones():
    with pytest.raises(ConfigError) as err:
        load_config(MapConfig, {"fill": {"min_view": 2}})
    message = str(err.value)
    assert "config: fill: unknown setting 'min_view'" in message
    assert "FillConfig accepts: enabled, stride" in message and "min_views" in message


def test_values_are_type_checked_where_they_are_read():
    with pytest.raises(ConfigError, match=r"config: odometry.max_range: expected float, got 'far' \(str\)"):
        load_config(MapConfig, {"odometry": {"max_range": "far"}})
    with pytest.raises(ConfigError, match="expected bool, got 1"):
        load_config(MapConfig, {"fill": {"enabled": 1}})
    with pytest.raises(ConfigError, match=r"neighbor_search: expected one of 'direct1', 'direct7'.*'near'"):
        load_config(NdtConfig, {"neighbor_search": "near"})
    with pytest.raises(ConfigError, match=r"extrinsics: expected one of 'published', 'nominal', 'perturbed'"):
        load_config(SimConfig, {"extrinsics": "wrong"})
    assert load_config(MapConfig, {"odometry": {"max_range": 80}}).odometry.max_range == 80.0  # int is a float


def test_post_init_checks_are_config_errors():
    with pytest.raises(ConfigError, match="resolution must be positive"):
        load_config(NdtConfig, {"resolution": 0})
    with pytest.raises(ConfigError, match="config: scene: scene size_scale must be > 0"):
        load_config(SimConfig, {"scene": {"size_scale": -1}})
    assert issubclass(ConfigError, LidarbenchError)


def test_ground_truth_ndt_is_a_typed_section_over_its_own_defaults():
    gt = GroundTruthConfig()
    assert isinstance(gt.ndt, NdtConfig) and gt.ndt.neighbor_search is NeighborSearch.RADIUS
    changed = GroundTruthConfig.from_dict({"ndt": {"min_fitness": 0.4}})
    # the rest of the ground-truth NDT defaults stay, not NdtConfig's own (1 m cells, DIRECT7)
    assert (changed.ndt.min_fitness, changed.ndt.resolution, changed.ndt.scan_voxel) == (0.4, 0.75, 0.15)
    assert changed.ndt.neighbor_search is NeighborSearch.RADIUS
    with pytest.raises(ConfigError, match="config: ndt: unknown setting 'resolutoin'; NdtConfig accepts: resolution"):
        GroundTruthConfig.from_dict({"ndt": {"resolutoin": 1.0}})


def test_file_and_overrides(tmp_path):
    path = tmp_path / "gt.json"
    path.write_text(json.dumps({"ndt": {"resolution": 0.5}, "map": {"denoise": {"voxel": 0.02}}}))
    config = GroundTruthConfig.load(path, {"ndt.resolution": 1.25, "refine.enabled": True})
    assert (config.ndt.resolution, config.map.denoise.voxel, config.refine.enabled) == (1.25, 0.02, True)
    bare = tmp_path / "map.json"
    bare.write_text(json.dumps({"fill": {"enabled": False}}))  # a bare MapConfig is the map section
    assert GroundTruthConfig.load(bare).map.fill.enabled is False
    bare.write_text(json.dumps({"fill": {"enabled": "no"}}))
    with pytest.raises(ConfigError, match=f"{bare}: map.fill.enabled: expected bool"):
        GroundTruthConfig.load(bare)


def test_nested_tuples_of_dataclasses_and_paths():
    config = load_config(CalibrationConfig, {"stages": [{"voxel": 0.1, "max_distance": 0.3}], "sensors": ["Avia"]})
    assert config.stages == (GicpStage(0.1, 0.3),) and config.sensors == ("Avia",)
    with pytest.raises(ConfigError, match=r"stages.0: missing setting 'max_distance' of GicpStage"):
        load_config(CalibrationConfig, {"stages": [{"voxel": 0.1}]})
    sim = load_config(SimConfig, {"gnss_origin": [1, 2, 3], "motion": {"stop_duration_s": [1, 2]}})
    assert sim.gnss_origin == (1.0, 2.0, 3.0) and sim.motion.stop_duration_s == (1.0, 2.0)
    with pytest.raises(ConfigError, match="gnss_origin: expected a list of 3 values, got 2"):
        load_config(SimConfig, {"gnss_origin": [1, 2]})


def test_cli_flags_override_only_what_was_given():
    """A flag not passed leaves the config's default, so each default lives in its dataclass alone."""
    from lidarbench.cli import build_parser
    from lidarbench.commands._common import given
    from lidarbench.commands.build_map import map_config
    from lidarbench.commands.localize import NDT_FLAGS
    from lidarbench.commands.simulate import sim_overrides

    parser = build_parser()
    args = parser.parse_args(["localize", "b.bag", "--map", "m.pcd", "--out", "o.tum"])
    assert given(args, NDT_FLAGS) == {} and args.max_jump_deg is None
    args = parser.parse_args(["localize", "b.bag", "--map", "m.pcd", "--out", "o.tum", "--no-deskew",
                              "--neighbors", "radius"])
    assert given(args, NDT_FLAGS) == {"deskew": False, "neighbor_search": "radius"}

    args = parser.parse_args(["build-map", "b.bag", "--out", "o"])
    assert map_config(args) == MapConfig()
    args = parser.parse_args(["build-map", "b.bag", "--out", "o", "--no-fill", "--voxel", "0.05"])
    config = map_config(args)
    assert config.fill.enabled is False and config.denoise.voxel == 0.05

    args = parser.parse_args(["simulate", "--out", "o"])
    assert load_config(SimConfig, None, sim_overrides(args)) == SimConfig()
    args = parser.parse_args(["simulate", "--out", "o", "--seed", "3", "--ros2", "--no-imu", "--sensors", "os0,avia"])
    sim = load_config(SimConfig, None, sim_overrides(args))
    assert (sim.seed, sim.scene.seed, sim.fmt, sim.imus, sim.sensors) == (3, 3, "ros2", False, ("OS0", "Avia"))
    assert sim.duration_s == SimConfig().duration_s

    from lidarbench.pipeline.evaluation import RpeConfig

    from lidarbench.commands.ape import SCORING_FLAGS

    args = parser.parse_args(["rpe", "ref.tum", "est.tum"])
    assert given(args, SCORING_FLAGS) == {}
    args = parser.parse_args(["rpe", "ref.tum", "est.tum", "--delta-unit", "m", "--interpolate"])
    assert load_config(RpeConfig, None, given(args, SCORING_FLAGS)) == RpeConfig(delta_unit="m", interpolate=True)


def test_localize_flags_build_the_same_config_as_before():
    from lidarbench.cli import build_parser
    from lidarbench.commands._common import given
    from lidarbench.commands.localize import NDT_FLAGS

    args = build_parser().parse_args(["localize", "--scans", "d", "--map", "m.pcd", "--out", "o.tum",
                                      "--max-jump-deg", "5", "--resolution", "0.5"])
    overrides = {**given(args, NDT_FLAGS), "max_rotation_jump": math.radians(args.max_jump_deg)}
    config = load_config(NdtConfig, None, overrides)
    assert config == NdtConfig(resolution=0.5, max_rotation_jump=math.radians(5))
