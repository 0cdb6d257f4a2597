"""One TOML table read key by key: the reader under cell files (:mod:`app.config.cell`) and
scenarios (:mod:`app.sim.scenario`).

A getter takes a key, checks the value's kind and range, and returns it (times ``scale``: the
file's unit to SI) or the default. A problem is a :class:`core.validation.Issue` on the dotted
key (``limits.force_cap_n``), carrying the value given. :meth:`TomlTable.done` reports the keys
nobody read: in a safety file a typo such as ``force_cap_N`` must not silently leave the
default in force.

The two files grew their own readers and their users learnt their messages, so the one reader
keeps both ways, chosen per file:

- what happens to a problem: a cell file collects every problem into a list (one run lists
  everything wrong with the file); a scenario raises at its first (``raise_as``);
- how a problem reads: :class:`Wording` (:data:`CELL_WORDING`, :data:`SCENARIO_WORDING`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, overload

from core.validation import Issue

__all__ = [
    "CELL_WORDING",
    "SCENARIO_WORDING",
    "TomlTable",
    "Wording",
    "is_number",
    "unit_of",
]

#: Unit text shown in range messages, by key suffix (longest suffix first wins).
_UNITS: tuple[tuple[str, str], ...] = (
    ("_mm_per_s2", " mm/s²"),
    ("_mm_per_s", " mm/s"),
    ("_rad_per_s", " rad/s"),
    ("_n_s_per_m", " N·s/m"),
    ("_n_per_m", " N/m"),
    ("_mm_rad", ""),
    ("_mm", " mm"),
    ("_hz", " Hz"),
    ("_nm", " N·m"),
    ("_kg", " kg"),
    ("_n", " N"),
    ("_s", " s"),
)


class _Missing:
    pass


_MISSING: Any = _Missing()


def unit_of(key: str) -> str:
    """The unit a key names by its suffix, as shown after a number (``" mm/s"``), or ``""``."""
    for suffix, text in _UNITS:
        if key.endswith(suffix):
            return text
    return ""


def is_number(value: object) -> bool:
    """An int or a float, not a bool (TOML's ``true`` is not 1)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _kind_name(value: object) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


@dataclass(frozen=True)
class Wording:
    """How a reader's messages read; each field is one way the cell file's and the scenario's
    messages differ.

    Attributes
    ----------
    got : str
        How the value given follows the reason: ``", got {}"`` or ``" (got {})"``.
    show_containers : bool
        A table shows as "a table" and an array element by element, floats as ``%g``;
        otherwise as Python prints them.
    joined_ranges : bool
        A range reads as one phrase with the key's unit ("must be positive and at most
        500 Hz, got 0", the value as ``%g``); otherwise the first bound broken, without unit
        ("must be positive (got 0)", then "must be at most 10 (got 20)").
    integer : str
        What a whole number is called ("a whole number", "an integer").
    quoted_choices : bool
        The choices of a string are quoted (``'sim', 'ur'``) or bare (``ur, ideal``).
    expected : str
        Before the list of keys read, after "unknown key" (``"expected one of: "``).
    table_got_kind : bool
        A value that should be a table shows as its kind ("got an array"), not itself.
    array_item_got : bool
        An array holding a non-number shows that item ("must hold finite numbers (got 'a')"),
        not the array with its expected length ("must hold 3 finite numbers, got [1, 'a']").
    """

    got: str
    show_containers: bool
    joined_ranges: bool
    integer: str
    quoted_choices: bool
    expected: str
    table_got_kind: bool
    array_item_got: bool

    def show(self, value: object) -> str:
        """A value as the file wrote it."""
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, str):
            return repr(value)
        if isinstance(value, float):
            return f"{value:g}"
        if self.show_containers:
            if isinstance(value, dict):
                return "a table"
            if isinstance(value, list):
                return "[" + ", ".join(self.show(v) for v in value) + "]"
        return str(value)

    def given(self, value: object) -> str:
        """The tail of a message showing ``value``."""
        return self.got.format(self.show(value))

    def out_of_range(
        self,
        key: str,
        value: object,
        bounds: _Bounds,
        integer: bool,
    ) -> str | None:
        """Why ``value`` (a finite number) is outside ``bounds``, or None."""
        x = float(value)  # type: ignore[arg-type]
        lo, hi = bounds.lo, bounds.hi
        below = lo is not None and (x <= lo if bounds.lo_open else x < lo)
        above = hi is not None and (x >= hi if bounds.hi_open else x > hi)
        beyond = bounds.abs_below is not None and abs(x) >= bounds.abs_below
        if not (below or above or beyond):
            return None
        if self.joined_ranges:
            unit = "" if integer else unit_of(key)
            return f"must be {bounds.phrase(unit)}" + self.got.format(f"{x:g}")
        if below:
            assert lo is not None
            if lo == 0 and not integer:
                text = "positive" if bounds.lo_open else "zero or positive"
            else:
                text = f"above {lo:g}" if bounds.lo_open else f"at least {lo:g}"
        elif above:
            text = f"below {hi:g}" if bounds.hi_open else f"at most {hi:g}"
        else:
            text = f"less than {bounds.abs_below:g} in magnitude"
        return f"must be {text}" + self.given(value)

    def choices(self, choices: Sequence[str]) -> str:
        return ", ".join(repr(c) if self.quoted_choices else c for c in choices)

    def not_a_table(self, value: object) -> str:
        shown = _kind_name(value) if self.table_got_kind else self.show(value)
        return "must be a table" + self.got.format(shown)

    def unknown(self, known: Sequence[str], context: str) -> str:
        expected = f" ({self.expected}{', '.join(known)})" if known else ""
        return f"unknown key{context}{expected}"


#: Cell files (:mod:`app.config.cell`).
CELL_WORDING = Wording(
    got=", got {}",
    show_containers=True,
    joined_ranges=True,
    integer="a whole number",
    quoted_choices=True,
    expected="expected one of: ",
    table_got_kind=False,
    array_item_got=False,
)

#: Scenarios (:mod:`app.sim.scenario`).
SCENARIO_WORDING = Wording(
    got=" (got {})",
    show_containers=False,
    joined_ranges=False,
    integer="an integer",
    quoted_choices=False,
    expected="expected one of ",
    table_got_kind=True,
    array_item_got=True,
)


@dataclass(frozen=True)
class _Bounds:
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    abs_below: float | None = None

    def phrase(self, unit: str) -> str:
        """The bounds as one phrase: "positive and at most 500 Hz", "0–50 kg"."""
        lo, hi = self.lo, self.hi
        if hi is not None:
            top = f"below {hi:g}{unit}" if self.hi_open else f"at most {hi:g}{unit}"
            if lo is None:
                return top
            if lo == 0 and self.lo_open:
                return f"positive and {top}"
            if self.lo_open:
                return f"above {lo:g}{unit} and {top}"
            return f"at least {lo:g}{unit} and {top}" if self.hi_open else f"{lo:g}–{hi:g}{unit}"
        if lo is not None:
            if lo == 0:
                return "positive" if self.lo_open else "zero or positive"
            return f"above {lo:g}{unit}" if self.lo_open else f"at least {lo:g}{unit}"
        return f"less than {self.abs_below:g}{unit} in magnitude"


class TomlTable:
    """One TOML table read key by key.

    Parameters
    ----------
    data : dict
        The table as :mod:`tomllib` read it.
    prefix : str
        Its dotted key in the file (``""`` at the top).
    wording : Wording
        How its messages read.
    errors : list of Issue, optional
        Collect every problem here (the reader then goes on with the default).
    raise_as : callable, optional
        Raise ``raise_as(issue)`` at the first problem instead. Exactly one of the two.
    """

    def __init__(
        self,
        data: dict[str, Any],
        prefix: str = "",
        *,
        wording: Wording,
        errors: list[Issue] | None = None,
        raise_as: Callable[[Issue], Exception] | None = None,
    ) -> None:
        if (errors is None) == (raise_as is None):
            raise TypeError("TomlTable: give errors (collect) or raise_as (first), not both")
        self.data = data
        self.prefix = prefix
        self.wording = wording
        self.errors = errors
        self.raise_as = raise_as
        #: The keys read so far, in the order asked for.
        self.known: list[str] = []
        #: Whether a problem of this table was reported.
        self.failed = False

    def _child(self, data: dict[str, Any], k: str) -> TomlTable:
        return TomlTable(
            data, self.key(k), wording=self.wording, errors=self.errors, raise_as=self.raise_as
        )

    # -- problems ----------------------------------------------------------------------------

    def key(self, k: str) -> str:
        """The dotted key of ``k`` in this table."""
        return f"{self.prefix}.{k}" if self.prefix else k

    def issue(self, k: str | Sequence[str], reason: str, value: object = _MISSING) -> Issue:
        """The problem ``reason`` with key ``k`` (or keys) of this table, as an Issue on the
        dotted keys; no key: the table itself."""
        names = (k,) if isinstance(k, str) else tuple(k)
        fields = tuple(self.key(n) for n in names) or ((self.prefix,) if self.prefix else ())
        if value is _MISSING:
            return Issue(fields, reason)
        return Issue(fields, reason, value)

    def error(self, k: str | Sequence[str], reason: str, value: object = _MISSING) -> None:
        """Report a problem with ``k``: collected, or raised when the reader stops at its first."""
        self.failed = True
        issue = self.issue(k, reason, value)
        if self.raise_as is not None:
            raise self.raise_as(issue)
        assert self.errors is not None
        self.errors.append(issue)

    def fail(self, k: str | Sequence[str], reason: str, value: object = _MISSING) -> Exception:
        """The exception for a problem that ends reading (``raise t.fail(...)``); only for a
        reader that stops at its first problem."""
        if self.raise_as is None:
            raise TypeError("TomlTable.fail: this reader collects its problems (use error)")
        self.failed = True
        return self.raise_as(self.issue(k, reason, value))

    # -- keys --------------------------------------------------------------------------------

    def has(self, k: str) -> bool:
        """Whether the table gives ``k``; ``k`` counts as read either way."""
        if k not in self.known:
            self.known.append(k)
        return k in self.data

    def take(self, k: str) -> object:
        """The raw value of ``k`` (marked read), or the missing marker."""
        return self.data[k] if self.has(k) else _MISSING

    def done(self, context: str = "") -> None:
        """Report every key nobody read; ``context`` follows "unknown key" ("for kind = 'ur'")."""
        for k in self.data:
            if k not in self.known:
                self.error(k, self.wording.unknown(self.known, context))

    # -- getters -----------------------------------------------------------------------------

    def number(
        self,
        k: str,
        default: float | None = None,
        *,
        lo: float | None = None,
        lo_open: bool = False,
        hi: float | None = None,
        hi_open: bool = False,
        abs_below: float | None = None,
        scale: float = 1.0,
        required: bool = False,
    ) -> float | None:
        """A finite number within the bounds, times ``scale``; or ``default`` (already scaled)."""
        w = self.wording
        v = self.take(k)
        if v is _MISSING:
            if required:
                self.error(k, "required")
            return default
        if not is_number(v):
            self.error(k, "must be a number" + w.given(v), v)
            return default
        x = float(v)  # type: ignore[arg-type]
        if not math.isfinite(x):
            self.error(k, "must be finite" + w.given(v), v)
            return default
        bounds = _Bounds(lo, lo_open, hi, hi_open, abs_below)
        reason = w.out_of_range(k, v, bounds, integer=False)
        if reason is not None:
            self.error(k, reason, v)
            return default
        return x * scale

    def real(self, k: str, default: float, **bounds: Any) -> float:
        """:meth:`number` with a default: never None."""
        x = self.number(k, default, **bounds)
        return default if x is None else x

    def integer(self, k: str, default: int, *, lo: int, hi: int | None = None) -> int:
        """A whole number in ``lo``–``hi``, or ``default``."""
        w = self.wording
        v = self.take(k)
        if v is _MISSING:
            return default
        if isinstance(v, bool) or not isinstance(v, int):
            self.error(k, f"must be {w.integer}" + w.given(v), v)
            return default
        reason = w.out_of_range(k, v, _Bounds(lo=lo, hi=hi), integer=True)
        if reason is not None:
            self.error(k, reason, v)
            return default
        return v

    @overload
    def string(self, k: str, default: str, choices: Sequence[str] | None = None) -> str: ...
    @overload
    def string(self, k: str, default: None, choices: Sequence[str] | None = None) -> str | None: ...
    def string(
        self, k: str, default: str | None, choices: Sequence[str] | None = None
    ) -> str | None:
        """A string (one of ``choices`` if given), or ``default``; None as the default makes
        the key required."""
        w = self.wording
        v = self.take(k)
        if v is _MISSING:
            if default is None:
                self.error(k, "required")
            return default
        if not isinstance(v, str):
            self.error(k, "must be a string" + w.given(v), v)
            return default
        if choices is not None and v not in choices:
            self.error(k, f"must be one of {w.choices(choices)}" + w.got.format(repr(v)), v)
            return default
        return v

    def host(self, k: str) -> str:
        """A required host name or address (no spaces); ``"-"`` when bad or missing."""
        v = self.string(k, None)
        if v is not None and (not v.strip() or any(c.isspace() for c in v)):
            reason = "must be a host name or address without spaces" + self.wording.given(v)
            self.error(k, reason, v)
            return "-"
        return v or "-"

    def boolean(self, k: str, default: bool) -> bool:
        v = self.take(k)
        if v is _MISSING:
            return default
        if not isinstance(v, bool):
            self.error(k, "must be true or false" + self.wording.given(v), v)
            return default
        return v

    def vector(
        self,
        k: str,
        default: tuple[float, ...],
        length: int,
        *,
        position_limit: float | None = None,
        scale_position: float = 1.0,
    ) -> tuple[float, ...]:
        """An array of ``length`` finite numbers, or ``default``; the first three (a position)
        are scaled by ``scale_position`` and bounded by ``position_limit`` (file units) in
        magnitude."""
        w = self.wording
        v = self.take(k)
        if v is _MISSING:
            return default
        if not isinstance(v, list) or len(v) != length:
            self.error(k, f"must be an array of {length} numbers" + w.given(v), v)
            return default
        for item in v:
            if not (is_number(item) and math.isfinite(float(item))):
                if w.array_item_got:
                    self.error(k, "must hold finite numbers" + w.given(item), v)
                else:
                    self.error(k, f"must hold {length} finite numbers" + w.given(v), v)
                return default
        values = [float(x) for x in v]
        if position_limit is not None:
            worst = max(abs(x) for x in values[:3])
            if worst > position_limit:
                self.error(
                    k,
                    f"position must be within ±{position_limit:g}{unit_of(k) or ' mm'} "
                    f"(millimetres, not metres?)" + w.given(v),
                    v,
                )
                return default
        n = min(3, length)
        return tuple([x * scale_position for x in values[:n]] + values[n:])

    def table(self, k: str) -> TomlTable | None:
        """The sub-table ``k``, or None when absent (or not a table: then a problem)."""
        v = self.take(k)
        if v is _MISSING:
            return None
        if not isinstance(v, dict):
            self.error(k, self.wording.not_a_table(v), v)
            return None
        return self._child(v, k)

    def table_or_empty(self, k: str) -> TomlTable:
        """The sub-table ``k``, empty when absent (or not a table: then a problem)."""
        return self.table(k) or self._child({}, k)
