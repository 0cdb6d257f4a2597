"""A simulated arm behind the :class:`drivers.base.Robot` interface, on the servo model.

The TCP position follows the commanded one through :class:`drivers.sim.servo.ServoModel3D`
(a transport delay, then a first-order lag; UR-like numbers by default). The orientation goes
through a second ServoModel3D on the rotation vector, *unwrapped* against the previous
command first: UR poses of a tool pointing down sit near θ = π, where the canonical rotation
vector jumps from ``π·n`` to ``-π·n`` between two nearly equal commands, and a componentwise
filter across that jump would swing the tool through the identity. Unwrapped, a delay gives
back exactly an earlier command's rotation; the lag interpolates componentwise, which differs
from the geodesic by second order in the (sub-milliradian) step per tick. Reported rotation
vectors are canonical (θ ≤ π), as a UR reports them.

Time is the worker's: one :meth:`SimRobot.wait_cycle` is one servo tick, and it returns at
once unless ``realtime`` is set (then it sleeps to the cycle's deadline, on a fixed grid of
periods from the first :meth:`~SimRobot.start_cycle`, so the servo tick's own ~100 µs and the
sleep's late wake-ups do not stretch every period). Between
:meth:`~SimRobot.servo` calls the last command is held, as a UR holds its servo target.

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

from core.poses import quat_conjugate, quat_from_rotvec, quat_multiply, rotvec_from_quat
from core.profile import positive_number_error
from drivers.base import Device, DriverError, FloatArray, RobotState, SafetyState, check_pose
from drivers.sim.servo import UR_SERVO_DELAY_S, UR_SERVO_LAG_S, ServoConfig, ServoModel3D

__all__ = ["SimRobot", "SimRobotConfig"]

_SAFETY_STATES: tuple[str, ...] = get_args(SafetyState)
_MOVING_STATES = ("normal", "reduced")
_TAU = 2.0 * math.pi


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

    def validate(self) -> list[str]:
        """One message per bad field, each starting with the field name; empty when valid."""
        rate = positive_number_error("rate_hz", self.rate_hz)
        if rate is not None:
            return [rate]
        messages = self.servo.validate()
        realtime: object = self.realtime
        if not isinstance(realtime, bool):
            messages.append(f"realtime: must be True or False (got {realtime!r})")
        return messages


_checked_pose = check_pose


def _unwrap_rotvec(r: FloatArray, reference: FloatArray) -> FloatArray:
    """The rotation vector of the same rotation as ``r`` nearest to ``reference``.

    The equivalents of ``θ·n`` are ``(θ + 2πk)·n`` for integer ``k``.
    """
    theta = float(np.linalg.norm(r))
    if theta > 1e-12:
        axis = r / theta
    else:
        ref_norm = float(np.linalg.norm(reference))
        if ref_norm < math.pi:
            return r.copy()
        axis = reference / ref_norm
    k = round((float(axis @ reference) - theta) / _TAU)
    unwrapped: FloatArray = (theta + _TAU * k) * axis
    return unwrapped


def _canonical_rotvec(r: FloatArray) -> FloatArray:
    return rotvec_from_quat(quat_from_rotvec(r), canonical=True)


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
        self._position = ServoModel3D(servo.sample_time_s, servo.delay_s, servo.lag_s, servo.ideal)
        self._rotation = ServoModel3D(servo.sample_time_s, servo.delay_s, servo.lag_s, servo.ideal)
        self._pose = _checked_pose(initial_pose, "initial_pose")
        self._pose[3:] = _canonical_rotvec(self._pose[3:])
        self._speed: FloatArray = np.zeros(6)
        self._held: FloatArray | None = None
        self._rotvec_command: FloatArray = self._pose[3:].copy()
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
        self._pose = _checked_pose(pose_base_tcp)
        self._pose[3:] = _canonical_rotvec(self._pose[3:])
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
            pose_base_tcp=self._pose.copy(),
            speed_base_tcp=self._speed.copy(),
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
        pose = _checked_pose(pose_base_tcp)
        self._check_open()
        if self._freedrive:
            raise ValueError("servo() refused: freedrive is on")
        if not self.connected:
            raise DriverError("simulated robot: link is down")
        if self._safety not in _MOVING_STATES or not self.program_running:
            self.rejected_commands += 1
            return
        pose[3:] = _unwrap_rotvec(pose[3:], self._rotvec_command)
        self._rotvec_command = pose[3:].copy()
        self._held = pose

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
        """Both servos at rest at the actual pose, nothing held."""
        self._position.reset(self._pose[:3])
        self._rotvec_command = self._pose[3:].copy()
        self._rotation.reset(self._rotvec_command)
        self._held = None

    def _halt(self) -> None:
        self._speed = np.zeros(6)
        self._rest()

    def _tick(self) -> None:
        self.cycles += 1
        if self._held is None:
            self._speed = np.zeros(6)
            return
        previous = self._pose
        position = self._position.step(self._held[:3])
        rotvec = _canonical_rotvec(self._rotation.step(self._held[3:]))
        pose: FloatArray = np.concatenate([position, rotvec])
        speed: FloatArray = np.empty(6)
        speed[:3] = (position - previous[:3]) / self._period_s
        # Base-frame angular velocity: the rotation from the last pose to this one.
        step = quat_multiply(
            quat_from_rotvec(rotvec), quat_conjugate(quat_from_rotvec(previous[3:]))
        )
        speed[3:] = rotvec_from_quat(step, canonical=True) / self._period_s
        self._pose = pose
        self._speed = speed
