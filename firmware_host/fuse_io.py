"""The CSV files of ``midspan fuse``: strict reading with errors that name the
file, the line and the problem, and atomic writing."""
from __future__ import annotations

import csv
import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from fusion.errors import InputError


@dataclass
class Table:
    path: str
    columns: dict[str, np.ndarray]
    lines: np.ndarray  # file line number of each row (1-based; the header is line 1)

    def __len__(self) -> int:
        return len(self.lines)


def read_table(path: str, required: list[str], optional: list[str] = (), integer: tuple[str, ...] = ()) -> Table:
    """Read the named numeric columns of a CSV with a header row; other columns are ignored."""
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror or exc}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader, None)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputError(path, 1, f"not a CSV file: {exc}") from None
        if header is None or not any(h.strip() for h in header):
            raise InputError(path, 1, "empty file: expected a header row with " + ", ".join(required))
        names = [h.strip() for h in header]
        for col in required:
            if col not in names:
                # repr() for a name with control characters: a raw \x0b or \r would
                # break the one-line message over lines (or inject terminal escapes)
                shown = ", ".join(n if n.isprintable() else repr(n) for n in names)
                raise InputError(path, 1, f"missing column '{col}' (the header has: {shown})")
        wanted = [c for c in list(required) + list(optional) if c in names]
        idx = {c: names.index(c) for c in wanted}
        data: dict[str, list[float]] = {c: [] for c in wanted}
        lines: list[int] = []
        try:
            for row in reader:
                line = reader.line_num
                if not row or all(not f.strip() for f in row):
                    continue
                if len(row) < len(names):
                    raise InputError(path, line, f"expected {len(names)} fields, found {len(row)}")
                for c, i in idx.items():
                    text = row[i].strip()
                    try:
                        v = float(text)
                    except ValueError:
                        raise InputError(path, line, f"column {c}: {text!r} is not a number") from None
                    if not math.isfinite(v):
                        raise InputError(path, line, f"column {c}: {text!r} is not a finite number")
                    if c in integer and v != int(v):
                        raise InputError(path, line, f"column {c}: {text!r} is not a whole number")
                    data[c].append(v)
                lines.append(line)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputError(path, reader.line_num, f"unreadable CSV: {exc}") from None
    if not lines:
        raise InputError(path, None, "no data rows after the header")
    return Table(path, {c: np.asarray(v) for c, v in data.items()}, np.asarray(lines))


def check_increasing(t: Table, col: str = "time_s") -> None:
    x = t.columns[col]
    bad = np.nonzero(np.diff(x) <= 0)[0]
    if len(bad):
        i = int(bad[0]) + 1
        what = "duplicated" if x[i] == x[i - 1] else "goes backwards"
        raise InputError(t.path, int(t.lines[i]),
                         f"{col} {x[i]!r} {what} (previous row {x[i - 1]!r}); times must increase strictly")


def median_rate_hz(t: Table, col: str = "time_s") -> float:
    x = t.columns[col]
    if len(x) < 2:
        raise InputError(t.path, int(t.lines[0]), "a single row is not a stream (need at least 2)")
    return 1.0 / float(np.median(np.diff(x)))


def write_csv_atomic(path: str, header: list[str], columns: list[np.ndarray], fmts: list[str]) -> None:
    """Write columns to ``path`` via a temporary file in the same folder, then rename."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".fused-", suffix=".csv", dir=folder)
    try:
        with os.fdopen(fd, "w") as fh:
            np.savetxt(fh, np.column_stack(columns), delimiter=",", fmt=fmts,
                       header=",".join(header), comments="")
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
