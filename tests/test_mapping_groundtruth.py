"""End to end on a short digital-twin recording: simulate -> build-map -> NDT -> report, and the
issue's accuracy targets asserted on the twin's exact truth (scene mesh and trajectory)."""

import json

import pytest
from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig, generate_ground_truth
from lidarbench.pipeline.progress import Cancelled, Progress


def short_twin(out_dir):
    from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig, simulate

    config = SimConfig(
        scene=SceneConfig("indoor_lab", seed=0),
        duration_s=10.0,
        seed=0,
        sensors=("OS0", "Avia"),
        resolution="512x10",
        ouster_images=False,
        motion=MotionConfig(initial_still_s=2.5, stop_every_s=3.0, stop_duration_s=(2.5, 2.5), ramp_s=1.0,
                            speed_mps=0.5),
    )  # fmt: skip
    return simulate(config, out_dir)


# the dense final map is on by default; said here so these tests check its files and figures whatever the default
DENSE = GroundTruthConfig.from_dict({"dense": {"enabled": True}})


def test_the_prior_map_is_lightened_only_when_the_dense_map_is_the_final_one() -> None:
    dense = GroundTruthConfig.from_dict({"dense": {"enabled": True}}).prior_map_config()
    assert dense.fill.stride == 10 and dense.denoise == GroundTruthConfig().map.denoise
    assert dense.odometry.frame_stride == 2
    alone = GroundTruthConfig.from_dict({"dense": {"enabled": False}})
    assert alone.prior_map_config() == alone.map and alone.map.fill.stride == 5
    assert alone.map.odometry.frame_stride == 1
    kept = GroundTruthConfig.from_dict({"dense": {"prior_fill_stride": 0, "prior_outlier_neighbors": None,
                                                  "prior_odometry_stride": 0}})  # fmt: skip
    assert kept.prior_map_config() == kept.map


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    return short_twin(tmp_path_factory.mktemp("twin"))


@pytest.fixture(scope="module")
def first_run(twin, tmp_path_factory):
    stages: list[str] = []
    progress = Progress(report=lambda stage, fraction, message: stages.append(stage))
    return generate_ground_truth(twin.bag, tmp_path_factory.mktemp("gt"), DENSE, progress), stages


@pytest.mark.slow
def test_groundtruth_on_a_short_twin_meets_the_targets(first_run):
    result, stages = first_run

    for name in ("odometry", "still detection", "submaps", "merge", "denoise", "localize"):
        assert any(name in s for s in stages), name
    for key in ("groundtruth_tum", "ndt_fitness_csv", "report_json", "report_png"):
        assert result.files[key].stat().st_size > 0
    for key in ("pcd", "ply", "submaps_tum", "submaps_csv", "json"):
        assert result.map.files[key].stat().st_size > 0

    report = json.loads(result.files["report_json"].read_text())
    print(json.dumps({k: report[k] for k in ("still_periods", "truth", "reference", "timings_s")}, indent=1))
    assert len(report["still_periods"]) >= 2
    truth = report["truth"]
    assert truth["map_surface"]["mean_m"] <= 0.01
    assert truth["translation_rmse_m"] <= 0.01
    assert truth["rotation_rmse_deg"] <= 0.2
    for period in report["still_periods"]:
        assert max(period["std"]) < 0.01
    assert report["reference"]["kind"] == "MOCAP"  # the twin's indoor scenes carry MOCAP
    assert report["reference"]["translation_rmse_m"] <= 0.01
    still = truth["still_intervals"]  # against the twin's own intervals (its *.sim.json)
    assert still["of"] >= 2 and still["found"] == still["of"], still
    assert 0.0 < truth["map_completeness"]["completeness"] <= 1.0
    # the report scores the dense final map and keeps the prior map's figures beside it
    assert result.files["map_dense_pcd"].stat().st_size > 0 and report["map_points"] == len(result.dense_points)
    prior = truth["prior_map"]
    assert prior["map_surface"]["points"] == report["prior_map_points"] == len(result.map.points)
    assert truth["map_completeness"]["completeness"] >= prior["map_completeness"]["completeness"]
    # wall and CPU seconds per stage (the CPU ones are what a loaded machine does not inflate)
    stages = {"odometry", "fill", "denoise", "build-map", "ndt", "dense map", "dense carve"}
    assert stages <= set(report["cpu_s"]) <= set(report["timings_s"])
    assert all(v >= 0.0 for v in report["cpu_s"].values()) and report["cpu_s"]["ndt"] > 0.0


@pytest.mark.slow
def test_the_same_bag_gives_bit_identical_ground_truth(twin, first_run, tmp_path):
    again = generate_ground_truth(twin.bag, tmp_path / "again", DENSE)
    first = first_run[0]
    assert again.files["groundtruth_tum"].read_bytes() == first.files["groundtruth_tum"].read_bytes()
    for key in ("pcd", "submaps_tum"):
        assert again.map.files[key].read_bytes() == first.map.files[key].read_bytes(), key
    assert again.files["map_dense_pcd"].read_bytes() == first.files["map_dense_pcd"].read_bytes()
    timing_free = [line.rsplit(",", 1)[0] for line in first.files["ndt_fitness_csv"].read_text().splitlines()]
    assert [line.rsplit(",", 1)[0] for line in again.files["ndt_fitness_csv"].read_text().splitlines()] == timing_free


@pytest.mark.slow
def test_build_map_stops_when_cancelled(twin, tmp_path):
    from lidarbench.pipeline.mapping.build import build_map

    polls = []

    def stop() -> bool:
        polls.append(1)
        return len(polls) > 3

    with pytest.raises(Cancelled, match="odometry"):
        build_map(twin.bag, tmp_path / "map", progress=Progress(should_stop=stop))
    assert not (tmp_path / "map" / "map.pcd").exists()


def test_a_missing_bag_is_a_clear_error(tmp_path):
    with pytest.raises(Exception, match="missing.bag"):
        generate_ground_truth(tmp_path / "missing.bag", tmp_path / "gt")
