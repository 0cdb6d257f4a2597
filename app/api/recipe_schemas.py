"""Bodies of the recipes and limits routers (Create / Update / Public families).

The version bodies are built from the one declaration of the fields
(:data:`app.services.recipe_fields.FIELDS`): their types, defaults, descriptions and ranges.

Units are in the field names: mm, s, N, bar, rpm, Hz; controller gains use core's SI names
(``mass_kg``, ``damping_n_s_per_m``, …). Every number must be a finite JSON number: NaN,
±inf and numeric strings are refused with the field's path. The schemas check types; the
service checks values (positive, within the cell limits, a controller that accepts its
gains), so that ``POST /recipes/validate`` can report on a version it would refuse to store.
"""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, create_model

from app.services import recipe_fields
from app.services.recipes import INT32_MAX, MAX_CONTROLLER_CHARS, MAX_NAME_CHARS, MAX_TEXT_CHARS

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Int32 = Annotated[int, Field(strict=True, ge=-INT32_MAX, le=INT32_MAX)]
Id = Annotated[int, Field(strict=True, ge=1, le=INT32_MAX)]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME_CHARS)]
Text = Annotated[str, Field(max_length=MAX_TEXT_CHARS)]
GainName = Annotated[str, Field(min_length=1, max_length=64)]
Gains = Annotated[dict[GainName, Finite], Field(max_length=32)]

#: A recipe version that validates stable on the default cell limits (paper's §5 process:
#: 10 N, P240, 4 bar, on K_e ≈ 5000 N/m, with polishcell's default controller): the fields'
#: starting values with a cruise speed of 50 mm/s and 1 s ramps.
VERSION_EXAMPLE: dict[str, Any] = {
    name: value
    for name, value in {
        **{f.name: f.start for f in recipe_fields.FIELDS},
        "force_n": 10.0,
        "v_max_mm_per_s": 50.0,
        "t_acc_s": 1.0,
        "t_dec_s": 1.0,
        "controller_gains": {"bandwidth_rad_s": 12.0},
        "notes": "P240 disc, new pad",
    }.items()
    if value is not None
}

_CONTROLLER_NAME = Annotated[str, Field(min_length=1, max_length=MAX_CONTROLLER_CHARS)]
#: The type of each kind of field (app.services.recipe_fields.Kind).
_TYPES: dict[str, Any] = {
    "number": Finite,
    "integer": Int32,
    "controller": _CONTROLLER_NAME,
    "gains": Gains,
    "text": Text,
}


def _info(f: recipe_fields.RecipeField, description: str | None, default: Any) -> Any:
    """The field's FieldInfo: its description (with its physical range, which the OpenAPI
    document also gives as ``minimum``/``maximum``) and its default. The service checks the
    range, so that the validate routes can report a value outside it instead of refusing the
    draft."""
    extra: dict[str, Any] = {}
    if f.range is not None:
        unit = "" if f.range.unit == "—" else f" {f.range.unit}"
        description = f"{description}; range {f.range.text}{unit}"
        extra["json_schema_extra"] = f.range.json_schema()
    if f.default_factory is not None and default is ...:
        return Field(default_factory=f.default_factory, description=description, **extra)
    return Field(default, description=description, **extra)


def _create_fields() -> dict[str, Any]:
    """VersionCreate's fields: every field of the table, its type, default and words."""
    out: dict[str, Any] = {}
    for f in recipe_fields.FIELDS:
        kind = _TYPES[f.kind]
        out[f.name] = (kind | None if f.nullable else kind, _info(f, f.description, f.default))
    return out


def _update_fields() -> dict[str, Any]:
    """VersionUpdate's fields: every one optional (None: not changed)."""
    out: dict[str, Any] = {}
    for f in recipe_fields.FIELDS:
        description = "as in VersionCreate" if f.range is not None else None
        out[f.name] = (_TYPES[f.kind] | None, _info(f, description, None))
    return out


class _VersionCreateBase(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [VERSION_EXAMPLE]})


class _VersionUpdateBase(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"force_n": 12.0, "notes": "a little more force"}]},
    )


class _VersionPublicBase(BaseModel):
    model_config = ConfigDict(from_attributes=True)


if TYPE_CHECKING:
    # The models are built from the table at run time; mypy sees their bases.
    VersionCreate = _VersionCreateBase
    VersionUpdate = _VersionUpdateBase
    VersionPublic = _VersionPublicBase
else:
    VersionCreate = create_model(
        "VersionCreate",
        __base__=_VersionCreateBase,
        __doc__="The parameters of a new version: all of them (a new version copies nothing).",
        __module__=__name__,
        **_create_fields(),
    )
    VersionUpdate = create_model(
        "VersionUpdate",
        __base__=_VersionUpdateBase,
        __doc__="Some fields of an unlocked version; the result is checked as a whole. To switch "
        'from a\nspeed to a duration send ``{"duration_s": 30, "v_max_mm_per_s": null}``.',
        __module__=__name__,
        **_update_fields(),
    )
    VersionPublic = create_model(
        "VersionPublic",
        __base__=_VersionPublicBase,
        __module__=__name__,
        **{
            **_create_fields(),
            # Stored completed with the controller's defaults: always there.
            "controller_gains": (dict[str, float], ...),
        },
        id=(int, ...),
        recipe_id=(int, ...),
        version=(int, ...),
        locked=(bool, Field(description="used by a job: immutable, change it by a new version")),
        created_by_id=(int | None, ...),
        created_at=(datetime, ...),
    )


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
