"""Bodies of the recipes and limits routers (Create / Update / Public families).

Units are in the field names: mm, s, N, bar, rpm, Hz; controller gains use core's SI names
(``mass_kg``, ``damping_n_s_per_m``, …). Every number must be a finite JSON number: NaN,
±inf and numeric strings are refused with the field's path. The schemas check types; the
service checks values (positive, within the cell limits, a controller that accepts its
gains), so that ``POST /recipes/validate`` can report on a version it would refuse to store.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from app.services.recipe_ranges import RANGES
from app.services.recipes import INT32_MAX, MAX_CONTROLLER_CHARS, MAX_NAME_CHARS, MAX_TEXT_CHARS
from core.control import CONTROLLERS

CONTROLLER_NAMES = tuple(CONTROLLERS)

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Int32 = Annotated[int, Field(strict=True, ge=-INT32_MAX, le=INT32_MAX)]
Id = Annotated[int, Field(strict=True, ge=1, le=INT32_MAX)]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME_CHARS)]
Text = Annotated[str, Field(max_length=MAX_TEXT_CHARS)]
GainName = Annotated[str, Field(min_length=1, max_length=64)]
Gains = Annotated[dict[GainName, Finite], Field(max_length=32)]

#: A recipe version that validates stable on the default cell limits (paper's §5 process:
#: 10 N, P240, 4 bar, on K_e ≈ 5000 N/m, with polishcell's default controller).
VERSION_EXAMPLE: dict[str, Any] = {
    "force_n": 10.0,
    "v_max_mm_per_s": 50.0,
    "t_acc_s": 1.0,
    "t_dec_s": 1.0,
    "abrasive_grit": 240,
    "air_pressure_bar": 4.0,
    "tool_speed_rpm": 6000.0,
    "controller": "polishcell",
    "controller_gains": {"bandwidth_rad_s": 12.0},
    "ke_nominal_n_per_m": 5000.0,
    "approach_speed_mm_per_s": 5.0,
    "contact_threshold_n": 2.0,
    "force_ramp_s": 1.0,
    "retract_mm": 20.0,
    "passes": 1,
    "notes": "P240 disc, new pad",
}


def _ranged(name: str, description: str, default: Any = ...) -> Any:
    """A version field with its physical range (app.services.recipe_ranges) in the OpenAPI
    document and its description. The service checks it, so that the validate routes can
    report a value outside it instead of refusing the draft."""
    r = RANGES[name]
    unit = "" if r.unit == "—" else f" {r.unit}"
    return Field(
        default,
        description=f"{description}; range {r.text}{unit}",
        json_schema_extra=r.json_schema(),
    )


class _VersionFields(BaseModel):
    force_n: Finite = _ranged("force_n", "desired contact force, N (≤ max_force_n)")
    v_max_mm_per_s: Finite | None = _ranged(
        "v_max_mm_per_s", "cruise speed, mm/s; exactly one of this and duration_s", None
    )
    duration_s: Finite | None = _ranged(
        "duration_s", "time for the whole path, s; exactly one of this and v_max_mm_per_s", None
    )
    t_acc_s: Finite = _ranged("t_acc_s", "acceleration ramp of the hexic profile, s")
    t_dec_s: Finite = _ranged("t_dec_s", "deceleration ramp of the hexic profile, s")
    abrasive_grit: Int32 = _ranged("abrasive_grit", "abrasive grit number (P240 → 240)")
    air_pressure_bar: Finite = _ranged(
        "air_pressure_bar", "tool air pressure, bar (≤ max_air_pressure_bar)"
    )
    tool_speed_rpm: Finite = _ranged(
        "tool_speed_rpm", "tool spindle speed, rpm (≤ max_tool_speed_rpm)"
    )
    controller: Annotated[str, Field(min_length=1, max_length=MAX_CONTROLLER_CHARS)] = Field(
        description="force controller: " + ", ".join(CONTROLLER_NAMES) + " (docs/simulation.md)"
    )
    controller_gains: Gains = Field(
        default_factory=dict,
        description="the controller's gains by core's SI names; missing ones take defaults",
    )
    ke_nominal_n_per_m: Finite = _ranged("ke_nominal_n_per_m", "nominal surface stiffness K_e, N/m")
    approach_speed_mm_per_s: Finite = _ranged(
        "approach_speed_mm_per_s",
        "speed the tool approaches the surface with, mm/s (the guarded move: ≤ 10)",
    )
    contact_threshold_n: Finite = _ranged(
        "contact_threshold_n", "force that ends the guarded contact move, N (below force_n)"
    )
    force_ramp_s: Finite = _ranged(
        "force_ramp_s", "time the force ramps up to force_n in, at one spot, s"
    )
    retract_mm: Finite = _ranged(
        "retract_mm", "retract distance after the last pass or a stop, mm (≤ max_retract_mm)"
    )
    passes: Int32 = _ranged("passes", "passes over the path (≤ max_passes)", 1)
    notes: Text = ""


class VersionCreate(_VersionFields):
    """The parameters of a new version: all of them (a new version copies nothing)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [VERSION_EXAMPLE]})


class VersionUpdate(BaseModel):
    """Some fields of an unlocked version; the result is checked as a whole. To switch from a
    speed to a duration send ``{"duration_s": 30, "v_max_mm_per_s": null}``."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"force_n": 12.0, "notes": "a little more force"}]},
    )

    force_n: Finite | None = _ranged("force_n", "as in VersionCreate", None)
    v_max_mm_per_s: Finite | None = _ranged("v_max_mm_per_s", "as in VersionCreate", None)
    duration_s: Finite | None = _ranged("duration_s", "as in VersionCreate", None)
    t_acc_s: Finite | None = _ranged("t_acc_s", "as in VersionCreate", None)
    t_dec_s: Finite | None = _ranged("t_dec_s", "as in VersionCreate", None)
    abrasive_grit: Int32 | None = _ranged("abrasive_grit", "as in VersionCreate", None)
    air_pressure_bar: Finite | None = _ranged("air_pressure_bar", "as in VersionCreate", None)
    tool_speed_rpm: Finite | None = _ranged("tool_speed_rpm", "as in VersionCreate", None)
    controller: Annotated[str, Field(min_length=1, max_length=MAX_CONTROLLER_CHARS)] | None = None
    controller_gains: Gains | None = None
    ke_nominal_n_per_m: Finite | None = _ranged("ke_nominal_n_per_m", "as in VersionCreate", None)
    approach_speed_mm_per_s: Finite | None = _ranged(
        "approach_speed_mm_per_s", "as in VersionCreate", None
    )
    contact_threshold_n: Finite | None = _ranged("contact_threshold_n", "as in VersionCreate", None)
    force_ramp_s: Finite | None = _ranged("force_ramp_s", "as in VersionCreate", None)
    retract_mm: Finite | None = _ranged("retract_mm", "as in VersionCreate", None)
    passes: Int32 | None = _ranged("passes", "as in VersionCreate", None)
    notes: Text | None = None


class RecipeCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "door panel P240",
                    "description": "finish pass on the painted door panel",
                    "version": VERSION_EXAMPLE,
                }
            ]
        },
    )

    name: Name
    description: Text = ""
    version: VersionCreate


class RecipeUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"description": "now with P320"}]}
    )

    name: Name | None = None
    description: Text | None = None


class VersionSummary(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    version: int
    locked: bool
    controller: str
    force_n: float
    created_by_id: int | None
    created_at: datetime


class VersionPublic(_VersionFields):
    model_config = ConfigDict(from_attributes=True)

    id: int
    recipe_id: int
    version: int
    controller_gains: dict[str, float]
    locked: bool = Field(description="used by a job: immutable, change it by a new version")
    created_by_id: int | None
    created_at: datetime


class RecipeSummary(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    description: str
    created_at: datetime
    latest_version: int


class RecipePublic(RecipeSummary):
    versions: list[VersionSummary]


class RecipeCreated(RecipePublic):
    """The new recipe and its version 1."""

    version: VersionPublic


# --- validation report ------------------------------------------------------------------------


class ValidateParams(BaseModel):
    """Optional: a taught path to plan with the version's speed, duration and ramps."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"path_id": 1}]})

    path_id: Id | None = None


class ValidateUnsaved(VersionCreate):
    """An unsaved version and, optionally, a path to plan it on."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{**VERSION_EXAMPLE, "path_id": 1}]}
    )

    path_id: Id | None = None


class ReportError(BaseModel):
    field: str = Field(description="dotted path of the field, e.g. controller_gains.mass_kg")
    message: str


class ReportWarning(BaseModel):
    field: str | None
    code: str
    message: str


class StabilityPublic(BaseModel):
    model: str = Field(description="how the controller was mapped onto a linear loop")
    stable: bool
    ke_min_n_per_m: float
    ke_max_n_per_m: float
    ke_limit_n_per_m: float | None = Field(
        description="largest stable K_e, N/m; null: none found up to 1000 × ke_max"
    )
    ke_margin: float | None = Field(description="ke_limit / ke_max; null as ke_limit")
    damping_ratio: float
    spectral_radius: float
    worst_case: str
    messages: list[str]


class PlanPublic(BaseModel):
    points: int
    length_mm: float
    duration_s: float
    samples: int
    peak_speed_mm_per_s: float
    warnings: list[ReportWarning]


class ValidationReport(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "ok": False,
                    "errors": [
                        {
                            "field": "controller_gains",
                            "message": "controller_gains: the force loop is unstable behind "
                            "the cell's servo for K_e in 2500–1e+04 N/m (stable up to none; "
                            "worst case K̂ = 0 N/m)",
                        }
                    ],
                    "warnings": [],
                    "stability": None,
                    "plan": None,
                }
            ]
        }
    )

    ok: bool
    errors: list[ReportError]
    warnings: list[ReportWarning]
    stability: StabilityPublic | None
    plan: PlanPublic | None


# --- cell limits ------------------------------------------------------------------------------


LIMITS_EXAMPLE: dict[str, Any] = {
    "max_force_n": 100.0,
    "max_speed_mm_per_s": 250.0,
    "max_approach_speed_mm_per_s": 50.0,
    "max_tool_speed_rpm": 12000.0,
    "max_air_pressure_bar": 7.0,
    "max_passes": 20,
    "max_retract_mm": 200.0,
    "control_rate_hz": 500.0,
    "servo_delay_s": 0.024,
    "servo_lag_s": 0.010,
    "ke_min_factor": 0.5,
    "ke_max_factor": 2.0,
    "version": 1,
}


class _LimitFields(BaseModel):
    max_force_n: Finite = Field(description="N")
    max_speed_mm_per_s: Finite = Field(description="cruise speed cap, mm/s")
    max_approach_speed_mm_per_s: Finite = Field(description="mm/s")
    max_tool_speed_rpm: Finite = Field(description="rpm")
    max_air_pressure_bar: Finite = Field(description="bar")
    max_passes: Int32
    max_retract_mm: Finite = Field(description="mm")
    control_rate_hz: Finite = Field(description="control loop rate, Hz (sample time 1/rate)")
    servo_delay_s: Finite = Field(description="robot servo transport delay, s (≥ 0)")
    servo_lag_s: Finite = Field(description="robot servo first-order lag, s (≥ 0)")
    ke_min_factor: Finite = Field(description="stability check from this × nominal K_e (≤ 1)")
    ke_max_factor: Finite = Field(description="… to this × nominal K_e (≥ 1)")


class LimitsUpdate(_LimitFields):
    """Every value (a whole replacement) and the version it is based on (or If-Match)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [LIMITS_EXAMPLE]})

    version: Id | None = None


class LimitsPublic(_LimitFields):
    model_config = ConfigDict(from_attributes=True)

    version: int
    updated_at: datetime
