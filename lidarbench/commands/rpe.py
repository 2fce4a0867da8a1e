"""`lidarbench rpe REF EST`: relative pose error over pose pairs `--delta` apart, as evo_rpe
(consecutive pairs chosen on the aligned estimate). Same options and exit codes as `ape`."""

from __future__ import annotations

import argparse

from lidarbench.commands.ape import PAUSE_GC, START_ENVIRONMENT, add_common_arguments, execute

__all__ = ["PAUSE_GC", "START_ENVIRONMENT", "register", "run"]  # the first two: read by lidarbench.cli, as ape's


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "rpe",
        help="relative pose error (drift) of a trajectory against a reference (evo_rpe-identical numbers)",
        description="Associate, align and score the relative motion of EST against REF over pairs DELTA apart; "
        "numbers identical to evo 1.38.1's evo_rpe (consecutive pairs, or --all-pairs).",
        epilog="exit codes: 0 scored, 1 cannot be scored with these settings, 2 invalid input",
    )
    add_common_arguments(parser)
    parser.add_argument("--delta", type=float, help="distance between the poses of a pair (default: RpeConfig.delta)")
    parser.add_argument(
        "--delta-unit",
        choices=("frames", "m"),
        help="unit of --delta: frames or metres of travelled path (default: RpeConfig.delta_unit)",
    )
    parser.add_argument(
        "--all-pairs",
        action="store_const",
        const=True,
        help="evo_rpe --all_pairs: a pair from every pose (the pose DELTA frames later, or the one closest to "
        "DELTA m of path within 10 %%) instead of consecutive pairs",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return execute(args, "rpe")
