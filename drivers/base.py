"""One interface per device kind: the robot arm and the force/torque sensor.

Implementations are chosen from the cell config; fakes for tests live under ``tests/fakes/``.
Everything here is SI: metres, seconds, newtons, radians. A pose is the UR convention
``[x, y, z, rx, ry, rz]`` (position in m, rotation vector in rad) of the TCP in the robot base
frame, ``pose_base_tcp``.

The worker owns the clock and calls these from its control loop only; no call may block for
longer than a control period, and no implementation raises inside a cycle for a condition it
can report in its state instead (a protective stop is a state, not an exception).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import TracebackType
from typing import Literal, Protocol, Self, runtime_checkable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

SafetyState = Literal["normal", "reduced", "protective_stop", "emergency_stop", "fault"]


def check_pose(pose: npt.ArrayLike, name: str = "pose_base_tcp") -> FloatArray:
    """``pose`` as a new (6,) float array, or ValueError naming ``name``: the last check before
    a command reaches a robot, so nothing but six finite numbers (m, rad) passes."""
    try:
        a = np.array(pose, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be 6 numbers (m, rad): {e}") from e
    if a.shape != (6,):
        raise ValueError(f"{name} must have shape (6,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


class Device:
    """``with`` for any device: :meth:`connect` on entry, :meth:`close` on every exit.

    Subclasses define both; ``close`` must be idempotent and must not raise, since it runs on
    the way out of a fault or an exception.
    """

    def connect(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class DriverError(RuntimeError):
    """A device that cannot be used: not reachable, refused the connection, lost it."""


@dataclass(frozen=True)
class RobotState:
    """What the robot reports at the start of a cycle.

    Attributes
    ----------
    pose_base_tcp : (6,) array
        Actual TCP pose, m and rad (UR rotation vector), base frame.
    speed_base_tcp : (6,) array
        Actual TCP speed, m/s and rad/s, base frame.
    connected : bool
        Both the control and the receive channel are up.
    safety : SafetyState
        The controller's safety state; anything but "normal"/"reduced" stops a job.
    program_running : bool
        The robot side accepts servo commands (on UR: the RTDE control script runs).
    tcp_force_n : (6,) array or None
        The robot's own TCP wrench estimate (N, N·m, base frame) where it has one (e-Series).
    """

    pose_base_tcp: FloatArray
    speed_base_tcp: FloatArray
    connected: bool
    safety: SafetyState
    program_running: bool
    tcp_force_n: FloatArray | None = None


@runtime_checkable
class Robot(Protocol):
    """A position-servoed arm. ``rate_hz`` is the rate it expects servo commands at."""

    rate_hz: float

    def connect(self) -> None: ...

    def close(self) -> None:
        """Stop any motion, release the robot side (on UR: servoStop, stopScript). Idempotent."""

    def state(self) -> RobotState: ...

    def start_cycle(self) -> None:
        """Mark the start of a control cycle (on UR: ``initPeriod``)."""

    def wait_cycle(self) -> None:
        """Sleep to the end of the cycle begun by :meth:`start_cycle` (on UR: ``waitPeriod``)."""

    def keepalive(self) -> None:
        """Tell the robot side the controller is alive this cycle (on UR: ``kickWatchdog``)."""

    def servo(self, pose_base_tcp: FloatArray) -> None:
        """Command the next pose (m, rad). Callers check it is finite; implementations too."""

    def stop(self) -> None:
        """Stop servoing now (decelerate to a halt). Safe in any state; idempotent."""

    def freedrive(self, on: bool) -> None:
        """Hand-guiding on or off (on UR: ``teachMode`` / ``endTeachMode``)."""

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


@runtime_checkable
class SelfPaced(Protocol):
    """Optional, beside :class:`Robot`: an arm whose :meth:`Robot.wait_cycle` may itself sleep
    to the end of the cycle (ur_rtde's ``waitPeriod``; the simulated arm in real time). The
    worker checks with ``isinstance`` and, where ``paces_itself`` is true, leaves the timing
    to it instead of pacing the loop on its own deadlines."""

    #: ``wait_cycle`` sleeps to the cycle's deadline.
    paces_itself: bool


@runtime_checkable
class SimulatedSurface(Protocol):
    """Optional, beside :class:`Robot`: a simulated arm that also simulates the part a job
    presses on. Only the simulated cell implements it; a real arm never does (its part is
    real). The worker checks with ``isinstance``: it builds a job's surface on its preparation
    thread, swaps it in when the job starts, and clears it when the job has ended and nothing
    moves any more (after a back-off), so the part exists only while its job does.

    The surface along a plan exists only over the part's footprint (the rule:
    :class:`drivers.sim.devices.SimCell`); elsewhere the tool is in free space.
    """

    def prepare_job_surface(
        self,
        p_ref_m: FloatArray,
        axis: FloatArray,
        depth_m: FloatArray,
        bounds_m: FloatArray | None = None,
    ) -> object:
        """A job's surface, built without using it (it may take tens of ms): the true surface
        lies ``depth_m[k]`` (m) beyond planned point ``p_ref_m[k]`` (m, base frame) along the
        planned tool axis ``axis[k]``; ``bounds_m`` (2, 3), where known (a workpiece mesh):
        the part's box in the base frame, lowest and highest corner (m), which the footprint
        ends at too. ValueError for shapes or values it cannot use."""

    def use_job_surface(self, prepared: object) -> None:
        """Swap in a surface from :meth:`prepare_job_surface`; within a tick."""

    def clear_surface(self) -> None:
        """The job's part is gone: no job surface any more, from the first cycle the tool is
        off it. Idempotent, never raises."""


@dataclass(frozen=True)
class ForceSample:
    """One reading of a six-axis force/torque sensor.

    Attributes
    ----------
    wrench_n : (6,) array
        ``[Fx, Fy, Fz, Tx, Ty, Tz]`` in N and N·m, sensor frame, bias removed.
    sequence : int
        The device's sample counter (wraps where the device's does).
    t_s : float
        ``time.monotonic()`` when the sample arrived.
    status : int
        The device's status word; 0 is healthy.
    """

    wrench_n: FloatArray
    sequence: int
    t_s: float
    status: int = 0


@dataclass
class SensorHealth:
    """Counters a sensor keeps since :meth:`ForceSensor.start`."""

    samples: int = 0
    gaps: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    status_errors: int = 0
    faults: list[str] = field(default_factory=list)


@runtime_checkable
class ForceSensor(Protocol):
    """A streaming force/torque sensor; :meth:`latest` never blocks."""

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def start(self) -> None:
        """Begin streaming."""

    def stop(self) -> None:
        """Stop streaming. Idempotent."""

    def latest(self) -> ForceSample | None:
        """The newest sample, or None before the first one."""

    def bias(self) -> None:
        """Zero the sensor at its current load (on ATI: the RDT bias command)."""

    def health(self) -> SensorHealth: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


# --- fault drills (simulated devices only) ----------------------------------------------------

FaultName = Literal[
    "sensor_frozen",
    "sensor_silent",
    "sensor_nan",
    "sensor_rate",
    "force_spike",
    "surface_shift",
    "protective_stop",
    "link_lost",
]


@dataclass(frozen=True)
class InjectedFault:
    """One fault drill armed on a device.

    Attributes
    ----------
    fault : FaultName
    value : float or None
        In the fault's SI unit (:class:`FaultInjectable`); None for a fault without one.
    after_s : float
        The delay from the injection to the fault, s (0: at once).
    active : bool
        The fault has taken effect.
    """

    fault: FaultName
    value: float | None
    after_s: float
    active: bool


@runtime_checkable
class FaultInjectable(Protocol):
    """Optional, beside :class:`Robot`: a device that rehearses faults on command. Only the
    simulated cell implements it; a real driver never does, so that no request can fake a
    fault on a real arm. The worker checks with ``isinstance`` before it injects.

    The faults and their ``value`` (SI):

    - ``sensor_frozen``: the reading repeats bit-identically with fresh timestamps and
      sequence numbers (a stuck amplifier); no value.
    - ``sensor_silent``: no new samples (a dead cable); no value.
    - ``sensor_nan``: the readings are not finite; no value.
    - ``sensor_rate``: the sensor slows to ``value`` Hz.
    - ``force_spike``: ``value`` N pushes the tool towards the flange for a short time (a
      knock, a chip under the pad): the sensor reads it, the surface does not move.
    - ``surface_shift``: the surface moves ``value`` m towards the tool along its axis (a
      badly clamped part; negative: away from it).
    - ``protective_stop``: the arm goes into a protective stop; no value.
    - ``link_lost``: the robot's link drops; no value.
    """

    #: The spring's true contact force along the tool axis last cycle, N: what a drill's
    #: outcome is judged by (the sensor may be the thing that lies).
    force_true_n: float

    def inject(
        self, fault: FaultName, value: float | None = None, after_s: float | None = None
    ) -> None:
        """Arm ``fault``, ``after_s`` seconds (default 0) from now on the device's own clock;
        re-injecting a fault replaces it. ValueError "field: reason" on bad input, and nothing
        changes then."""

    def clear(self) -> None:
        """End every drill: the device is healthy again (nothing it stopped moves by itself)."""

    def injected(self) -> list[InjectedFault]:
        """The drills armed since the last :meth:`clear`, in the order they were injected."""
