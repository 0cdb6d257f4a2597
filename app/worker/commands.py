"""What goes into the worker (commands) and what comes out (events).

Frozen dataclasses of plain values and numpy arrays, picklable: they cross a process boundary
between ``polishcell serve`` and its worker. Units are SI (m, s, N, rad), poses the UR
convention ``[x, y, z, rx, ry, rz]`` of the TCP in the robot base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from app.worker.loop import LoopStats
from core.job import JobRecipe
from core.planner import Trajectory
from drivers.base import FaultName, InjectedFault

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "Abort",
    "Acknowledged",
    "BackOffTool",
    "Command",
    "CommandRefused",
    "Event",
    "Fault",
    "Freedrive",
    "JobFinished",
    "JobPlan",
    "Jog",
    "JogRefresh",
    "JogStop",
    "ModeChanged",
    "PhaseChanged",
    "PoseRecorded",
    "RecordPose",
    "ResetFault",
    "Shutdown",
    "SimFault",
    "SimFaultsReported",
    "Snapshot",
    "StartJob",
    "Stop",
    "TelemetryFlushed",
    "WorkerExited",
    "ZeroSensor",
]

JobOutcome = Literal["done", "stopped", "failed"]
Mode = Literal["idle", "job", "jog", "freedrive", "retract"]
JogFrame = Literal["base", "tool"]
SimFaultAction = Literal["inject", "clear", "report"]

Vector3 = tuple[float, float, float]


# --- commands ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class JobPlan:
    """A planned trajectory as plain arrays (m samples, one per control tick).

    Attributes
    ----------
    t_s : (m,) sample times, s; their spacing must be the loop period
    p_base_m : (m, 3) planned TCP positions, m
    rotvec_base_tcp : (m, 3) planned TCP orientations, UR rotation vectors, rad
    tool_axis_base : (m, 3) planned tool axes (unit, into the surface)
    v_m_per_s : (m,) planned path speed, m/s
    """

    t_s: FloatArray
    p_base_m: FloatArray
    rotvec_base_tcp: FloatArray
    tool_axis_base: FloatArray
    v_m_per_s: FloatArray

    @classmethod
    def from_trajectory(cls, traj: Trajectory) -> JobPlan:
        return cls(
            t_s=np.array(traj.t_s, dtype=np.float64),
            p_base_m=np.array(traj.p_base_m, dtype=np.float64),
            rotvec_base_tcp=np.array(traj.rotvec_base_tcp, dtype=np.float64),
            tool_axis_base=np.array(traj.tool_axis_base, dtype=np.float64),
            v_m_per_s=np.array(traj.v_m_per_s, dtype=np.float64),
        )

    @property
    def n_samples(self) -> int:
        return int(np.shape(self.t_s)[0])

    def errors(self) -> list[str]:
        """What makes the plan unusable, one message per problem; empty when fine."""
        m = np.shape(self.t_s)[0] if np.ndim(self.t_s) == 1 else -1
        if m < 2:
            return [f"plan.t_s: must have shape (m ≥ 2,), got {np.shape(self.t_s)}"]
        shapes = {
            "p_base_m": (m, 3),
            "rotvec_base_tcp": (m, 3),
            "tool_axis_base": (m, 3),
            "v_m_per_s": (m,),
        }
        errors = [
            f"plan.{name}: must have shape {shape}, got {np.shape(getattr(self, name))}"
            for name, shape in shapes.items()
            if np.shape(getattr(self, name)) != shape
        ]
        if errors:
            return errors
        for name in ("t_s", *shapes):
            if not np.isfinite(np.asarray(getattr(self, name), dtype=np.float64)).all():
                errors.append(f"plan.{name}: must be finite")
        if not errors and np.any(np.diff(self.t_s) <= 0.0):
            errors.append("plan.t_s: must be strictly increasing")
        return errors


@dataclass(frozen=True, eq=False)
class StartJob:
    """Run a planned job.

    Attributes
    ----------
    job_id : int
    plan : JobPlan
    recipe : JobRecipe
    controller : str
        A name in :data:`core.control.CONTROLLERS`.
    gains : dict
        Keyword gains for that controller (empty: its defaults).
    force_cap_n : float or None
        The job's force cap; the worker uses the lowest of this, the limits' absolute cap and
        ``recipe_force_factor × recipe.force_n``.
    servo_lag_s : float
        The robot's first-order servo lag from the cell config (the sequencer pre-compensates
        the corner cutting it causes); 0 when unknown.
    surface_depth_m : (m,) array or None
        Simulated cells only: the true surface's depth along the planned tool axis at each
        sample (:attr:`core.contact.SurfaceAlongPath.depth_m`). Ignored by real devices.
    surface_bounds_m : (2, 3) array or None
        Simulated cells only, with a workpiece mesh: the part's box in the base frame (lowest
        and highest corner, m); the simulated surface ends at it. None: no box.
    """

    job_id: int
    plan: JobPlan
    recipe: JobRecipe
    controller: str = "polishcell"
    gains: dict[str, float] = field(default_factory=dict)
    force_cap_n: float | None = None
    servo_lag_s: float = 0.0
    surface_depth_m: FloatArray | None = None
    surface_bounds_m: FloatArray | None = None


@dataclass(frozen=True)
class Stop:
    """Ramp the force down and retract, then end the job ``stopped`` (or end a jog)."""

    reason: str = "stopped by the operator"


@dataclass(frozen=True)
class Abort:
    """Stop motion now; a job ends ``stopped`` with the reason "aborted"."""


@dataclass(frozen=True)
class Jog:
    """Start or change a hold-to-run jog; it expires ``jog_timeout_s`` after the last refresh.

    ``linear_m_per_s`` and ``angular_rad_per_s`` are the TCP's velocity in ``frame`` (the
    robot base, or the TCP's own axes); each is capped at the limits' jog speeds.
    """

    linear_m_per_s: Vector3 = (0.0, 0.0, 0.0)
    angular_rad_per_s: Vector3 = (0.0, 0.0, 0.0)
    frame: JogFrame = "base"
    request_id: int = 0


@dataclass(frozen=True)
class JogRefresh:
    """Keep the current jog going (the operator still holds the button)."""


@dataclass(frozen=True)
class JogStop:
    """End the jog now."""


@dataclass(frozen=True)
class Freedrive:
    """Hand-guiding on or off (answered with :class:`Acknowledged` when ``request_id``)."""

    on: bool
    request_id: int = 0


@dataclass(frozen=True)
class RecordPose:
    """Report the actual TCP pose (answered with :class:`PoseRecorded`)."""

    path_id: int | None = None
    request_id: int = 0


@dataclass(frozen=True)
class ZeroSensor:
    """Bias the force sensor at its current load (refused during a job; answered with
    :class:`Acknowledged` when ``request_id``)."""

    request_id: int = 0


@dataclass(frozen=True)
class ResetFault:
    """Clear the latched fault (:attr:`Snapshot.fault`) once it is safe to: the cell idles,
    the robot's safety state is normal and the contact force along the tool axis is at most
    ``contact_threshold_n``. Refused, naming every condition not met; it moves nothing and
    resumes nothing (answered with :class:`Acknowledged` when ``request_id``)."""

    contact_threshold_n: float
    request_id: int = 0


@dataclass(frozen=True)
class BackOffTool:
    """Idle, the tool backs off ``distance_m`` straight along minus its own z axis (away from
    the part it presses on), at the limits' fault retract speed, then holds: the fault
    back-off, asked for by an operator. Refused unless the cell idles and the robot can move;
    a stop ends it where it is."""

    distance_m: float
    request_id: int = 0


@dataclass(frozen=True)
class SimFault:
    """A fault drill on a simulated cell (:class:`drivers.base.FaultInjectable`): ``inject``
    arms ``fault`` with ``value`` (its SI unit) ``after_s`` from now, ``clear`` ends every
    drill, ``report`` changes nothing. Answered with :class:`SimFaultsReported`, or refused
    on a robot without fault injection or for a bad drill; allowed in every mode (a drill
    during a job is the point)."""

    action: SimFaultAction
    fault: FaultName | None = None
    value: float | None = None
    after_s: float | None = None
    request_id: int = 0


@dataclass(frozen=True)
class Shutdown:
    """End any job (``stopped``), stop motion, release the devices and leave :meth:`run`."""

    reason: str = "shutdown"


Command = (
    StartJob
    | Stop
    | Abort
    | Jog
    | JogRefresh
    | JogStop
    | Freedrive
    | RecordPose
    | ZeroSensor
    | ResetFault
    | BackOffTool
    | SimFault
    | Shutdown
)


# --- events -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhaseChanged:
    job_id: int
    phase: str
    t: float


@dataclass(frozen=True)
class JobFinished:
    """A job ended; ``t`` is the worker's clock. The telemetry counts are final for the
    loop's side (the writer may still be committing: see :class:`TelemetryFlushed`)."""

    job_id: int
    state: JobOutcome
    reason: str
    t: float
    telemetry_rows: int = 0
    telemetry_dropped: int = 0
    #: The share of the planned path polished when it ended (:attr:`JobRun.progress`): a job
    #: stopped at 40 % says 0.4, not the 1.0 of its last phase; NaN if it never ran.
    progress: float = math.nan


@dataclass(frozen=True)
class Fault:
    """A safety fault: motion was stopped. ``job_id`` is the job it failed, if any."""

    reason: str
    t: float
    job_id: int | None = None


@dataclass(frozen=True)
class PoseRecorded:
    """The actual TCP pose, m and rad, base frame."""

    pose_base_tcp: tuple[float, float, float, float, float, float]
    t: float
    path_id: int | None = None
    request_id: int = 0


@dataclass(frozen=True)
class CommandRefused:
    """A command changed nothing; ``request_id`` is the command's (0: it had none)."""

    command: str
    reason: str
    t: float
    request_id: int = 0


@dataclass(frozen=True)
class Acknowledged:
    """A command with a ``request_id`` was carried out (the main process waits for this or a
    :class:`CommandRefused` with the same id to answer its HTTP request)."""

    command: str
    request_id: int
    t: float


@dataclass(frozen=True)
class SimFaultsReported(Acknowledged):
    """The answer to a :class:`SimFault`: an :class:`Acknowledged` (so it answers the request
    like one) with the cell's drills after the command and the spring's true contact force
    along the tool axis last cycle, N."""

    faults: tuple[InjectedFault, ...] = ()
    force_true_n: float = math.nan


@dataclass(frozen=True)
class ModeChanged:
    mode: Mode
    reason: str
    t: float


@dataclass(frozen=True)
class TelemetryFlushed:
    """A job's telemetry writer has committed everything it will."""

    job_id: int
    rows: int
    chunks: int
    dropped: int
    errors: tuple[str, ...] = ()


@dataclass(frozen=True)
class WorkerExited:
    reason: str
    t: float


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The live state, at most 30 times a second.

    ``pose_cmd`` is None when nothing is commanded (idle, freedrive); ``safety`` is the
    robot's state; ``fault`` the reason of the last fault since the last job start.
    """

    t: float
    mode: Mode
    phase: str | None
    job_id: int | None
    progress: float
    force_desired_n: float
    force_measured_n: float
    pose_cmd: FloatArray | None
    pose_act: FloatArray
    safety: str
    fault: str | None
    loop: LoopStats
    telemetry_dropped: int = 0
    snapshots_dropped: int = 0
    #: The loop runs under SCHED_FIFO.
    realtime: bool = False


Event = (
    PhaseChanged
    | JobFinished
    | Fault
    | PoseRecorded
    | CommandRefused
    | Acknowledged
    | ModeChanged
    | TelemetryFlushed
    | WorkerExited
    | Snapshot
)
