"""CSV text row by row, with what the csv module refuses turned into a one-line reason.

The csv module raises ``_csv.Error`` on a field longer than its limit (128 KiB), on a bare
carriage return inside an unquoted field, and on a few other malformed inputs; every parser
of uploaded CSV reads through :func:`csv_rows`, so each of them answers those with its own
error naming the row (and the column where it can tell) instead of a crash.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass


@dataclass
class CsvSyntaxError(Exception):
    """A row the csv module could not read: ``line`` as a line of the file (header = 1),
    ``column`` the 0-based index of the offending cell when it is known."""

    line: int
    column: int | None
    reason: str

    def describe(self, header: Sequence[str] | None) -> str:
        """``row 3, column rz: …``, the column named by ``header`` when there is one."""
        where = f"row {self.line}"
        if self.column is not None:
            name = (
                header[self.column]
                if header is not None and self.column < len(header)
                else str(self.column + 1)
            )
            where += f", column {name}"
        return f"{where}: {self.reason}"


def field_limit_chars() -> int:
    """The csv module's field size limit (131,072 characters unless someone changed it)."""
    return csv.field_size_limit()


def csv_rows(text: str) -> Iterator[tuple[int, list[str]]]:
    """``(line, cells)`` of every row of ``text`` (a leading BOM is dropped), ``line`` the
    file line the row ends on; raises :class:`CsvSyntaxError` where the csv module fails."""
    current = [""]

    def lines() -> Iterator[str]:
        for line in io.StringIO(text.lstrip("\ufeff")):
            current[0] = line
            yield line

    reader = csv.reader(lines())
    row_start = 1
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            raise _syntax_error(reader.line_num, row_start, current[0], exc) from None
        yield reader.line_num, row
        row_start = reader.line_num + 1


def _syntax_error(line: int, row_start: int, raw: str, exc: csv.Error) -> CsvSyntaxError:
    limit = field_limit_chars()
    if "field larger than field limit" in str(exc):
        column = None
        if row_start == line:
            # The row is this one line: its cells are the comma-separated parts (a quoted
            # comma before the long cell would shift the count; no number needs one).
            column = next((i for i, cell in enumerate(raw.split(",")) if len(cell) > limit), None)
        return CsvSyntaxError(
            line, column, f"a field longer than {limit} characters (no value needs that many)"
        )
    if "new-line character seen in unquoted field" in str(exc):
        return CsvSyntaxError(
            line, None, "a line break inside a field that is not quoted (a lone carriage return?)"
        )
    return CsvSyntaxError(line, None, f"not readable as CSV ({exc})")


def column_rows(
    text: str, columns: Sequence[str], error: type[ValueError]
) -> Iterator[tuple[int, list[str]]]:
    """``(line, cells)`` of each non-blank data row of ``text``: the stripped cells of
    ``columns`` (named by the header, any order, case-insensitive), ``line`` as a line of the
    file (header = 1).

    Raises
    ------
    error
        One line naming the row and column and the reason: a missing column, a missing value,
        an empty file, or text the csv module refuses.
    """
    index: list[int] | None = None
    header: list[str] | None = None
    rows = csv_rows(text)
    while True:
        try:
            line, row = next(rows)
        except StopIteration:
            break
        except CsvSyntaxError as exc:
            # A field past the csv module's limit, a bare carriage return: the row, not a crash.
            raise error(exc.describe(header)) from None
        if not row or all(not cell.strip() for cell in row):
            continue
        if index is None:
            header = [cell.strip().lower() for cell in row]
            missing = [c for c in columns if c not in header]
            if missing:
                raise error(
                    f"header: missing column{'s' if len(missing) > 1 else ''} "
                    f"{', '.join(missing)} (need {','.join(columns)})"
                )
            index = [header.index(c) for c in columns]
            continue
        cells = []
        for name, i in zip(columns, index, strict=True):
            cell = row[i].strip() if i < len(row) else ""
            if cell == "":
                raise error(f"row {line}, column {name}: missing value")
            cells.append(cell)
        yield line, cells
    if index is None:
        raise error(f"header: the file is empty (need {','.join(columns)})")


def number_cell(cell: str, line: int, column: str, error: type[ValueError]) -> float:
    """The finite number in ``cell``; ``error`` naming the row and column otherwise."""
    try:
        value = float(cell)
    except ValueError:
        raise error(f"row {line}, column {column}: {cell!r} is not a number") from None
    if not math.isfinite(value):
        raise error(f"row {line}, column {column}: {cell!r} is not finite")
    return value
