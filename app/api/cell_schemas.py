"""Bodies of the cell router. Poses in mm and rad (UR format, base frame), speeds in mm/s and
rad/s, forces in N, times in s."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool

from app.services.jobs import MAX_ID

#: Far above any jog limit (250 mm/s, 0.5 rad/s by default): the cell's own limit is checked
#: with a message naming it; this bound keeps the arithmetic finite.
MAX_COMPONENT = 10_000.0
#: Strict: a body that moves the robot says what it means. ``true`` is not 1 mm/s and ``"20"``
#: is not a speed; a client that sends them has a bug the robot should not act on.
Component = Annotated[
    float, Field(strict=True, allow_inf_nan=False, ge=-MAX_COMPONENT, le=MAX_COMPONENT)
]
Vector3 = Annotated[tuple[Component, Component, Component], Field(description="x, y, z")]


class WorkerState(BaseModel):
    #: off (not started by this service), starting, running, stopping, restarting, stopped
    state: str
    pid: int | None
    starts: int
    last_exit: str | None


class LoopSummary(BaseModel):
    periods: int
    p50_ms: float | None
    p99_ms: float | None
    max_ms: float | None
    overruns: int


class LiveSnapshot(BaseModel):
    """The worker's latest snapshot (≤ 30 Hz), as the websocket sends it."""

    type: Literal["snapshot"] = "snapshot"
    t_s: float
    mode: Literal["idle", "job", "jog", "freedrive", "retract"]
    phase: str | None
    job_id: int | None
    progress: float | None
    force_desired_n: float | None
    force_measured_n: float | None
    pose_cmd_mm_rad: list[float] | None
    pose_act_mm_rad: list[float] | None
    #: The robot's safety state: normal, protective_stop, emergency_stop, fault, …
    safety: str
    fault: str | None
    loop: LoopSummary
    telemetry_dropped: int
    snapshots_dropped: int
    #: The control loop runs under SCHED_FIFO (granted only with CAP_SYS_NICE).
    realtime: bool


class FaultPublic(BaseModel):
    """The latched fault: it stays until reset (``POST /cell/fault/reset``) or a job starts."""

    reason: str
    #: When the service heard of it (UTC); None if it was latched before the service heard.
    since: datetime | None
    job_id: int | None


class CellStatus(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "name": "sim",
                    "description": "Simulated cell",
                    "robot": "sim",
                    "sensor": "sim",
                    "rate_hz": 500.0,
                    "worker": {"state": "running", "pid": 4242, "starts": 1, "last_exit": None},
                    "connected": True,
                    "fault": None,
                    "contact_threshold_n": 2.0,
                    "live": None,
                    "live_age_s": None,
                }
            ]
        }
    )

    name: str
    description: str
    robot: str
    sensor: str
    rate_hz: float
    worker: WorkerState
    #: A worker is running and has sent a snapshot.
    connected: bool
    #: The latched fault, None when there is none.
    fault: FaultPublic | None = None
    #: Above this force along the tool axis (N) an idle tool stands on the part: back it off
    #: before a job; a fault is not reset above it.
    contact_threshold_n: float
    live: LiveSnapshot | None
    #: Seconds since that snapshot (a stale one means the worker stalled).
    live_age_s: float | None


class JogBody(BaseModel):
    """A hold-to-run jog: it stops 200 ms after the last ``/cell/jog`` or ``/cell/jog/refresh``."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"linear_mm_per_s": [0.0, 0.0, -20.0], "frame": "tool"}],
        },
    )

    linear_mm_per_s: Vector3 = (0.0, 0.0, 0.0)
    angular_rad_per_s: Vector3 = (0.0, 0.0, 0.0)
    frame: Literal["base", "tool"] = "base"


class FreedriveBody(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"on": True}]})

    #: JSON true or false only: lax parsing would switch freedrive on for "yes", 1 or "true".
    on: StrictBool


class RecordBody(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"path_id": 3}]})

    path_id: Annotated[int, Field(strict=True, ge=1, le=MAX_ID)]


#: The longest back-off asked for by hand, mm (the worker's own bound: it does not look at the
#: force while it moves).
MAX_BACK_OFF_MM = 50.0


class BackOffBody(BaseModel):
    """The tool backs off this far straight along minus its own axis, away from the part."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"distance_mm": 10}]})

    distance_mm: Annotated[
        float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=MAX_BACK_OFF_MM)
    ] = 10.0
