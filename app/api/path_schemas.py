"""Bodies of the paths, waypoints and planning routers (Create / Update / Public families).

Poses are millimetres and a rotation vector in radians, robot base frame. Every number must be
a finite JSON number: NaN, ±inf and numeric strings are refused with the field's path.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field
from pydantic.config import JsonDict

from app.api.params import BodyId, QueryId, Version
from app.planning import DEFAULT_RATE_HZ
from core.planner import PlannerOptions
from core.poses import MM_PER_M, rpy_from_rotvec

#: More waypoints than this in one path is a mistake, not a taught path.
MAX_WAYPOINTS = 10_000

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
WaypointSource = Literal["hand_guided", "clicked", "typed", "imported"]
Name = Annotated[str, Field(min_length=1, max_length=255)]


# The first two taught points of the paper's Table 1.
_TABLE1_P1: JsonDict = {
    "x": -761.58,
    "y": 273.71,
    "z": 201.17,
    "rx": 1.6850,
    "ry": -1.6046,
    "rz": 0.6381,
}
_TABLE1_P2: JsonDict = {
    "x": -751.25,
    "y": 167.53,
    "z": 260.11,
    "rx": 1.8299,
    "ry": -1.8496,
    "rz": 0.2826,
}


class WaypointCreate(BaseModel):
    """A TCP pose in the robot base frame: mm and a rotation vector in rad (UR pendant)."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{**_TABLE1_P1, "source": "typed"}]}
    )

    x: Finite
    y: Finite
    z: Finite
    rx: Finite
    ry: Finite
    rz: Finite
    source: WaypointSource = "typed"


class WaypointUpdate(WaypointCreate):
    """An edit replaces the whole pose (and its source)."""


class WaypointPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    index: int
    x: float
    y: float
    z: float
    rx: float
    ry: float
    rz: float
    source: str

    @computed_field  # type: ignore[prop-decorator]
    @property
    def rpy_rad(self) -> list[float]:
        """The orientation as roll, pitch, yaw (rad) about the base's fixed x, y, z axes:
        ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``, as the UR pendant shows it beside the rotation
        vector (read-only; a change is sent as rx, ry, rz)."""
        return [float(a) for a in rpy_from_rotvec([self.rx, self.ry, self.rz])]


class PathCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "door panel, stroke 1",
                    "workpiece_id": None,
                    "waypoints": [
                        _TABLE1_P1,
                        _TABLE1_P2,
                    ],
                }
            ]
        },
    )

    name: Name
    workpiece_id: BodyId | None = None
    waypoints: Annotated[list[WaypointCreate], Field(max_length=MAX_WAYPOINTS)] = []


class PathUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"name": "stroke 1b", "version": 3}]}
    )

    name: Name
    #: The version the change is based on (or send ``If-Match: <version>``).
    version: Version | None = None


class PathSummary(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    workpiece_id: int | None
    version: int
    created_at: datetime
    updated_at: datetime


class PathPublic(PathSummary):
    waypoints: list[WaypointPublic]


class PathList(BaseModel):
    items: list[PathSummary]
    total: int
    limit: int
    offset: int


class WaypointReorder(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"order": [2, 0, 1]}]}
    )

    #: ``order[k]`` is the current index of the waypoint that moves to index k.
    order: Annotated[list[Annotated[int, Field(strict=True)]], Field(max_length=MAX_WAYPOINTS)]


PositiveLax = Annotated[float, Field(allow_inf_nan=False, gt=0)]
DEFAULT_FIT_TOLERANCE_MM = PlannerOptions().fit_deviation_warn_m * MM_PER_M


class _PlanFields(BaseModel):
    """Speed (``v_max_mm_per_s`` or ``duration_s``, default 50 mm/s) and ramps (default 1 s),
    or a ``recipe_version_id`` whose speed, duration and ramps are used instead."""

    recipe_version_id: QueryId | None = None
    v_max_mm_per_s: PositiveLax | None = None
    duration_s: PositiveLax | None = None
    t_acc_s: PositiveLax | None = None
    t_dec_s: PositiveLax | None = None
    rate_hz: Annotated[float, Field(allow_inf_nan=False, gt=0, le=10_000)] = DEFAULT_RATE_HZ
    fit: Literal["interpolate", "approximate", "composite"] = "interpolate"
    # Past ~30 a Bernstein least-squares fit is ill-conditioned and slow; no taught path needs it.
    degree: Annotated[int, Field(ge=1, le=30)] | None = None
    timing: Literal["accurate", "quintic"] = "accurate"
    spin: Literal["fixed", "free"] = "fixed"
    #: Warn when the curve misses a taught point by more than this (mm).
    fit_tolerance_mm: Annotated[float, Field(allow_inf_nan=False, gt=0, le=100)] = (
        DEFAULT_FIT_TOLERANCE_MM
    )


class PlanParams(_PlanFields):
    """How to plan a path (a JSON body)."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {"v_max_mm_per_s": 30.0, "t_acc_s": 1.0, "t_dec_s": 1.0, "fit": "composite"},
                {"recipe_version_id": 4, "rate_hz": 125.0},
            ]
        },
    )


class PlanQuery(_PlanFields):
    """The same parameters as query parameters (strings, converted)."""

    model_config = ConfigDict(extra="forbid")


class PlanWarningPublic(BaseModel):
    code: str
    message: str
    #: The number the warning is about (deviation in m, curvature radius, K_e limit, …), if any.
    value: float | None


class StabilitySummary(BaseModel):
    """The recipe's force loop behind the cell's servo (``K_e`` in N/m; None: no limit found)."""

    stable: bool
    ke_min_n_per_m: float
    ke_max_n_per_m: float
    ke_limit_n_per_m: float | None
    ke_margin: float | None
    damping_ratio: float


class PlanSummary(BaseModel):
    points: int
    length_mm: float
    duration_s: float
    samples: int
    fit_max_deviation_mm: float
    peak_angular_speed_rad_per_s: float
    warnings: list[PlanWarningPublic]
    #: With a ``recipe_version_id``: its stability check (its failures are warnings too).
    stability: StabilitySummary | None = None
