"""The physical range of every number of a recipe version, declared once.

The service refuses a value outside its range (:func:`range_error`, a hard check: 422 naming
the field and the range), the API schema publishes each range in the OpenAPI document
(``minimum``/``maximum``), and docs/recipes.md lists them (a test compares the table with
:data:`RANGES`). The engineer's cell limits narrow some of them further; the ranges are what no
cell may run, whatever its limits: a typing slip (``force_ramp_s: 1e9``), a value that lets the
tool stay in contact without moving (a ramp of an hour, a cruise speed of 1 µm/s), or one that
leaves the tool on the part (``retract_mm: 0``).

The ranges themselves, and why each bound, are declared with the fields
(:data:`app.services.recipe_fields.FIELDS`); this module keeps the lookup and the refusal.
Units are the API's: mm, s, N, bar, rpm.
"""

from __future__ import annotations

from app.services.recipe_fields import FIELDS, FieldRange

__all__ = ["RANGES", "FieldRange", "range_error"]

#: Field → its range: every number of a version (the table's fields that have one).
RANGES: dict[str, FieldRange] = {f.name: f.range for f in FIELDS if f.range is not None}


def range_error(name: str, value: float) -> str | None:
    """Why ``value`` (a finite number) is outside ``name``'s range, or None."""
    r = RANGES[name]
    if r.contains(value):
        return None
    return f"{name}: must be {r.describe()} (got {value:g})"
