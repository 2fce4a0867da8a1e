"""`lidarbench ape REF EST`: absolute pose error of a trajectory against a reference, as evo_ape.

REF and EST are trajectory files or bags: `lidarbench ape BAG --ref-topic T --est-topic T` scores two
topics of one bag (evo_ape bag BAG REF_TOPIC EST_TOPIC), `lidarbench ape BAG EST.tum --ref-topic T`
one topic against a file.

Exit codes: 0 scored; 1 the inputs are valid but cannot be scored with these settings (no matching
stamps, degenerate alignment, orientation needed but missing); 2 unreadable or invalid input (each
problem printed as file:line: problem).

Only argparse is imported at module level: the CLI imports every command module to build its
parser, and `lidarbench ape` must start fast (no scipy, pandas, pydantic, open3d, viser or server).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import Any

FORMATS = ("tum", "tiers_csv", "fastlio_csv", "kitti", "euroc")
STAT_ORDER = ("rmse", "mean", "median", "std", "min", "max", "sse")
ALIGNS = ("se3", "sim3", "scale", "origin", "none")
RELATIONS = ("trans", "rot", "full", "rot_part", "angle_deg", "angle_rad", "point_distance")
RELATION_HELP = (
    "trans: |translation of the error pose| (m; evo translation_part); rot or angle_deg: its rotation "
    "angle (deg); angle_rad: the same in rad; rot_part: |R - I| (evo rotation_part); full: |E - I| "
    "(evo full_transformation); point_distance: APE |p - q|, RPE the difference of the pair distances "
    "(m) (default: ApeConfig.pose_relation)"
)
# Read by lidarbench.cli before numpy loads. OpenBLAS's idle worker threads busy-wait 2**28 cycles (~0.1 s)
# before they sleep, and they start when numpy is imported: on a 2-core machine that spin slows our own start-up
# by 50-70 ms (measured: `import numpy` 0.17 s -> 0.12 s). Scoring makes a handful of BLAS calls, so the
# workers may sleep at once (2**4 cycles). The number of threads stays the default, so every BLAS result (e.g.
# the threaded dot product behind np.linalg.norm) is computed as in evo's process.
START_ENVIRONMENT = {"OPENBLAS_THREAD_TIMEOUT": "4"}
# Read by lidarbench.cli: the cyclic collector is paused while a score is computed (measured with
# `valgrind --tool=callgrind`: 1 % fewer instructions on GT_indoor06, 2 % with the freeze at exit in cli.entry).
PAUSE_GC = True
ALIGN_HELP = (
    "alignment of EST to REF before scoring: se3 = evo -a (default here, the paper's convention; evo's own "
    "default is none), sim3 = evo -as, scale = evo -s (scale correction only), origin = evo --align_origin, none"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ape",
        help="absolute pose error of a trajectory against a reference (evo_ape-identical numbers)",
        description="Associate, align and score EST against REF; numbers identical to evo 1.38.1's evo_ape. "
        "REF and EST are trajectory files (TUM, TIERS CSV, FAST-LIO CSV, KITTI, EuRoC) or topics of ROS1/ROS2 bags: "
        "`lidarbench ape BAG --ref-topic T --est-topic T`, or `lidarbench ape REF.tum BAG --est-topic T`.",
        epilog="exit codes: 0 scored, 1 cannot be scored with these settings, 2 invalid input",
    )
    add_common_arguments(parser)
    parser.add_argument(
        "--kitti", action="store_const", const=True,
        help="also compute the KITTI segment metric (100..800 m; %% and deg/100 m)",
    )
    parser.set_defaults(func=run)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by `ape` and `rpe`."""
    parser.add_argument("ref", metavar="REF", help="reference (ground-truth) trajectory file, or a bag")
    parser.add_argument(
        "est", metavar="EST", nargs="?", help="estimated trajectory file, or a bag (default: the bag REF)"
    )
    parser.add_argument(
        "--ref-topic",
        metavar="T",
        help="REF's topic when REF is a bag: PoseStamped, PoseWithCovarianceStamped, TransformStamped or "
        "Odometry, or TOPIC:PARENT.CHILD for a transform on a tf topic (e.g. /tf:map.base_link); ROS1 and ROS2",
    )
    parser.add_argument("--est-topic", metavar="T", help="EST's topic when EST (or REF alone) is a bag; as --ref-topic")
    # The scoring flags override ApeConfig / RpeConfig fields only when given: the defaults are the configs'.
    parser.add_argument("--align", choices=ALIGNS, help=ALIGN_HELP)
    parser.add_argument(
        "--max-diff",
        type=float,
        metavar="S",
        help="max. time difference of associated poses in seconds (default: ApeConfig.max_diff)",
    )
    parser.add_argument(
        "--offset",
        type=float,
        metavar="S",
        help="time offset added to EST's stamps for the association (default: none)",
    )
    parser.add_argument(
        "--n-to-align",
        type=int,
        metavar="N",
        help="fit the alignment on the first N matched poses only (default all)",
    )
    parser.add_argument("--ref-format", choices=FORMATS, help="format of REF (default: detected)")
    parser.add_argument("--est-format", choices=FORMATS, help="format of EST (default: detected)")
    parser.add_argument("--pose-relation", choices=RELATIONS, help=RELATION_HELP)
    parser.add_argument(
        "--repair-rotations",
        action="store_true",
        help="score KITTI rotation matrices as their nearest rotations (evo, and the default, score them as "
        "they are; reported as a warning)",
    )
    parser.add_argument(
        "--extrinsic",
        metavar="SENSOR",
        help="sensor EST was computed from (manifest key, e.g. OS1): its sensor-to-base_link "
        "extrinsic is applied to EST before alignment",
    )
    parser.add_argument(
        "--extrinsic-kind",
        default="published",
        metavar="published|nominal|FILE",
        help="which calibration --extrinsic takes: the manifest's published or nominal set, or a "
        "calibration.json written by `lidarbench calibrate` (or a twin's *.extrinsics.json) (default published)",
    )
    parser.add_argument(
        "--interpolate",
        action="store_const",
        const=True,
        help="interpolate the denser trajectory at the matched stamps instead of snapping",
    )
    parser.add_argument("--plot", metavar="OUT.png", help="save a plot: error over time and the xy path by error")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args: argparse.Namespace) -> int:
    return execute(args, "ape")


@dataclass
class Source:
    """One side of the comparison as read: a file or a bag topic."""

    label: str
    trajectory: Any
    format: str
    time_unit: str
    findings: list[Any]


def execute(args: argparse.Namespace, metric: str) -> int:
    """Read both inputs, score, print; shared by `ape` and `rpe`."""
    from lidarbench.pipeline.diagnostics import InputError
    from lidarbench.pipeline.errors import LidarbenchError
    from lidarbench.pipeline.evaluation import EvaluationError

    try:
        ref, est = read_sources(args)
        extrinsic = _extrinsic(args.extrinsic, args.extrinsic_kind) if args.extrinsic else None
    except InputError as e:
        for finding in e.findings:
            print(finding, file=sys.stderr)
        return 2
    except EvaluationError as e:
        print(f"lidarbench {metric}: error: {e}", file=sys.stderr)
        return 2
    except (LidarbenchError, OSError, KeyError, ValueError) as e:
        print(f"lidarbench {metric}: error: {_oserror(e)}", file=sys.stderr)
        return 2
    try:
        result = _evaluate(args, metric, ref.trajectory, est.trajectory, extrinsic)
    except EvaluationError as e:
        print(f"lidarbench {metric}: error: {e}", file=sys.stderr)
        return 1
    warnings = [str(f) for f in (*ref.findings, *est.findings)] + list(result.warnings)
    summary = result.to_dict()
    summary.update(
        ref_file=ref.label,
        est_file=est.label,
        ref_format=ref.format,
        est_format=est.format,
        ref_time_unit=ref.time_unit,
        est_time_unit=est.time_unit,
        warnings=warnings,
        extrinsic=args.extrinsic,
    )
    if args.plot:
        from lidarbench.pipeline.evaluation.plot import plot_errors

        plot_errors(result, metric, args.plot)
        summary["plot"] = args.plot
    if args.json:
        from lidarbench.commands._common import print_json

        print_json(summary)
    else:
        print(_table(summary, ref, est))
    return 0


def read_sources(args: argparse.Namespace) -> tuple[Source, Source]:
    """REF and EST from files or bag topics (see the module docstring)."""
    from lidarbench.pipeline.evaluation import EvaluationError

    est_path = args.est
    if est_path is None:
        if not (args.ref_topic and args.est_topic):
            raise EvaluationError("give EST, or a bag as REF with both --ref-topic and --est-topic")
        est_path = args.ref
    ref = _source(args.ref, args.ref_topic, args.ref_format, "REF", "--ref-topic", args.repair_rotations)
    est = _source(est_path, args.est_topic, args.est_format, "EST", "--est-topic", args.repair_rotations)
    return ref, est


def _source(path: str, topic: str | None, fmt: str | None, name: str, flag: str, repair: bool) -> Source:
    from lidarbench.pipeline.bags.kinds import is_bag
    from lidarbench.pipeline.evaluation import EvaluationError

    if is_bag(path):
        if not topic:
            from lidarbench.pipeline.bags.poses import pose_topics

            listing = ", ".join(t.spec for t in pose_topics(path)) or "none"
            raise EvaluationError(
                f"{name} {path} is a bag: choose its topic with {flag} (topics with poses: {listing})"
            )
        from lidarbench.pipeline.bags.poses import read_pose_topic

        trajectory, findings = read_pose_topic(path, topic)
        return Source(f"{path}:{topic}", trajectory, "bag", "s", findings)
    if topic:
        raise EvaluationError(f"{flag} {topic} given but {name} {path} is not a bag")
    from lidarbench.pipeline.trajectory import read_trajectory

    f = read_trajectory(path, fmt, repair_rotations=repair)
    return Source(path, f.trajectory, f.format, f.time_unit, list(f.findings))


def _extrinsic(sensor: str, kind: str) -> Any:
    if kind in ("published", "nominal"):
        # the manifest's lookup rules without pydantic validation: see pipeline.manifest_view
        from lidarbench.pipeline.manifest_view import extrinsic_matrix

        return extrinsic_matrix(sensor, kind)
    from lidarbench.pipeline.calibration.extrinsics import load_extrinsics
    from lidarbench.pipeline.manifest import load_manifest

    manifest = load_manifest()
    return load_extrinsics(kind, manifest).matrix(manifest, sensor)


def _oserror(e: Exception) -> str:
    if isinstance(e, OSError) and e.filename:
        return f"{e.filename}: {e.strerror or e}"
    return str(e.args[0] if isinstance(e, KeyError) and e.args else e)


SCORING_FLAGS = {"align": "align", "pose_relation": "pose_relation", "max_diff": "max_diff", "offset": "offset",
                 "n_to_align": "n_to_align", "interpolate": "interpolate", "kitti": "kitti", "delta": "delta",
                 "delta_unit": "delta_unit", "all_pairs": "all_pairs"}


def _evaluate(args: argparse.Namespace, metric: str, ref: Any, est: Any, extrinsic: Any) -> Any:
    from lidarbench.commands._common import given
    from lidarbench.pipeline.config import load_config
    from lidarbench.pipeline.evaluation import ApeConfig, RpeConfig, evaluate_ape, evaluate_rpe

    overrides = {**given(args, SCORING_FLAGS), "extrinsic": extrinsic}
    if metric == "rpe":
        return evaluate_rpe(ref, est, load_config(RpeConfig, None, overrides, where="flags"))
    return evaluate_ape(ref, est, load_config(ApeConfig, None, overrides, where="flags"))


def _table(s: dict[str, Any], ref: Source, est: Source) -> str:
    title = f"{s['metric'].upper()} w.r.t. {s['pose_relation']} ({s['unit']}), {s['align_title']}"
    if s["metric"] == "rpe":
        pairs = "all pairs" if s["all_pairs"] else "consecutive pairs"
        title += f", delta {s['delta']:g} {s['delta_unit']} ({s['pairs']} {pairs})"
    default = " (lidarbench's default; evo's default is none)" if s["align"] == "se3" else ""
    lines = [
        title,
        f"  alignment  {s['align']} = evo {s['align_evo_flags']}{default}",
        f"  reference  {ref.label}  [{ref.format}, {s['ref_poses']} poses, stamps {ref.time_unit}]",
        f"  estimate   {est.label}  [{est.format}, {s['est_poses']} poses, stamps {est.time_unit}]",
        f"  matched    {s['matched']} poses ({s['association']}), coverage {100 * s['coverage']:.1f} %",
    ]
    if s["align"] in ("se3", "sim3", "scale"):
        lines.append(f"  aligned on {s['aligned_poses']} poses, scale {s['scale']:.6f}")
    lines.append("")
    lines += [f"  {k:>7}  {s[k]:.6f}" for k in STAT_ORDER]
    lines.append("")
    if s["metric"] == "ape":
        lines.append(f"  points score {s['points']['score_percent']:.1f} % (Hilti-style)")
        if s.get("kitti"):
            k = s["kitti"]
            lines.append(f"  KITTI   {k['translation_percent']:.3f} %, {k['rotation_deg_per_100m']:.4f} deg/100 m")
    lines.append(f"  diverged     {'yes: ' + s['diverged_reason'] if s['diverged'] else 'no'}")
    if s.get("plot"):
        lines.append(f"  plot         {s['plot']}")
    if s["warnings"]:
        lines.append("warnings:")
        lines += [f"  - {w}" for w in s["warnings"]]
    return "\n".join(lines)
