"""Findings about user input: warnings and errors that name the file, line and problem."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from lidarbench.pipeline.errors import LidarbenchError


class Severity(str, Enum):
    WARNING = "warning"
    ERROR = "error"


@dataclass(frozen=True)
class Finding:
    """One problem found in an input file. `line` is 1-based; None when it concerns the whole file."""

    severity: Severity
    message: str
    path: str | None = None
    line: int | None = None
    column: int | None = None

    def __str__(self) -> str:
        where = self.path or "<input>"
        if self.line is not None:
            where += f":{self.line}"
            if self.column is not None:
                where += f":{self.column}"
        return f"{where}: {self.severity.value}: {self.message}"

    def to_dict(self) -> dict[str, object]:
        return {
            "severity": self.severity.value,
            "message": self.message,
            "path": self.path,
            "line": self.line,
            "column": self.column,
        }


@dataclass
class Diagnostics:
    """Collects findings while reading one input."""

    path: str | None = None
    findings: list[Finding] = field(default_factory=list)

    def warn(self, message: str, line: int | None = None, column: int | None = None) -> None:
        self.findings.append(Finding(Severity.WARNING, message, self.path, line, column))

    def error(self, message: str, line: int | None = None, column: int | None = None) -> None:
        self.findings.append(Finding(Severity.ERROR, message, self.path, line, column))

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity is Severity.ERROR]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity is Severity.WARNING]

    def raise_if_errors(self) -> None:
        if self.errors:
            raise InputError(self.findings)


class InputError(LidarbenchError):
    """Raised when an input cannot be used; carries every finding (errors first)."""

    def __init__(self, findings: list[Finding]) -> None:
        self.findings = sorted(findings, key=lambda f: f.severity is not Severity.ERROR)
        errors = [f for f in self.findings if f.severity is Severity.ERROR]
        head = str(errors[0]) if errors else "invalid input"
        more = f" (and {len(errors) - 1} more errors)" if len(errors) > 1 else ""
        super().__init__(head + more)

    @classmethod
    def single(cls, message: str, path: str | Path | None = None, line: int | None = None) -> InputError:
        return cls([Finding(Severity.ERROR, message, str(path) if path else None, line)])
