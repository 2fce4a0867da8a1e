"""The `lidarbench` command. Each sub-command lives in lidarbench/commands/<name>.py and exposes
`register(subparsers)`; heavy libraries are imported only inside the command's run function so
that e.g. `lidarbench ape` stays import-light. When the command line names a sub-command, only that
module is imported (a whole-process `lidarbench ape` is timed against evo_ape: every other
command's imports would count); `lidarbench --help` and unknown names build the full parser."""

from __future__ import annotations

import argparse
import functools
import gc
import importlib
import os
import sys
from types import ModuleType

from lidarbench import commands


def command_names() -> list[str]:
    """Sub-command module names, from the files of lidarbench/commands (no pkgutil: it costs an import)."""
    names = set()
    for path in commands.__path__:
        for entry in os.scandir(path):
            stem, dot, ext = entry.name.partition(".")
            if dot and ext == "py" and not stem.startswith("_"):
                names.add(stem)
    return sorted(names)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with the terminal width found without `shutil`: argparse imports shutil (and with it
    bz2, lzma and zlib) for shutil.get_terminal_size when it makes a formatter, which it does for every
    add_argument; ~3 ms of a `lidarbench ape` run. The width is shutil's: $COLUMNS, else stdout's terminal,
    else 80 columns."""

    def __init__(self, prog: str, indent_increment: int = 2, max_help_position: int = 24,
                 width: int | None = None) -> None:
        super().__init__(prog, indent_increment, max_help_position, terminal_columns() - 2 if width is None else width)


def terminal_columns() -> int:
    try:
        columns = int(os.environ["COLUMNS"])
    except (KeyError, ValueError):
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns
        except (AttributeError, ValueError, OSError):
            columns = 0
    return columns or 80


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    return _build(only)[0]


def _build(only: str | None) -> tuple[argparse.ArgumentParser, set[str]]:
    """The parser and the sub-command names it knows."""
    parser = argparse.ArgumentParser(
        prog="lidarbench",
        description="Browse, regenerate ground truth for, and score SLAM on the TIERS multi-lidar dataset.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=functools.partial(argparse.ArgumentParser, formatter_class=HelpFormatter))
    for name in [only] if only else command_names():
        module = importlib.import_module(f"lidarbench.commands.{name}")
        module.register(sub)
    return parser, set(sub.choices)


def _named_command(argv: list[str]) -> str | None:
    """The module of the sub-command `argv` starts with, when it is one (e.g. build-map -> build_map)."""
    if not argv or argv[0].startswith("-"):
        return None
    name = argv[0].replace("-", "_")
    return name if name in command_names() else None


def apply_start_environment(module: ModuleType | None) -> None:
    """Set the environment variables a command module asks for in its START_ENVIRONMENT (a dict), unless the
    user set them. Only before numpy is imported: the variables are read when a library loads, and a process
    that already has numpy (a test, a notebook calling main) must not hand them to its later children."""
    if "numpy" in sys.modules:
        return
    for key, value in getattr(module, "START_ENVIRONMENT", {}).items():
        os.environ.setdefault(key, value)


def main(argv: list[str] | None = None) -> int:
    """Run one sub-command. A LidarbenchError (what the user gave cannot be used) or an OSError (a file that
    cannot be read or written) becomes a one-line message and exit code 2; anything else is a programming
    error and raises with its traceback.

    A command module with PAUSE_GC = True (a short run that makes few reference cycles, e.g. `ape`) runs with
    the cyclic garbage collector paused: during its imports the collector would rescan every new module
    object again and again. The collector's state is restored afterwards."""
    argv = sys.argv[1:] if argv is None else list(argv)
    named = _named_command(argv)
    module = importlib.import_module(f"lidarbench.commands.{named}") if named else None
    apply_start_environment(module)
    pause = getattr(module, "PAUSE_GC", False) and gc.isenabled()
    if pause:
        gc.disable()
    try:
        return _run(argv, named)
    finally:
        if pause:
            gc.enable()


def _run(argv: list[str], named: str | None) -> int:
    from lidarbench.commands._common import describe_os_error, fail
    from lidarbench.pipeline.errors import LidarbenchError

    parser, names = _build(named)
    if argv and argv[0] not in names:  # a module registering under another name than its file's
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


def entry() -> int:
    """The console script's (and `python -m lidarbench`'s) entry: `main`, after which the process ends.

    Before the exit every object the cyclic collector tracks is frozen: the interpreter's last collection
    would otherwise walk all of them (numpy's and every imported module's) only to free memory the operating
    system takes back anyway (measured: 4 % of the instructions of `lidarbench ape` on GT_indoor06). Callers
    that go on running (tests, notebooks) call `main`, which leaves the collector as it is."""
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(entry())
