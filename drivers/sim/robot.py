"""A simulated arm behind the :class:`drivers.base.Robot` interface, on the servo model.

The TCP position follows the commanded one through the servo model of
:mod:`drivers.sim.servo` (a transport delay, then a first-order lag; UR-like numbers by
default). The orientation goes through the same servo on the rotation vector, *unwrapped*
against the previous command first: UR poses of a tool pointing down sit near θ = π, where
the canonical rotation vector jumps from ``π·n`` to ``-π·n`` between two nearly equal
commands, and a componentwise filter across that jump would swing the tool through the
identity. Unwrapped, a delay gives back exactly an earlier command's rotation; the lag
interpolates componentwise, which differs from the geodesic by second order in the
(sub-milliradian) step per tick. Reported rotation vectors are canonical (θ ≤ π), as a UR
reports them.

Time is the worker's: one :meth:`SimRobot.wait_cycle` is one servo tick, and it returns at
once unless ``realtime`` is set (then it sleeps to the cycle's deadline, on a fixed grid of
periods from the first :meth:`~SimRobot.start_cycle`, so the servo tick's own few µs and the
sleep's late wake-ups do not stretch every period). Between
:meth:`~SimRobot.servo` calls the last command is held, as a UR holds its servo target.

A tick works on plain floats (:class:`~drivers.sim.servo.ServoModelN`, the unchecked
single-rotation kernels of :mod:`core.poses`): numpy calls on 3- and 4-vectors cost several
times the arithmetic they do, and a simulated job runs tens of thousands of ticks.

Knobs for tests: :attr:`SimRobot.safety`, :attr:`SimRobot.connected`,
:attr:`SimRobot.program_running`, :attr:`SimRobot.tcp_force_n` and :meth:`SimRobot.move_to`
(the arm pushed there, by hand in freedrive say).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import get_args

import numpy as np
import numpy.typing as npt

from core.poses import (
    Quat4,
    unchecked_canonical_rotvec,
    unchecked_quat_from_rotvec,
    unchecked_quat_multiply,
    unchecked_rotvec_from_quat,
)
from core.profile import positive_number_error
from core.validation import Issue, as_issue
from drivers.base import Device, DriverError, FloatArray, RobotState, SafetyState, check_pose
from drivers.sim.servo import UR_SERVO_DELAY_S, UR_SERVO_LAG_S, ServoConfig, ServoModelN

__all__ = ["SimRobot", "SimRobotConfig"]

_SAFETY_STATES: tuple[str, ...] = get_args(SafetyState)
_MOVING_STATES = ("normal", "reduced")
_TAU = 2.0 * math.pi
Pose6 = tuple[float, float, float, float, float, float]
_AT_REST: Pose6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SimRobotConfig:
    """The simulated arm.

    Attributes
    ----------
    rate_hz : float
        Servo rate, Hz (500: a UR e-Series; 125: a CB3).
    delay_s, lag_s, ideal : float, float, bool
        The servo model (:class:`drivers.sim.servo.ServoConfig`); ``ideal``: actual =
        commanded, the paper's ``B_a = B_t``.
    realtime : bool
        :meth:`SimRobot.wait_cycle` runs the tick, then sleeps to the end of the cycle: the
        deadlines ``t0 + k / rate_hz`` from the first :meth:`SimRobot.start_cycle` (a cycle
        more than a period late restarts the grid); False (default) returns at once.
    """

    rate_hz: float = 500.0
    delay_s: float = UR_SERVO_DELAY_S
    lag_s: float = UR_SERVO_LAG_S
    ideal: bool = False
    realtime: bool = False

    @property
    def servo(self) -> ServoConfig:
        return ServoConfig(1.0 / self.rate_hz, self.delay_s, self.lag_s, self.ideal)

    def validate(self) -> list[Issue]:
        """One issue per bad field (the servo's on its fields, ``delay_s``, ``lag_s``,
        ``ideal``); empty when valid."""
        rate = positive_number_error("rate_hz", self.rate_hz)
        if rate is not None:
            return [as_issue(rate)]
        messages = self.servo.validate()
        realtime: object = self.realtime
        if not isinstance(realtime, bool):
            messages.append(
                Issue("realtime", f"must be True or False (got {realtime!r})", realtime)
            )
        return messages


def _pose_floats(pose: npt.ArrayLike, name: str = "pose_base_tcp") -> Pose6:
    """``pose`` as six finite floats (m, rad), or :func:`drivers.base.check_pose`'s ValueError.

    A (6,) float array, what the worker sends every tick, is checked on floats; anything else
    goes through check_pose.
    """
    if isinstance(pose, np.ndarray) and pose.shape == (6,) and pose.dtype == np.float64:
        x0, x1, x2, x3, x4, x5 = pose.tolist()
        isfinite = math.isfinite
        if (
            isfinite(x0)
            and isfinite(x1)
            and isfinite(x2)
            and isfinite(x3)
            and isfinite(x4)
            and isfinite(x5)
        ):
            return x0, x1, x2, x3, x4, x5
    x0, x1, x2, x3, x4, x5 = check_pose(pose, name).tolist()
    return x0, x1, x2, x3, x4, x5


def _unwrap_rotvec(
    rx: float, ry: float, rz: float, reference: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The rotation vector of the same rotation as ``r`` nearest to ``reference`` (rad).

    The equivalents of ``θ·n`` are ``(θ + 2πk)·n`` for integer ``k``.
    """
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    fx, fy, fz = reference
    if theta > 1e-12:
        ax, ay, az = rx / theta, ry / theta, rz / theta
    else:
        ref_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if ref_norm < math.pi:
            return rx, ry, rz
        ax, ay, az = fx / ref_norm, fy / ref_norm, fz / ref_norm
    k = round((ax * fx + ay * fy + az * fz - theta) / _TAU)
    length = theta + _TAU * k
    return length * ax, length * ay, length * az


def _canonical_pose(pose: Pose6) -> Pose6:
    rx, ry, rz = unchecked_canonical_rotvec(pose[3], pose[4], pose[5])
    return pose[0], pose[1], pose[2], rx, ry, rz


class SimRobot(Device):
    """A :class:`drivers.base.Robot` on the servo model; see the module docstring.

    Parameters
    ----------
    config : SimRobotConfig
        Checked here: ValueError with the :meth:`SimRobotConfig.validate` messages.
    initial_pose : (6,) array-like
        Where the arm rests before the first command, m and rad.
    clock, sleep : callables
        For ``realtime``: ``time.monotonic`` and ``time.sleep`` unless a test passes others.

    Attributes
    ----------
    safety : SafetyState
        Settable. Setting anything but "normal"/"reduced" halts the arm where it is and
        makes it ignore commands (counted in :attr:`rejected_commands`) until set back.
    connected : bool
        Settable. False: :meth:`state` reports it and commands raise DriverError, as a UR
        whose link is gone.
    program_running : bool
        Settable. False: commands are ignored (counted), as a UR whose script stopped.
    tcp_force_n : (6,) array or None
        Reported in :attr:`RobotState.tcp_force_n`.
    cycles, keepalives : int
        Ticks run and :meth:`keepalive` calls, since :meth:`connect`.
    """

    def __init__(
        self,
        config: SimRobotConfig | None = None,
        initial_pose: npt.ArrayLike = (0.4, -0.1, 0.3, 0.0, math.pi, 0.0),
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.config = config if config is not None else SimRobotConfig()
        messages = self.config.validate()
        if messages:
            raise ValueError("; ".join(messages))
        self.rate_hz: float = float(self.config.rate_hz)
        self._period_s = 1.0 / self.rate_hz
        self._clock = clock
        self._sleep = sleep
        servo = self.config.servo
        # Position and rotation vector through one servo: both are reset and stepped together.
        self._servo = ServoModelN(6, servo.sample_time_s, servo.delay_s, servo.lag_s, servo.ideal)
        self._pose: Pose6 = _canonical_pose(_pose_floats(initial_pose, "initial_pose"))
        # The quaternion of the pose's rotation, kept for the next tick's angular speed.
        self._quat: Quat4 = unchecked_quat_from_rotvec(*self._pose[3:])
        self._speed: Pose6 = _AT_REST
        self._held: Pose6 | None = None
        self._rotvec_command: tuple[float, float, float] = self._pose[3:]
        self._safety: SafetyState = "normal"
        self.connected = True
        self.program_running = True
        self.tcp_force_n: FloatArray | None = None
        self._open = False
        self._freedrive = False
        self._t_cycle_start: float | None = None
        self._deadline: float | None = None
        self.cycles = 0
        self.keepalives = 0
        self.rejected_commands = 0
        self._rest()

    # -- knobs ------------------------------------------------------------------------------

    @property
    def safety(self) -> SafetyState:
        return self._safety

    @safety.setter
    def safety(self, value: SafetyState) -> None:
        if value not in _SAFETY_STATES:
            raise ValueError(f"safety must be one of {_SAFETY_STATES} (got {value!r})")
        self._safety = value
        if value not in _MOVING_STATES:
            self._halt()

    def move_to(self, pose_base_tcp: npt.ArrayLike) -> None:
        """Put the arm at ``pose_base_tcp`` now, at rest (what a hand does in freedrive)."""
        self._pose = _canonical_pose(_pose_floats(pose_base_tcp))
        self._quat = unchecked_quat_from_rotvec(*self._pose[3:])
        self._halt()

    @property
    def freedrive_on(self) -> bool:
        return self._freedrive

    @property
    def servoing(self) -> bool:
        """A command is held and being tracked."""
        return self._held is not None

    # -- Robot ------------------------------------------------------------------------------

    def connect(self) -> None:
        if not self.connected:
            raise DriverError("simulated robot: link is down")
        self._open = True
        self._deadline = None
        self.cycles = 0
        self.keepalives = 0
        self.rejected_commands = 0

    def close(self) -> None:
        if not self._open:
            return
        self.stop()
        self._freedrive = False
        self._open = False

    def _check_open(self) -> None:
        if not self._open:
            raise DriverError("simulated robot: not connected")

    def state(self) -> RobotState:
        self._check_open()
        force = None if self.tcp_force_n is None else np.array(self.tcp_force_n, dtype=float)
        return RobotState(
            pose_base_tcp=np.array(self._pose),
            speed_base_tcp=np.array(self._speed),
            connected=self.connected,
            safety=self._safety,
            program_running=self.program_running,
            tcp_force_n=force,
        )

    def start_cycle(self) -> None:
        self._check_open()
        self._t_cycle_start = self._clock()

    def wait_cycle(self) -> None:
        """Run one servo tick; with ``realtime``, then sleep to the cycle's deadline."""
        self._check_open()
        self._tick()
        start, self._t_cycle_start = self._t_cycle_start, None
        if not self.config.realtime or start is None:
            return
        period = self._period_s
        deadline = start + period if self._deadline is None else self._deadline + period
        now = self._clock()
        if now - deadline > period:
            deadline = now  # far behind (a stall): a new grid, not a burst of short cycles
        self._deadline = deadline
        if deadline > now:
            self._sleep(deadline - now)

    def keepalive(self) -> None:
        self._check_open()
        if not self.connected:
            raise DriverError("simulated robot: link is down")
        self.keepalives += 1

    def servo(self, pose_base_tcp: FloatArray) -> None:
        """Hold ``pose_base_tcp`` (6,), m and rad, as the command from the next tick on.

        Raises
        ------
        ValueError
            Not six finite numbers, or freedrive is on.
        DriverError
            Not connected, or the link is down.
        """
        x, y, z, rx, ry, rz = _pose_floats(pose_base_tcp)
        self._check_open()
        if self._freedrive:
            raise ValueError("servo() refused: freedrive is on")
        if not self.connected:
            raise DriverError("simulated robot: link is down")
        if self._safety not in _MOVING_STATES or not self.program_running:
            self.rejected_commands += 1
            return
        rotvec = _unwrap_rotvec(rx, ry, rz, self._rotvec_command)
        self._rotvec_command = rotvec
        self._held = (x, y, z, *rotvec)

    def stop(self) -> None:
        """Halt where the arm is now (an instant servoStop). Idempotent."""
        if self._held is not None:
            self._halt()

    def freedrive(self, on: bool) -> None:
        self._check_open()
        if on:
            self.stop()
        self._freedrive = on

    # -- the model --------------------------------------------------------------------------

    def _rest(self) -> None:
        """The servo at rest at the actual pose, nothing held."""
        self._servo.reset(self._pose)
        self._rotvec_command = self._pose[3:]
        self._held = None

    def _halt(self) -> None:
        self._speed = _AT_REST
        self._rest()

    def _tick(self) -> None:
        self.cycles += 1
        held = self._held
        if held is None:
            self._speed = _AT_REST
            return
        x, y, z, px, py, pz = self._servo.step(held)
        rx, ry, rz = unchecked_canonical_rotvec(px, py, pz)
        previous = self._pose
        dt = self._period_s
        # Base-frame angular velocity: the rotation from the last pose to this one.
        q = unchecked_quat_from_rotvec(rx, ry, rz)
        w0, x0, y0, z0 = self._quat
        wx, wy, wz = unchecked_rotvec_from_quat(*unchecked_quat_multiply(q, (w0, -x0, -y0, -z0)))
        self._speed = (
            (x - previous[0]) / dt,
            (y - previous[1]) / dt,
            (z - previous[2]) / dt,
            wx / dt,
            wy / dt,
            wz / dt,
        )
        self._pose = (x, y, z, rx, ry, rz)
        self._quat = q

    def pose_floats(self) -> Pose6:
        """The actual pose as six floats, m and rad, without :meth:`state`'s arrays (for the
        simulated cell's own tick; it does not check the link)."""
        return self._pose
