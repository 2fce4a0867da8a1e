"""`lidarbench ape REF EST`: absolute pose error of a trajectory against a reference, as evo_ape.

Exit codes: 0 scored; 1 the files are valid but cannot be scored with these settings (no matching
stamps, degenerate alignment, orientation needed but missing); 2 unreadable or invalid input (each
problem printed as file:line: problem).

Only argparse is imported at module level: the CLI imports every command module to build its
parser, and `lidarbench ape` must start fast (no scipy, pandas, open3d, viser or server).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

FORMATS = ("tum", "tiers_csv", "fastlio_csv", "kitti", "euroc")
STAT_ORDER = ("rmse", "mean", "median", "std", "min", "max", "sse")
ALIGN_TITLES = {
    "se3": "SE(3) Umeyama alignment",
    "sim3": "Sim(3) Umeyama alignment",
    "origin": "origin alignment",
    "none": "no alignment",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ape",
        help="absolute pose error of a trajectory against a reference (evo_ape-identical numbers)",
        description="Associate, align and score EST against REF; numbers identical to evo 1.38.1's evo_ape.",
        epilog="exit codes: 0 scored, 1 cannot be scored with these settings, 2 invalid input",
    )
    add_common_arguments(parser)
    parser.add_argument(
        "--kitti", action="store_true", help="also compute the KITTI segment metric (100..800 m; %% and deg/100 m)"
    )
    parser.set_defaults(func=run)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by `ape` and `rpe`."""
    parser.add_argument("ref", metavar="REF", help="reference (ground-truth) trajectory file")
    parser.add_argument("est", metavar="EST", help="estimated trajectory file")
    parser.add_argument(
        "--align",
        choices=list(ALIGN_TITLES),
        default="se3",
        help="alignment of EST to REF before scoring (default se3)",
    )
    parser.add_argument(
        "--max-diff",
        type=float,
        default=0.01,
        metavar="S",
        help="max. time difference of associated poses in seconds (default 0.01)",
    )
    parser.add_argument(
        "--offset",
        type=float,
        default=0.0,
        metavar="S",
        help="time offset added to EST's stamps for the association (default 0)",
    )
    parser.add_argument(
        "--n-to-align",
        type=int,
        default=None,
        metavar="N",
        help="fit the alignment on the first N matched poses only (default all)",
    )
    parser.add_argument("--ref-format", choices=FORMATS, help="format of REF (default: detected)")
    parser.add_argument("--est-format", choices=FORMATS, help="format of EST (default: detected)")
    parser.add_argument(
        "--pose-relation",
        choices=("trans", "rot", "full"),
        default="trans",
        help="trans: position error (m); rot: rotation angle (deg); full: |E - I| (default trans)",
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
        action="store_true",
        help="interpolate the denser trajectory at the matched stamps instead of snapping",
    )
    parser.add_argument("--plot", metavar="OUT.png", help="save a plot: error over time and the xy path by error")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args: argparse.Namespace) -> int:
    return execute(args, "ape")


def execute(args: argparse.Namespace, metric: str) -> int:
    """Read both files, score, print; shared by `ape` and `rpe`."""
    from lidarbench.pipeline.diagnostics import InputError
    from lidarbench.pipeline.evaluation import EvaluationError

    try:
        ref_file = _read(args.ref, args.ref_format)
        est_file = _read(args.est, args.est_format)
        extrinsic = _extrinsic(args.extrinsic, args.extrinsic_kind) if args.extrinsic else None
    except InputError as e:
        for finding in e.findings:
            print(finding, file=sys.stderr)
        return 2
    except (OSError, KeyError, ValueError) as e:
        print(f"lidarbench {metric}: error: {_oserror(e)}", file=sys.stderr)
        return 2
    try:
        result = _evaluate(args, metric, ref_file.trajectory, est_file.trajectory, extrinsic)
    except EvaluationError as e:
        print(f"lidarbench {metric}: error: {e}", file=sys.stderr)
        return 1
    warnings = [str(f) for f in (*ref_file.findings, *est_file.findings)] + list(result.warnings)
    summary = result.to_dict()
    summary.update(
        ref_file=str(args.ref),
        est_file=str(args.est),
        ref_format=ref_file.format,
        est_format=est_file.format,
        ref_time_unit=ref_file.time_unit,
        est_time_unit=est_file.time_unit,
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
        print(_table(summary, args, ref_file, est_file))
    return 0


def _read(path: str, fmt: str | None) -> Any:
    from lidarbench.pipeline.trajectory import read_trajectory

    return read_trajectory(path, fmt)


def _extrinsic(sensor: str, kind: str) -> Any:
    from lidarbench.pipeline.manifest import load_manifest

    manifest = load_manifest()
    if kind in ("published", "nominal"):
        return manifest.extrinsic(sensor, kind).matrix()
    from lidarbench.pipeline.calibration.extrinsics import load_extrinsics

    return load_extrinsics(kind, manifest).matrix(manifest, sensor)


def _oserror(e: Exception) -> str:
    if isinstance(e, OSError) and e.filename:
        return f"{e.filename}: {e.strerror or e}"
    return str(e.args[0] if isinstance(e, KeyError) and e.args else e)


def _evaluate(args: argparse.Namespace, metric: str, ref: Any, est: Any, extrinsic: Any) -> Any:
    from lidarbench.pipeline.evaluation import ApeConfig, RpeConfig, evaluate_ape, evaluate_rpe

    common = dict(
        align=args.align,
        pose_relation=args.pose_relation,
        max_diff=args.max_diff,
        offset=args.offset,
        n_to_align=args.n_to_align,
        interpolate=args.interpolate,
        extrinsic=extrinsic,
    )
    if metric == "rpe":
        return evaluate_rpe(ref, est, RpeConfig(**common, delta=args.delta, delta_unit=args.delta_unit))
    return evaluate_ape(ref, est, ApeConfig(**common, kitti=getattr(args, "kitti", False)))


def _table(s: dict[str, Any], args: argparse.Namespace, ref_file: Any, est_file: Any) -> str:
    title = f"{s['metric'].upper()} w.r.t. {s['pose_relation']} ({s['unit']}), {ALIGN_TITLES[s['align']]}"
    if s["metric"] == "rpe":
        title += f", delta {s['delta']:g} {s['delta_unit']} ({s['pairs']} pairs)"
    lines = [
        title,
        f"  reference  {args.ref}  [{ref_file.format}, {s['ref_poses']} poses, stamps {ref_file.time_unit}]",
        f"  estimate   {args.est}  [{est_file.format}, {s['est_poses']} poses, stamps {est_file.time_unit}]",
        f"  matched    {s['matched']} poses ({s['association']}), coverage {100 * s['coverage']:.1f} %",
    ]
    if s["align"] in ("se3", "sim3"):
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
