"""The physical range of every number of a recipe version, declared once.

The service refuses a value outside its range (:func:`range_error`, a hard check: 422 naming
the field and the range), the API schema publishes each range in the OpenAPI document
(``minimum``/``maximum``), and docs/recipes.md lists them (a test compares the table with
:data:`RANGES`). The engineer's cell limits narrow some of them further; the ranges are what no
cell may run, whatever its limits: a typing slip (``force_ramp_s: 1e9``), a value that lets the
tool stay in contact without moving (a ramp of an hour, a cruise speed of 1 µm/s), or one that
leaves the tool on the part (``retract_mm: 0``).

Units are the API's: mm, s, N, bar, rpm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from core.job import MAX_RAMP_S, MIN_RETRACT_M
from core.poses import MM_PER_M
from core.profile import MIN_RAMP_S


@dataclass(frozen=True)
class FieldRange:
    """``low < value ≤ high`` when ``low_open``, else ``low ≤ value ≤ high``, in ``unit``."""

    low: float
    high: float
    unit: str
    low_open: bool = False
    integer: bool = False

    def contains(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high

    @property
    def text(self) -> str:
        """The range as docs/recipes.md writes it: ``> 0, ≤ 500``."""
        return f"{'>' if self.low_open else '≥'} {_number(self.low)}, ≤ {_number(self.high)}"

    def json_schema(self) -> dict[str, Any]:
        """The range as JSON Schema keywords (what the OpenAPI document shows)."""
        low = "exclusiveMinimum" if self.low_open else "minimum"
        return {low: self.low, "maximum": self.high}

    def describe(self) -> str:
        """``above 0 and at most 10 s``: the words a refusal uses."""
        unit = "" if self.unit == "—" else f" {self.unit}"
        low = f"above {_number(self.low)}" if self.low_open else f"at least {_number(self.low)}"
        return f"{low} and at most {_number(self.high)}{unit}"


def _number(value: float) -> str:
    """``0``, ``10``, ``1e-06``, ``10 000``: as short as it is exact."""
    if value == int(value) and abs(value) < 1e6:
        whole = int(value)
        return f"{whole:,}".replace(",", " ") if abs(whole) >= 10_000 else str(whole)
    return f"{value:g}"


#: Field → its range. Why each bound (the cell limits, checked as well, are usually tighter):
RANGES: dict[str, FieldRange] = {
    # A force sensor on a UR arm reads a few hundred newtons at most.
    "force_n": FieldRange(0.0, 500.0, "N", low_open=True),
    # Slower than 1 mm/s the tool polishes one spot; faster than 1 m/s is past the arm.
    "v_max_mm_per_s": FieldRange(1.0, 1000.0, "mm/s"),
    # One pass of an hour at most (the planner's sample cap is near 3 h at 500 Hz).
    "duration_s": FieldRange(0.0, 3600.0, "s", low_open=True),
    # The hexic profile has no zero-length ramp; a ramp of more than 10 s crawls in contact.
    "t_acc_s": FieldRange(MIN_RAMP_S, 10.0, "s"),
    "t_dec_s": FieldRange(MIN_RAMP_S, 10.0, "s"),
    # FEPA P grits end near P5000; micro-finishing films go a little further.
    "abrasive_grit": FieldRange(1, 10_000, "—", integer=True),
    # Shop air is 6 to 8 bar.
    "air_pressure_bar": FieldRange(0.0, 10.0, "bar", low_open=True),
    "tool_speed_rpm": FieldRange(0.0, 30_000.0, "rpm", low_open=True),
    # From soft foam to a stiff tool on metal; the stability check scans a range around it.
    "ke_nominal_n_per_m": FieldRange(0.0, 1e7, "N/m", low_open=True),
    # The guarded contact move runs at this speed: slower than 1 mm/s its 30 mm search takes
    # longer than 30 s; faster than the jog cap is not an approach.
    "approach_speed_mm_per_s": FieldRange(1.0, 250.0, "mm/s"),
    "contact_threshold_n": FieldRange(0.0, 500.0, "N", low_open=True),
    # The ramp holds the tool at one spot: core.job's bound.
    "force_ramp_s": FieldRange(0.0, MAX_RAMP_S, "s", low_open=True),
    # Less than core.job's minimum leaves the tool on the part.
    "retract_mm": FieldRange(MIN_RETRACT_M * MM_PER_M, 500.0, "mm"),
    "passes": FieldRange(1, 10_000, "—", integer=True),
}


def range_error(name: str, value: float) -> str | None:
    """Why ``value`` (a finite number) is outside ``name``'s range, or None."""
    r = RANGES[name]
    if r.contains(value):
        return None
    return f"{name}: must be {r.describe()} (got {value:g})"
