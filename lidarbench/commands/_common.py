"""Helpers shared by sub-commands: error reporting and JSON output."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from lidarbench.pipeline.progress import Progress

T = TypeVar("T")


def fail(message: str, code: int = 2) -> int:
    print(f"lidarbench: error: {message}", file=sys.stderr)
    return code


def given(args: argparse.Namespace, keys: dict[str, str]) -> dict[str, Any]:
    """Config overrides from the flags the user passed: `keys` maps an argparse dest to a (dotted) config
    key; a flag left at its "not given" default (None) overrides nothing, so defaults live in the configs."""
    return {key: getattr(args, dest) for dest, key in keys.items() if getattr(args, dest, None) is not None}


def describe_os_error(exc: OSError) -> str:
    """"PATH: reason" when the error names its file (open() puts the path apart from the message)."""
    if exc.filename and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


def print_json(obj: Any) -> None:
    # one write: json.dump with indent streams many small chunks to stdout
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")


def with_progress(desc: str, work: Callable[[Progress], T]) -> tuple[T | None, int]:
    """Run `work` under a CLI progress bar; a cancellation becomes exit code 130. User errors (LidarbenchError,
    OSError) pass on to `lidarbench.cli.main`, which prints them. Returns (result, 0) on success."""
    from lidarbench.pipeline.progress import Cancelled, TqdmProgress

    bar = TqdmProgress(desc=desc)
    try:
        return work(bar.as_progress()), 0
    except Cancelled as exc:
        return None, fail(str(exc), code=130)
    finally:
        bar.close()
