"""The `lidarbench` command. Each sub-command lives in lidarbench/commands/<name>.py and exposes
`register(subparsers)`; heavy libraries are imported only inside the command's run function so
that e.g. `lidarbench ape` stays import-light."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from lidarbench import commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lidarbench",
        description="Browse, regenerate ground truth for, and score SLAM on the TIERS multi-lidar dataset.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"lidarbench.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one sub-command. A LidarbenchError (what the user gave cannot be used) or an OSError (a file that
    cannot be read or written) becomes a one-line message and exit code 2; anything else is a programming
    error and raises with its traceback."""
    from lidarbench.commands._common import describe_os_error, fail
    from lidarbench.pipeline.errors import LidarbenchError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except LidarbenchError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(describe_os_error(exc))
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
