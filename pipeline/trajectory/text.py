"""Raw bytes to checked text, and the mapping from data rows back to physical file lines."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from lidarbench.pipeline.diagnostics import InputError

UTF8_BOM = b"\xef\xbb\xbf"


def line_at(data: bytes, offset: int) -> int:
    """1-based line number of byte `offset`."""
    return data.count(b"\n", 0, offset) + 1


def check_text(data: bytes, path: str) -> bytes:
    """Return `data` without a UTF-8 byte-order mark; raise InputError for binary or non-UTF-8 input.

    A trajectory is plain text, so a NUL byte or bytes that are not UTF-8 mean the user picked the
    wrong file (a bag, an archive); the error names the first bad byte so they can check.
    """
    if data.startswith(UTF8_BOM):
        data = data[len(UTF8_BOM) :]
    nul = data.find(b"\x00")
    if nul >= 0:
        raise InputError.single(
            f"binary data (a NUL byte) at byte offset {nul}: this is not a text trajectory file",
            path,
            line_at(data, nul),
        )
    if not data.isascii():
        try:
            data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError.single(
                f"byte 0x{data[exc.start]:02x} at byte offset {exc.start} is not UTF-8 text: "
                "this is not a text trajectory file (or it uses another encoding)",
                path,
                line_at(data, exc.start),
            ) from None
    return data


def physical_lines(text: str) -> list[str]:
    """Lines split on '\\n' with any '\\r' of CRLF line ends removed (index 0 is line 1)."""
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]


def strip_comment(line: str) -> str:
    """The line without a '#' comment and surrounding white space."""
    cut = line.find("#")
    return (line if cut < 0 else line[:cut]).strip()


@dataclass
class LineMap:
    """Maps 0-based data rows to 1-based physical line numbers.

    `body` is the text that held the data rows, starting at line `first_line`. When every line of
    it is a data row the mapping is arithmetic; otherwise (comments, blank lines) it is computed
    once, on first use, because it is only needed to report a problem.
    """

    body: bytes
    first_line: int
    n_rows: int
    _rows: np.ndarray | None = field(default=None, repr=False)
    _simple: bool | None = field(default=None, repr=False)

    @classmethod
    def explicit(cls, lines: list[int]) -> LineMap:
        return cls(b"", 1, len(lines), np.asarray(lines, dtype=np.int64), False)

    def __call__(self, row: int) -> int:
        if self._simple is None:
            n_lines = self.body.count(b"\n") + (0 if self.body.endswith(b"\n") or not self.body else 1)
            self._simple = n_lines == self.n_rows
        if self._simple:
            return self.first_line + int(row)
        return int(self.rows()[row])

    def rows(self) -> np.ndarray:
        if self._rows is None:
            text = self.body.decode("utf-8")
            numbers = [i for i, ln in enumerate(physical_lines(text)) if strip_comment(ln)]
            self._rows = np.asarray(numbers, dtype=np.int64) + self.first_line
        return self._rows
