"""Telling a trajectory file's format and row layout from its first lines."""

from __future__ import annotations

import re
from dataclasses import dataclass

from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.trajectory.formats import FORMATS, spec_for
from lidarbench.pipeline.trajectory.text import physical_lines, strip_comment

HEAD_BYTES = 1 << 16
_INT = re.compile(r"[+-]?\d+")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(nan|inf|infinity)", re.IGNORECASE)
_EUROC_HEADER = re.compile(r"p_RS_R|q_RS_w|#\s*timestamp\s*\[ns\]", re.IGNORECASE)


@dataclass(frozen=True)
class Layout:
    """How the rows of one file are laid out.

    body_offset/first_line: where the data rows start (after a non-comment header line, if any).
    comma: values separated by commas (else white space); single_space: exactly one space between
    values on the sniffed line (lets the fast parser use a plain ' ' separator); trailing_comma:
    the sniffed line ends with a separator (the TIERS CSVs).
    int_stamps: the first stamp is an integer (nanoseconds keep full precision as int64).
    """

    fmt: str
    detected: bool
    body_offset: int
    first_line: int
    comma: bool
    single_space: bool
    trailing_comma: bool
    int_stamps: bool
    n_values: int
    sniffed_line: int
    header: str | None = None


def split_fields(line: str, comma: bool) -> list[str]:
    """Cells of one data line; a trailing comma's empty last cell is dropped."""
    if not comma:
        return line.split()
    cells = [c.strip() for c in line.split(",")]
    if len(cells) > 1 and cells[-1] == "":
        cells.pop()
    return cells


@dataclass(frozen=True)
class _Head:
    """The first data row of a file and what comes before it."""

    index: int  # 0-based line of the first data row
    content: str  # that row without comment and surrounding white space
    comments: list[str]  # comment lines before it
    header: str | None  # a column-name row before it, if any
    header_index: int | None


def _first_data_line(head: str, path: str) -> _Head | None:
    """The first data row of `head`; None when `head` holds none."""
    comments: list[str] = []
    header: tuple[int, str] | None = None
    for i, raw in enumerate(physical_lines(head)):
        content = strip_comment(raw)
        if not content:
            if raw.strip():
                comments.append(raw.strip())
            continue
        first = re.split(r"[,\s]+", content)[0]
        if header is None and not _NUMBER.fullmatch(first):
            header = (i, content)  # a column-name row such as "timestamp,x,y,z,..."
            continue
        return _Head(i, content, comments, header[1] if header else None, header[0] if header else None)
    return None


def _sniff(data: bytes, path: str) -> _Head:
    """The first data row, looking at the first HEAD_BYTES (complete lines) and, if needed, all of it."""
    head_bytes = data[:HEAD_BYTES]
    if len(data) > HEAD_BYTES:
        head_bytes = head_bytes[: head_bytes.rfind(b"\n") + 1] or head_bytes
    found = _first_data_line(head_bytes.decode("utf-8", errors="replace"), path)
    if found is None and len(head_bytes) < len(data):
        found = _first_data_line(data.decode("utf-8", errors="replace"), path)
    if found is None:
        empty = not data.strip()
        raise InputError.single(
            "the file is empty" if empty else "no data rows: the file has only comments or blank lines", path
        )
    return found


def _guess_format(n: int, cells: list[str], headers: str, line: int, path: str) -> str:
    if n in (8, 17) and _EUROC_HEADER.search(headers):
        return "euroc"
    if n == 8:
        return "tum"
    if n == 17:
        return "euroc"
    if n == 12:
        return "kitti"
    if n == 11:
        stamp = cells[0].lstrip("+-")
        return "tiers_csv" if _INT.fullmatch(stamp) and len(stamp) >= 17 else "fastlio_csv"
    known = ", ".join(f"{s.name} ({s.expected_columns()})" for s in FORMATS.values())
    raise InputError.single(
        f"cannot tell the format: the first data row has {n} values; known formats: {known}. "
        "Check the file, or give its format explicitly",
        path,
        line,
    )


def detect_layout(data: bytes, path: str, fmt: str | None = None) -> Layout:
    """The layout of `data` (checked text bytes); the format is detected unless `fmt` is given."""
    if fmt is not None:
        spec_for(fmt)
    head = _sniff(data, path)
    comma = "," in head.content
    cells = split_fields(head.content, comma)
    headers = "\n".join([*head.comments, head.header or ""])
    chosen = fmt or _guess_format(len(cells), cells, headers, head.index + 1, path)
    body_offset, first_line = 0, 1
    if head.header_index is not None:
        body_offset = _offset_of_line(data, head.header_index + 1)
        first_line = head.header_index + 2
    return Layout(
        fmt=chosen,
        detected=fmt is None,
        body_offset=body_offset,
        first_line=first_line,
        comma=comma,
        single_space=not comma and " ".join(cells) == head.content,
        trailing_comma=comma and head.content.endswith(","),
        int_stamps=bool(_INT.fullmatch(cells[0])),
        n_values=len(cells),
        sniffed_line=head.index + 1,
        header=head.header,
    )


def _offset_of_line(data: bytes, index: int) -> int:
    """Byte offset where the 0-based line `index` starts."""
    offset = 0
    for _ in range(index):
        offset = data.index(b"\n", offset) + 1
    return offset
