"""The fields of a recipe version, declared once: name, kind, unit and range, default, the
value a new recipe starts from, the cell limit that bounds it, the API's description and the
operator's words.

What derives from :data:`FIELDS`:

- the ranges (:data:`app.services.recipe_ranges.RANGES`) and the service's lists of numbers,
  integers and limited fields (:mod:`app.services.recipes`);
- the API bodies ``VersionCreate`` / ``VersionUpdate`` / ``VersionPublic``
  (:mod:`app.api.recipe_schemas`, built with ``pydantic.create_model``) and their example;
- the operator's labels (:data:`app.labels.FIELDS`) and the form's field list (its kinds,
  words and hints, which the page carries to ``web/static/js/recipes.js``);
- the templates' shared values (:mod:`app.services.recipe_templates`).

What stays spelled out, with a test that it agrees with this table: the ORM columns of
``app.models.RecipeVersion`` (and the migrations, which are history) and the typed
``app.services.recipes.VersionData`` (mypy needs its attributes written down).

Units are the API's: mm, s, N, bar, rpm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from core.control import CONTROLLERS
from core.job import MAX_RAMP_S, MIN_RETRACT_M
from core.poses import MM_PER_M
from core.profile import MIN_RAMP_S

__all__ = ["BY_NAME", "FIELDS", "NAMES", "FieldRange", "Kind", "RecipeField"]

#: How a field is typed and entered: ``number`` (finite float), ``integer``, ``controller``
#: (a name of core.control.CONTROLLERS), ``gains`` (SI gains of that controller), ``text``.
Kind = Literal["number", "integer", "controller", "gains", "text"]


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


@dataclass(frozen=True)
class RecipeField:
    """One field of a recipe version.

    ``default`` is what the API takes when the field is left out (``...``: it must be sent;
    ``default_factory`` for a mutable one); ``start`` is the value a new recipe starts from
    (the templates' shared value; ``...`` where each template gives its own). ``limit`` names
    the cell limit (app.models.CellLimits) the value may not exceed. ``description`` is the
    API's (OpenAPI), ``label`` and ``hint`` the operator's words.
    """

    name: str
    kind: Kind
    label: str
    hint: str
    description: str
    range: FieldRange | None = None
    default: Any = ...
    default_factory: Callable[[], Any] | None = None
    start: Any = ...
    limit: str | None = None

    @property
    def unit(self) -> str:
        """``N``, ``mm/s``; ``""`` for a count, a name or text."""
        if self.range is None or self.range.unit == "—":
            return ""
        return self.range.unit

    @property
    def nullable(self) -> bool:
        """May be null: one of the speed and the duration."""
        return self.default is None

    @property
    def required(self) -> bool:
        return self.default is ... and self.default_factory is None


def _r(low: float, high: float, unit: str, *, low_open: bool = False) -> FieldRange:
    return FieldRange(low, high, unit, low_open=low_open)


def _count(low: int, high: int) -> FieldRange:
    return FieldRange(low, high, "—", integer=True)


#: The fields in the order the API, the form and the comparison show them. Why each bound of
#: a range (the cell limits, checked as well, are usually tighter) is said beside it.
FIELDS: tuple[RecipeField, ...] = (
    RecipeField(
        "force_n",
        "number",
        "contact force",
        "the force the tool presses with; ≤ the cell's force limit",
        "desired contact force, N (≤ max_force_n)",
        # A force sensor on a UR arm reads a few hundred newtons at most.
        range=_r(0.0, 500.0, "N", low_open=True),
        limit="max_force_n",
    ),
    RecipeField(
        "v_max_mm_per_s",
        "number",
        "cruise speed",
        "the tool's speed along the path; give this or a duration; ≤ the cell's speed limit",
        "cruise speed, mm/s; exactly one of this and duration_s",
        # Slower than 1 mm/s the tool polishes one spot; faster than 1 m/s is past the arm.
        range=_r(1.0, 1000.0, "mm/s"),
        default=None,
        limit="max_speed_mm_per_s",
    ),
    RecipeField(
        "duration_s",
        "number",
        "or: duration of the path",
        "the time for the whole path instead",
        "time for the whole path, s; exactly one of this and v_max_mm_per_s",
        # One pass of an hour at most (the planner's sample cap is near 3 h at 500 Hz).
        range=_r(0.0, 3600.0, "s", low_open=True),
        default=None,
        start=None,
    ),
    RecipeField(
        "t_acc_s",
        "number",
        "acceleration time",
        "from standstill to cruise speed",
        "acceleration ramp of the hexic profile, s",
        # The hexic profile has no zero-length ramp; a ramp of more than 10 s crawls in contact.
        range=_r(MIN_RAMP_S, 10.0, "s"),
    ),
    RecipeField(
        "t_dec_s",
        "number",
        "deceleration time",
        "from cruise speed to standstill",
        "deceleration ramp of the hexic profile, s",
        range=_r(MIN_RAMP_S, 10.0, "s"),
    ),
    RecipeField(
        "abrasive_grit",
        "integer",
        "abrasive grit (P…)",
        "the grit number: P240 → 240",
        "abrasive grit number (P240 → 240)",
        # FEPA P grits end near P5000; micro-finishing films go a little further.
        range=_count(1, 10_000),
        start=240,
    ),
    RecipeField(
        "air_pressure_bar",
        "number",
        "air pressure",
        "≤ the cell's air pressure limit",
        "tool air pressure, bar (≤ max_air_pressure_bar)",
        # Shop air is 6 to 8 bar.
        range=_r(0.0, 10.0, "bar", low_open=True),
        start=4.0,
        limit="max_air_pressure_bar",
    ),
    RecipeField(
        "tool_speed_rpm",
        "number",
        "tool speed",
        "spindle speed; ≤ the cell's tool speed limit",
        "tool spindle speed, rpm (≤ max_tool_speed_rpm)",
        range=_r(0.0, 30_000.0, "rpm", low_open=True),
        start=6000.0,
        limit="max_tool_speed_rpm",
    ),
    RecipeField(
        "controller",
        "controller",
        "force controller",
        "how the force is held",
        "force controller: " + ", ".join(CONTROLLERS) + " (docs/simulation.md)",
        start="polishcell",
    ),
    RecipeField(
        "controller_gains",
        "gains",
        "controller gains",
        "empty: the controller's default",
        "the controller's gains by core's SI names; missing ones take defaults",
        default_factory=dict,
        start={},
    ),
    RecipeField(
        "ke_nominal_n_per_m",
        "number",
        "surface stiffness K_e, nominal",
        "how hard the part pushes back, N per m pressed in; the stability check scans around it",
        "nominal surface stiffness K_e, N/m",
        # From soft foam to a stiff tool on metal; the stability check scans a range around it.
        range=_r(0.0, 1e7, "N/m", low_open=True),
        start=5000.0,
    ),
    RecipeField(
        "approach_speed_mm_per_s",
        "number",
        "approach speed",
        "the speed the tool comes down to the part with; at most 10 mm/s to touch safely",
        "speed the tool approaches the surface with, mm/s (the guarded move: ≤ 10)",
        # The guarded contact move runs at this speed: slower than 1 mm/s its 30 mm search
        # takes longer than 30 s; faster than the jog cap is not an approach.
        range=_r(1.0, 250.0, "mm/s"),
        start=5.0,
        limit="max_approach_speed_mm_per_s",
    ),
    RecipeField(
        "contact_threshold_n",
        "number",
        "contact threshold",
        "the force that means the tool touches; below the contact force",
        "force that ends the guarded contact move, N (below force_n)",
        range=_r(0.0, 500.0, "N", low_open=True),
        start=2.0,
    ),
    RecipeField(
        "force_ramp_s",
        "number",
        "force ramp",
        "the time the force rises to the contact force in",
        "time the force ramps up to force_n in, at one spot, s",
        # The ramp holds the tool at one spot: core.job's bound.
        range=_r(0.0, MAX_RAMP_S, "s", low_open=True),
        start=1.0,
    ),
    RecipeField(
        "retract_mm",
        "number",
        "retract distance",
        "how far the tool lifts off after the last pass or a stop; ≤ the cell's limit",
        "retract distance after the last pass or a stop, mm (≤ max_retract_mm)",
        # Less than core.job's minimum leaves the tool on the part.
        range=_r(MIN_RETRACT_M * MM_PER_M, 500.0, "mm"),
        start=20.0,
        limit="max_retract_mm",
    ),
    RecipeField(
        "passes",
        "integer",
        "passes",
        "times over the path; ≤ the cell's limit",
        "passes over the path (≤ max_passes)",
        range=_count(1, 10_000),
        default=1,
        start=1,
        limit="max_passes",
    ),
    RecipeField(
        "notes",
        "text",
        "notes",
        "anything the next engineer should know",
        "free text for the next engineer",
        default="",
    ),
)

NAMES: tuple[str, ...] = tuple(f.name for f in FIELDS)
BY_NAME: dict[str, RecipeField] = {f.name: f for f in FIELDS}
