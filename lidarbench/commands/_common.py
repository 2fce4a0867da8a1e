"""Helpers shared by sub-commands: error reporting and JSON output."""

from __future__ import annotations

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


def print_json(obj: Any) -> None:
    # one write: json.dump with indent streams many small chunks to stdout
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")


def with_progress(desc: str, work: Callable[[Progress], T]) -> tuple[T | None, int]:
    """Run `work` under a CLI progress bar; the errors a user's input can cause become a message and an
    exit code (2, or 130 when cancelled) instead of a traceback. Returns (result, 0) on success."""
    from lidarbench.pipeline.diagnostics import InputError
    from lidarbench.pipeline.progress import Cancelled, TqdmProgress

    bar = TqdmProgress(desc=desc)
    try:
        return work(bar.as_progress()), 0
    except (InputError, OSError, ValueError, KeyError) as exc:
        return None, fail(str(exc).strip("'\""))
    except Cancelled as exc:
        return None, fail(str(exc), code=130)
    finally:
        bar.close()
