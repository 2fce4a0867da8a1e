"""Settings of the prior-map pipeline, one dataclass per stage, loaded (JSON, overrides) by pipeline.config."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lidarbench.pipeline.config import config_dict, load_config


@dataclass
class OdometryConfig:
    """KISS-ICP on the spinning lidar; our own constant-velocity deskew from per-point times."""

    min_range: float = 0.5
    # KISS-ICP's own default; cropping shorter (60 m) loses a long corridor's end walls and the odometry
    # then slides along the corridor even while the platform stands still
    max_range: float = 100.0
    voxel_size: float | None = None  # None: KISS-ICP's rule, max_range / 100
    # off: deskewing each frame by KISS-ICP's last increment fed its errors back and the odometry lost track in
    # the turns of the 15 s realistic hall and road twins (seed 301, bench/odometry.py: APE 130 mm and 1.17 m
    # deskewed, 25 mm and 59 mm not, at 0.7x and 0.2x the CPU time), although the same deskew with the true motion
    # halves a frame's distance to the surface; these poses are only the rough ones (NDT deskews on its own)
    deskew: bool = False
    max_points_per_voxel: int = 20
    # KISS-ICP's adaptive threshold starts at 2 m and grows with jerky hand-held motion, which makes
    # point-to-point ICP slow and biased indoors; a fixed correspondence threshold suits slow platforms.
    fixed_threshold: float | None = 0.3
    initial_threshold: float = 1.0
    # one thread: KISS-ICP's parallel reduction sums in a run-dependent order (poses differ by ~6e-11 m after
    # 60 frames and the map by mm after a full run), and a second thread saved no CPU time on a 1024x10 OS0
    num_threads: int = 1
    max_iterations: int = 500  # KISS-ICP's ICP iteration cap (its default)
    # 1e-3 instead of KISS-ICP's 1e-4: on the hall twin (seed 301) 3.5x less CPU, and the odometry no longer
    # diverged in the turn (APE 2.1 m -> 0.13 m, deskewed); the rough poses need cm, not 0.1 mm, increments
    convergence: float = 1e-3
    # every n-th frame is registered (and the last), the poses of the others interpolated between them: KISS-ICP
    # is most of the prior map's time, and where the dense map is the final one these poses only start the still
    # detection, the Avia submaps' and fill frames' registration and NDT (GroundTruthConfig.prior_map_config)
    frame_stride: int = 1


@dataclass
class StillConfig:
    """When the platform is still: IMU quiet and odometry not gliding, for long enough.

    The paper thresholds the Avia IMU acceleration at 0.01 m/s^2 on all axes. A BMI088's white noise is about
    0.02 m/s^2 per sample at 200 Hz, so no single sample passes that; here the acceleration is smoothed over
    `smooth_s` and its spread over a window of `window_s` around each sample is tested, against the larger of
    `accel_threshold` and `noise_factor` sigmas of the smoothed noise estimated from the recording itself (a
    noisier IMU raises its own floor instead of losing every still period). A standing pushed cart sways
    sub-millimetre at 0.3-0.8 Hz (about 5e-3 m/s^2), well under either; a rolling one vibrates at 0.2-1.7 m/s^2."""

    gyro_threshold: float = 0.03  # rad/s, max |w - bias| (smoothed) over the window
    # rad/s, max deviation of the smoothed rate from its window mean: rolling wheels shake the rate, standing
    # does not (an ICM-20948/BMI088's 0.002 rad/s noise is 6e-4 smoothed over 10 samples)
    gyro_deviation_threshold: float = 0.01
    max_gyro_bias: float = 0.02  # rad/s, the largest bias taken off (MEMS turn-on biases reach ~0.01)
    accel_threshold: float = 0.04  # m/s^2, max deviation of smoothed acceleration from the window mean
    # a threshold is at least this many sigmas of the smoothed white noise: the window maximum of 3 axes of
    # Gaussian noise stays under 4 sigma
    noise_factor: float = 5.0
    noise_window_s: float = 0.5  # the white noise is the RMS of sample differences over such windows ...
    noise_quantile: float = 0.1  # ... at this quantile (the quietest windows: motion only adds to it)
    # m/s: the odometry vetoes where its positions (median of velocity_median_frames frames) over velocity_span_s
    # fit a line of this speed whose displacement exceeds glide_fit_ratio times the fit's RMS residual. A still
    # platform's scan-matching jitter stays under 0.2 m/s on corridor twins, a moving cart's 5th percentile is
    # 0.55 m/s; an odometry oscillating about a standing platform (deskewed KISS-ICP on the 15 s realistic indoor
    # twin, seed 301: +-1 m in z at 1.4 m/s while the IMU saw nothing) is no line and does not veto.
    velocity_threshold: float = 0.3
    velocity_span_s: float = 1.0
    velocity_median_frames: int = 5
    glide_fit_ratio: float = 4.0
    smooth_s: float = 0.05
    # 0.25 s: the max-filter over this window ends a period ~0.13 s before the IMU sees motion; 0.3 s and a 0.1 s
    # margin found only 87 % of a 2.5 s still interval of the indoor twin (0.25 s: 94 %), while the slow start of
    # a 1.5 s ramp that 0.25 s lets in moved the corridor twin's platform by 3-5 mm
    window_s: float = 0.25
    min_duration_s: float = 1.0
    margin_s: float = 0.0  # trimmed from both ends of each period


@dataclass
class SubmapConfig:
    min_range: float = 0.5
    max_range: float = 60.0
    max_frames: int = 0  # 0: every frame of the still period
    voxel: float = 0.0  # voxel-mean per submap to bound memory, 0 keeps every return (best for the surface fit)


@dataclass
class MergeConfig:
    """GICP of each submap against the growing map, coarse to fine."""

    registration_type: str = "GICP"
    coarse_resolution: float = 0.2
    coarse_max_distance: float = 1.0
    fine_resolution: float = 0.05
    fine_max_distance: float = 0.25
    max_iterations: int = 50
    fitness_distance: float = 0.05
    num_threads: int = 1  # small_gicp's multi-threaded downsampling and reductions are not bit-reproducible
    min_fitness: float = 0.3  # a submap below this is reported as poorly matched
    # GICP may move a submap's centroid at most max_correction_m + max_correction_per_m * the path travelled since
    # the nearest submap in the map (KISS-ICP drifts well under 1 % of that); beyond, it is left out (poor) and
    # retried against the map plus the OS0 fill. Held-out hall/351 (15 s realistic): the second submap, 2.6 cm
    # from the truth at its rough pose, slid 3.1 m along the hall's columns at 0.60 fitness and went into the map
    max_correction_m: float = 0.5
    max_correction_per_m: float = 0.02


@dataclass
class SeeThroughConfig:
    """Voxels seen through a planar surface are dropped from the dense map (mapping/seethrough.py)."""

    enabled: bool = True
    # m, cells a plane is fitted in: a facade's pane holds a return every 0.1-0.3 m (most beams pass it, some are
    # dropped), so a line of sight through it meets few occupied cells, while a 1 m patch of it is a clear plane
    plane_cell_m: float = 1.0
    plane_min_points: int = 30
    # the least variance over the summed three: 2 cm noise across a full 1 m cell is 0.003 (the road's glass
    # 0.0016-0.0036), foliage 0.008-0.009
    plane_max_flatness: float = 0.005
    # m, the least half-width (sqrt(3) standard deviations of its points) along both of a patch's axes: a trunk
    # seen from one side is a thin strip, planar enough, that lines of sight pass beside. Voxels within 2 cm of
    # the true surface dropped, flatness 0.01 and no least half-width -> these: forest/381 (25 s) 201 k -> 11 k
    # of 4.6 M, corridor/382 52 k -> 9.6 k of 1.8 M, road/372 58 k -> 41 k of 5.2 M (mirror ghosts removed 29.5
    # k -> 29.2 k of 37.1 k), road/373 19 k -> 16 k (32.3 k -> 31.5 k of 45.3 k)
    plane_min_half_m: float = 0.2
    # m added to a patch's half-width (its points' spread): a sparse sample's spread falls short of the cell's
    # edge, and a line crossing there would pass between two patches of one pane
    plane_edge_m: float = 0.05
    # m, how far beyond the plane a voxel must be: a pane sits a few centimetres in front of its wall, a mirror
    # ghost metres behind it
    min_behind_m: float = 0.5
    end_margin_m: float = 0.5  # the last metres of the line, where the voxel's own surface is
    # m from the observer; farther voxels are kept: what is seen through glass is as often the real wall behind
    # a glass building as a mirror ghost, and the ghosts the road's facades make are nearer (road/372, 25 s,
    # voxels seen through a patch at 20-40 m: 28.2 k of the 34.2 k ghosts 0.2 m or more off the true surface,
    # and 46.3 k of 1.28 M real voxels; at 40-60 m: 18 ghosts and 73.7 k of 134 k real voxels). A voxel whose
    # surface crosses the patch at right angles (the floor seen through a shop window) is dropped too:
    # exempting those kept the ghosts of walls at right angles to the facade (road/373: 20.3 k of 45.3 k ghosts
    # removed with the exemption, 30.7 k without, and 9.6 k more of 4.4 M real voxels dropped)
    max_range_m: float = 40.0


@dataclass
class CarveConfig:
    """Free-space carving of the filled map (mapping/carve.py): cells seen through by keyframes are removed."""

    enabled: bool = True
    cell_m: float = 0.05
    az_bins: int = 1024  # an OS0's columns at 1024x10
    el_bins: int = 128  # its beams
    # a beam "passed" a cell when it returned this much beyond it: well over the 2 cm range noise and the
    # spread of ranges within one bin on a surface seen at a slant
    margin_m: float = 0.15
    margin_per_m: float = 0.02
    max_range_m: float = 40.0
    min_free: int = 2
    # a beam passed a cell only when the nearest return in every bin within reach_bins of its direction was beyond
    # it: on a wall seen at a grazing angle one bin spans a metre of range, and the cell's computed bin against the
    # bin beside it (farther along the wall) voted the wall away
    reach_bins: int = 0


@dataclass
class FillConfig:
    """OS0 frames filling what the Avia never faced. On by default: a forward-looking Avia seen from a few
    still poses covers too little of a 360-degree OS0 scan for NDT to lock on to."""

    enabled: bool = True
    stride: int = 5  # every stride-th OS0 frame is registered (a keyframe)
    # frames from each kept keyframe on that take its correction and add their points (1: the keyframe only;
    # stride: every frame). More frames fill more of the observed surface, but each carries its keyframe's
    # registration error: corridor/301 (real, odometry off by 26 deg after the turn) 1 -> map mean 7 mm,
    # completeness 0.35; 5 -> 18.5 mm, 0.40
    frames_per_key: int = 1
    min_gap: float = 0.1  # only OS0 points farther than this from the Avia map are added
    voxel_resolution: float = 0.3  # VGICP voxel map the OS0 frames are registered against
    source_resolution: float = 0.1  # OS0 frame downsampling for registration
    # a frame is kept only when VGICP agrees with the odometry prior and matched enough of the frame: a
    # registration that slid far from the prior or found few correspondences places the frame wrongly, and
    # every such point lands in "new space" (so the min_gap test cannot catch it)
    min_inlier_fraction: float = 0.1  # first frames overlap only the Avia's ~70-degree view
    # between the prior (odometry increment since the last kept frame) and VGICP; KISS-ICP's yaw is off by
    # up to ~5 degrees in a fast turn, which VGICP must be free to correct (0.3 m / 2 deg kept no frame
    # after the corridor twin's turn and NDT then lost the map)
    max_correction_m: float = 1.0
    max_correction_deg: float = 10.0
    # added points are kept only in voxels that at least min_views kept frames agree on: a single badly
    # placed frame then cannot add a ghost surface; 1 disables the consensus
    # (corridor twin: 0.1 m x 3 views -> map mean 9 mm; 0.2 m x 2 views -> 34 mm; none -> 125 mm;
    # forest twin with the gates above: 6 mm, against 1353 mm before)
    consensus_voxel: float = 0.1
    min_views: int = 3
    # a keyframe whose points near the Avia map (within residual_overlap_m) sit off it by more than
    # max_residual_m in the median is misregistered, whatever VGICP's inlier count says (the Avia surfaces are
    # the averaged, trusted part of the map); fewer than residual_min_points near it: no test
    residual_overlap_m: float = 0.2
    max_residual_m: float = 0.03
    residual_min_points: int = 200
    group_voxel: float = 0.01  # each kept keyframe's frames reduced to voxel means of this edge
    carve: CarveConfig = field(default_factory=CarveConfig)


@dataclass
class DenoiseConfig:
    """Outlier removal, then each map point projected on the plane fitted to its neighbourhood (this is
    what averages the range noise of many frames away), then a voxel mean."""

    # 8 neighbours, not 20: the k-NN query of the 1 cm map was 12.8 of the 18.4 s of denoise on a 10 s indoor
    # twin, and 8 removes the same stray returns (indoor_lab/302 real: map mean 2.98 -> 3.02 mm, completeness
    # 0.622 -> 0.619)
    nb_neighbors: int = 8
    std_ratio: float = 2.5
    surface_cell: float = 0.07  # plane-fit cell (m), fitted over its 3x3x3 block; 0 disables the projection
    surface_max_curvature: float = 0.1  # lambda_min / sum(lambda); above it a point is left as it is
    surface_min_points: int = 10
    voxel: float = 0.01


@dataclass
class MapConfig:
    spinning: str = "OS0-128"
    solid_state: str = "Avia"
    imu: str = "Avia"
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    still: StillConfig = field(default_factory=StillConfig)
    submap: SubmapConfig = field(default_factory=SubmapConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    fill: FillConfig = field(default_factory=FillConfig)
    denoise: DenoiseConfig = field(default_factory=DenoiseConfig)

    def to_dict(self) -> dict[str, Any]:
        return config_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> MapConfig:
        return load_config(cls, data, overrides)

    @classmethod
    def load(cls, path: Path, overrides: Mapping[str, Any] | None = None) -> MapConfig:
        return load_config(cls, Path(path), overrides)
