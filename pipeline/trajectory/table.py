"""Reading the numbers of a trajectory file into a table, fast when the file is clean.

Two vectorised parsers: numpy's C `loadtxt` for small files, where pandas' import (0.2-0.5 s)
would cost more than the parse, and pandas' C parser for large ones (3-6x faster per line).
Their result is checked with whole-array operations. Only when they fail (or find something odd)
does a line-by-line pass run, which is slow but knows, for every problem, the line, the column and
the offending cell.
"""

from __future__ import annotations

import io
import math
import re
import sys
import warnings
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.diagnostics import Finding, InputError, Severity
from lidarbench.pipeline.trajectory.detect import Layout, split_fields
from lidarbench.pipeline.trajectory.formats import FormatSpec
from lidarbench.pipeline.trajectory.report import group_by_message
from lidarbench.pipeline.trajectory.text import LineMap, physical_lines, strip_comment

ENGINES = ("auto", "numpy", "pandas", "python")
# Below this size numpy's loadtxt plus no pandas import is faster than pandas (measured break-even
# ~5 MB, i.e. ~50,000 TUM lines).
SMALL_FILE_BYTES = 4_000_000
_INT = re.compile(r"[+-]?\d+")


@dataclass
class Table:
    """values: (N, k) float64 with k one of the format's column counts; int_stamps: the exact
    integer stamps (int64) when the file's stamps are integers, else None; line_of: row -> line;
    engine: the parser that produced it ("numpy", "pandas" or "python")."""

    values: np.ndarray
    int_stamps: np.ndarray | None
    line_of: LineMap
    engine: str = "python"


def read_table(data: bytes, layout: Layout, spec: FormatSpec, path: str, engine: str = "auto") -> Table:
    """The numeric table of `data`; raises InputError with every problem found."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, not {engine!r}")
    body = data[layout.body_offset :]
    if engine == "auto":
        engine = _auto_engine(len(body))
    if layout.n_values in spec.column_counts:
        table = None
        if engine == "numpy":
            table = _read_numpy(body, layout, spec)
        elif engine == "pandas":
            table = next(filter(None, (_read_pandas(body, layout, spec, sep) for sep in _separators(layout))), None)
        if table is not None:
            table.engine = engine
            return table
    return _read_lines(body, layout, spec, path)


def _auto_engine(size: int) -> str:
    # pandas parses ~3x faster per line; only its import makes numpy the better choice, so once
    # some other code has imported it (a server, a notebook) pandas wins at every size.
    if size > SMALL_FILE_BYTES or "pandas" in sys.modules:
        return "pandas"
    return "numpy"


def _wants_int_stamps(layout: Layout, spec: FormatSpec) -> bool:
    return layout.int_stamps and spec.stamp_unit != "index"


def _checked(values: np.ndarray, int_stamps: np.ndarray | None, body: bytes, layout: Layout) -> Table | None:
    if values.ndim != 2 or values.shape[1] != layout.n_values or not np.isfinite(values).all():
        return None
    return Table(values, int_stamps, LineMap(body, layout.first_line, len(values)))


def _read_numpy(body: bytes, layout: Layout, spec: FormatSpec) -> Table | None:
    """The table via numpy.loadtxt, or None when anything is off (the line pass then says what).

    A file whose sniffed line has single spaces is first read with " " as the delimiter: loadtxt's
    tokenizer is 7 % cheaper than with its any-white-space rule (valgrind, GT_indoor06.csv). Any other
    spacing on a later line makes that read fail, and the white-space rule reads it again."""
    n = layout.n_values
    int_stamps = _wants_int_stamps(layout, spec)
    fields: list[tuple] = [("s", np.int64), ("v", np.float64, (n - 1,))] if int_stamps else [("v", np.float64, (n,))]
    if layout.trailing_comma:
        fields.append(("end", "U1"))  # the cell after the trailing comma; must be empty
    rows = None
    for delimiter in [","] if layout.comma else [" ", None] if layout.single_space else [None]:
        rows = _loadtxt(body, np.dtype(fields), delimiter)
        if rows is not None:
            break
    if rows is None:
        return None
    if layout.trailing_comma and np.char.strip(rows["end"]).any():
        return None
    if int_stamps:
        values = np.empty((len(rows), n))
        values[:, 0] = rows["s"]
        values[:, 1:] = rows["v"]
        return _checked(values, rows["s"].copy(), body, layout)
    return _checked(np.ascontiguousarray(rows["v"]), None, body, layout)


def _loadtxt(body: bytes, dtype: np.dtype, delimiter: str | None) -> np.ndarray | None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" is reported by the line pass
            return np.loadtxt(io.BytesIO(body), dtype=dtype, delimiter=delimiter, comments="#", encoding="utf-8",
                              ndmin=1)
    except ValueError:
        return None


def _separators(layout: Layout) -> list[str]:
    if layout.comma:
        return [","]
    return [" ", r"\s+"] if layout.single_space else [r"\s+"]


def _read_pandas(body: bytes, layout: Layout, spec: FormatSpec, separator: str) -> Table | None:
    """The table via pandas, or None when anything is off (the line pass then says what)."""
    import pandas as pd  # imported here: only reading a large file should pay for it

    n = layout.n_values
    dtypes: dict[int, object] = {i: np.float64 for i in range(n)}
    if _wants_int_stamps(layout, spec):
        dtypes[0] = np.int64
    if layout.comma:
        dtypes[n] = object  # the empty cell after a trailing comma, if any
    try:
        frame = pd.read_csv(
            io.BytesIO(body),
            sep=separator,
            header=None,
            comment="#",
            engine="c",
            dtype=dtypes,
            skipinitialspace=layout.comma,
            na_filter=layout.comma,
            low_memory=False,  # one pass instead of chunks that are concatenated afterwards
        )
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return None
    if frame.shape[1] == n + 1 and frame.iloc[:, n].isna().all():
        frame = frame.iloc[:, :n]
    if frame.shape[1] != n or list(frame.dtypes) != [dtypes[i] for i in range(n)]:
        return None
    values = np.empty((len(frame), n))
    for i in range(n):  # column by column: faster than DataFrame.to_numpy's interleaving
        values[:, i] = frame[i].to_numpy()
    int_stamps = frame.iloc[:, 0].to_numpy() if dtypes[0] is np.int64 else None
    return _checked(values, int_stamps, body, layout)


def _number(cell: str) -> float | None:
    """The value of one cell, or None when it is not a plain decimal number."""
    if "_" in cell or not cell:
        return None
    try:
        return float(cell)
    except ValueError:
        return None


def _read_lines(body: bytes, layout: Layout, spec: FormatSpec, path: str) -> Table:
    rows: list[list[float]] = []
    ints: list[int] | None = [] if spec.stamp_unit != "index" else None
    lines: list[int] = []
    problems: list[tuple[str, Finding]] = []
    for index, raw in enumerate(physical_lines(body.decode("utf-8"))):
        content = strip_comment(raw)
        if not content:
            continue
        line = layout.first_line + index
        cells = split_fields(content, layout.comma)
        if len(cells) not in spec.column_counts:
            problems.append(("wrong column count", _column_count_error(spec, len(cells), path, line)))
            continue
        row = _parse_cells(cells, spec, path, line, problems)
        if row is None:
            continue
        rows.append(row)
        lines.append(line)
        if ints is not None:
            if _INT.fullmatch(cells[0]):
                ints.append(int(cells[0]))
            else:
                ints = None  # some stamp is not an integer: use the float values throughout
    findings: list[Finding] = []
    group_by_message(findings, problems)
    if findings:
        raise InputError(findings)
    if len({len(r) for r in rows}) > 1:
        raise InputError.single(
            f"rows have different numbers of columns ({sorted({len(r) for r in rows})}); "
            f"a {spec.name} file must use one layout throughout",
            path,
        )
    values = np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)
    int_stamps = np.asarray(ints, dtype=np.int64) if ints else None
    return Table(values, int_stamps, LineMap.explicit(lines))


def _column_count_error(spec: FormatSpec, found: int, path: str, line: int) -> Finding:
    return Finding(
        Severity.ERROR,
        f"expected {spec.expected_columns()} columns for {spec.summary}; found {found}",
        path,
        line,
    )


def _parse_cells(
    cells: list[str], spec: FormatSpec, path: str, line: int, problems: list[tuple[str, Finding]]
) -> list[float] | None:
    row: list[float] = []
    for column, cell in enumerate(cells, start=1):
        value = _number(cell)
        if value is None:
            message = f"{spec.column_label(column)}: {cell!r} is not a number"
            problems.append(("non-numeric cells", Finding(Severity.ERROR, message, path, line, column)))
            return None
        if not math.isfinite(value):
            kind = "NaN" if math.isnan(value) else "infinite"
            message = f"{spec.column_label(column)}: {cell!r} is {kind}; every value must be a finite number"
            problems.append(("NaN or infinite values", Finding(Severity.ERROR, message, path, line, column)))
            return None
        row.append(value)
    return row
