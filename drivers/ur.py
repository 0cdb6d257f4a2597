"""Universal Robots arm over RTDE through ur_rtde 1.6, and the arm's own TCP-force estimate.

:class:`UrRobot` implements :class:`drivers.base.Robot` on ur_rtde's
``RTDEControlInterface`` and ``RTDEReceiveInterface``; :class:`UrTcpForceSensor` implements
:class:`drivers.base.ForceSensor` on ``getActualTCPForce``. ur_rtde is imported only when a
robot connects without injected factories, so this module (and the tests' fakes in
``tests/fakes/ur_rtde.py``) work without it.

The worker's cycle against a :class:`UrRobot`::

    robot.start_cycle()     # initPeriod
    state = robot.state()   # pose, speed, safety bits and mode, connection, program
    robot.keepalive()       # kickWatchdog
    robot.servo(pose)       # servoL(pose, speed, acceleration, 1/rate_hz, lookahead, gain)
    robot.wait_cycle()      # waitPeriod

ur_rtde 1.6 calls used here, positionally, as its bindings declare them (``help()`` on 1.6.5):

- ``RTDEControlInterface(hostname, frequency=-1.0, flags=FLAG_UPLOAD_SCRIPT, ...)``
- ``servoL(pose: list[float], speed, acceleration, time, lookahead_time, gain) -> bool``;
  speed and acceleration are "NOT used in current version", lookahead_time in [0.03, 0.2] s,
  gain in [100, 2000]
- ``servoStop(a=10.0) -> bool`` (a: tool deceleration, m/s²), ``stopScript() -> None``
- ``setWatchdog(min_frequency=10.0) -> bool``, ``kickWatchdog() -> bool``
- ``initPeriod() -> datetime.timedelta``, ``waitPeriod(t_cycle_start: timedelta) -> None``
- ``teachMode() -> bool``, ``endTeachMode() -> bool``
- ``isConnected() -> bool``, ``isProgramRunning() -> bool``, ``disconnect() -> None``
- ``RTDEReceiveInterface(hostname, frequency=-1.0, variables=[], ...)``
- ``getActualTCPPose()``, ``getActualTCPSpeed()``, ``getActualTCPForce() -> list[float]``
- ``isProtectiveStopped()``, ``isEmergencyStopped() -> bool``, ``getSafetyMode() -> int``
- ``isConnected() -> bool``, ``disconnect() -> None``
"""

from __future__ import annotations

import importlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import timedelta
from types import ModuleType
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from core.profile import positive_number_error
from core.validation import Issue
from drivers.base import (
    Device,
    DriverError,
    FloatArray,
    ForceSample,
    RobotState,
    SafetyState,
    SensorHealth,
    check_pose,
)

__all__ = [
    "CB3_RATE_HZ",
    "E_SERIES_RATE_HZ",
    "GAIN_RANGE",
    "LOOKAHEAD_RANGE_S",
    "SAFETY_MODE_NAMES",
    "ControlFactory",
    "ReceiveFactory",
    "RtdeControl",
    "RtdeReceive",
    "UrConfig",
    "UrModel",
    "UrRobot",
    "UrTcpForceSensor",
    "safety_from_rtde",
]

log = logging.getLogger("polishcell.drivers.ur")

UrModel = Literal["cb3", "e-series"]

#: The controller's cycle: CB3 (the paper's UR10) runs 125 Hz, e-Series 500 Hz.
CB3_RATE_HZ = 125.0
E_SERIES_RATE_HZ = 500.0
_MODEL_RATE_HZ: dict[str, float] = {"cb3": CB3_RATE_HZ, "e-series": E_SERIES_RATE_HZ}

#: ur_rtde's documented bounds for servoL/servoJ (``help(RTDEControlInterface.servoL)``).
LOOKAHEAD_RANGE_S = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)

#: RTDE ``safety_mode`` codes, which ``getSafetyMode()`` returns unchanged (ur_rtde's
#: rtde_receive_interface.cpp reads the "safety_mode" output). Numbers from UR's client
#: library, include/ur_client_library/ur/datatypes.h (``enum class SafetyMode``), and the
#: same list in ur_dashboard_msgs/msg/SafetyMode.msg (1–13).
SAFETY_MODE_NAMES: dict[int, str] = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
    14: "TP_THREE_POSITION_ENABLING_STOP",
    15: "IMMI_EMERGENCY_STOP",
    16: "IMMI_SAFEGUARD_STOP",
    17: "PROFISAFE_WAITING_FOR_PARAMETERS",
    18: "PROFISAFE_AUTOMATIC_MODE_SAFEGUARD_STOP",
    19: "PROFISAFE_SAFEGUARD_STOP",
    20: "PROFISAFE_EMERGENCY_STOP",
    22: "SAFETY_API_SAFEGUARD_STOP",
}
_EMERGENCY_MODES = frozenset({6, 7, 15, 20})
# Safeguard and enabling-device stops halt the arm like a protective stop and clear the same
# way (reset the input, resume), so the job treats them alike.
_PROTECTIVE_MODES = frozenset({3, 5, 12, 13, 14, 16, 18, 19, 22})
_RUNNING_MODES: dict[int, SafetyState] = {1: "normal", 2: "reduced"}


def safety_from_rtde(protective_stopped: bool, emergency_stopped: bool, mode: int) -> SafetyState:
    """Map the receive interface's safety bits and ``safety_mode`` code to a SafetyState.

    The most severe reading wins: an emergency stop, then a fault (recovery, violation, fault,
    joint-ID validation, an undefined or unknown code), then a protective or safeguard stop.
    The bits are read besides the code because they come from ``safety_status_bits``, a
    separate RTDE output, and either alone must stop a job.
    """
    if emergency_stopped or mode in _EMERGENCY_MODES:
        return "emergency_stop"
    if mode not in _RUNNING_MODES and mode not in _PROTECTIVE_MODES:
        return "fault"
    if protective_stopped or mode in _PROTECTIVE_MODES:
        return "protective_stop"
    return _RUNNING_MODES[mode]


class RtdeControl(Protocol):
    """The part of ur_rtde's ``RTDEControlInterface`` this driver uses (positional calls)."""

    def servoL(
        self,
        pose: list[float],
        speed: float,
        acceleration: float,
        time: float,
        lookahead_time: float,
        gain: float,
        /,
    ) -> bool: ...

    def servoStop(self, a: float = ..., /) -> bool: ...

    def stopScript(self) -> None: ...

    def setWatchdog(self, min_frequency: float = ..., /) -> bool: ...

    def kickWatchdog(self) -> bool: ...

    def initPeriod(self) -> timedelta: ...

    def waitPeriod(self, t_cycle_start: timedelta, /) -> None: ...

    def teachMode(self) -> bool: ...

    def endTeachMode(self) -> bool: ...

    def isConnected(self) -> bool: ...

    def isProgramRunning(self) -> bool: ...

    def disconnect(self) -> None: ...


class RtdeReceive(Protocol):
    """The part of ur_rtde's ``RTDEReceiveInterface`` this driver uses."""

    def getActualTCPPose(self) -> list[float]: ...

    def getActualTCPSpeed(self) -> list[float]: ...

    def getActualTCPForce(self) -> list[float]: ...

    def isProtectiveStopped(self) -> bool: ...

    def isEmergencyStopped(self) -> bool: ...

    def getSafetyMode(self) -> int: ...

    def isConnected(self) -> bool: ...

    def disconnect(self) -> None: ...


#: ``(hostname, frequency_hz) -> interface``; the defaults construct ur_rtde's classes.
ControlFactory = Callable[[str, float], RtdeControl]
ReceiveFactory = Callable[[str, float], RtdeReceive]


def _ur_rtde_module(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise DriverError(
            f"the UR driver needs ur_rtde 1.6 ({name} not importable: {e}); "
            "install it with `pip install 'ur_rtde>=1.6,<1.7'`"
        ) from e


def _real_control(hostname: str, frequency_hz: float) -> RtdeControl:
    module = _ur_rtde_module("rtde_control")
    interface: RtdeControl = module.RTDEControlInterface(hostname, frequency=frequency_hz)
    return interface


def _real_receive(hostname: str, frequency_hz: float) -> RtdeReceive:
    module = _ur_rtde_module("rtde_receive")
    interface: RtdeReceive = module.RTDEReceiveInterface(hostname, frequency=frequency_hz)
    return interface


def _range_error(name: str, value: object, low: float, high: float, unit: str) -> str | None:
    message = positive_number_error(name, value)
    if message is not None:
        return message
    assert isinstance(value, int | float | np.floating | np.integer)
    if not low <= value <= high:
        return Issue(
            name, f"must be in [{low:g}, {high:g}]{unit} as ur_rtde requires (got {value:g})"
        )
    return None


def _non_negative_error(name: str, value: object) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        return Issue(name, f"must be a number (got {value!r})")
    if not math.isfinite(value) or value < 0.0:
        return Issue(name, f"must be zero or positive and finite (got {value})")
    return None


@dataclass(frozen=True)
class UrConfig:
    """How to reach and servo a UR arm.

    Attributes
    ----------
    host : str
        The controller's address (hostname or IP).
    model : "cb3" or "e-series"
        Sets the default rate: 125 Hz on CB3 (the paper's UR10), 500 Hz on e-Series; e-Series
        also reports its TCP wrench in :attr:`RobotState.tcp_force_n`.
    rate_hz : float or None
        Servo and RTDE rate, Hz, > 0 and ≤ 500; None: the model's rate. Other rates are
        allowed and warned about (:meth:`warnings`).
    lookahead_time_s : float
        servoL's lookahead, s, in [0.03, 0.2]: longer is smoother and lags more.
    gain : float
        servoL's proportional gain, in [100, 2000]: higher follows tighter.
    servo_speed_m_per_s, servo_acceleration_m_per_s2 : float
        Passed to servoL, which ignores both in ur_rtde 1.6; ≥ 0.
    watchdog_min_hz : float
        The robot side stops the script when the watchdog goes unkicked for
        ``1 / watchdog_min_hz`` s; > 0 and ≤ the rate (it is kicked once a cycle).
    stop_deceleration_m_per_s2 : float
        Tool deceleration of ``servoStop``, m/s², > 0 (ur_rtde's default is 10).
    """

    host: str
    model: UrModel = "cb3"
    rate_hz: float | None = None
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    servo_speed_m_per_s: float = 0.25
    servo_acceleration_m_per_s2: float = 1.2
    watchdog_min_hz: float = 10.0
    stop_deceleration_m_per_s2: float = 10.0

    @property
    def effective_rate_hz(self) -> float:
        """``rate_hz``, or the model's rate when it is None."""
        if self.rate_hz is not None:
            return float(self.rate_hz)
        return _MODEL_RATE_HZ.get(self.model, CB3_RATE_HZ)

    @property
    def period_s(self) -> float:
        """The cycle, s: servoL's ``time`` argument."""
        return 1.0 / self.effective_rate_hz

    def validate(self) -> list[str]:
        """One message per bad field, each starting with the field name; empty when valid."""
        messages: list[str] = []
        host: object = self.host
        if not isinstance(host, str) or not host.strip():
            messages.append(
                Issue("host", f"must be a non-empty hostname or IP address (got {host!r})")
            )
        if self.model not in _MODEL_RATE_HZ:
            messages.append(Issue("model", f"must be 'cb3' or 'e-series' (got {self.model!r})"))
        rate_message = positive_number_error("rate_hz", self.rate_hz)
        if rate_message is None and self.rate_hz is not None and self.rate_hz > E_SERIES_RATE_HZ:
            rate_message = Issue(
                "rate_hz", f"at most {E_SERIES_RATE_HZ:g} Hz (got {self.rate_hz:g})", self.rate_hz
            )
        candidates = [
            rate_message,
            _range_error("lookahead_time_s", self.lookahead_time_s, *LOOKAHEAD_RANGE_S, " s"),
            _range_error("gain", self.gain, *GAIN_RANGE, ""),
            _non_negative_error("servo_speed_m_per_s", self.servo_speed_m_per_s),
            _non_negative_error("servo_acceleration_m_per_s2", self.servo_acceleration_m_per_s2),
            positive_number_error("watchdog_min_hz", self.watchdog_min_hz),
            positive_number_error("stop_deceleration_m_per_s2", self.stop_deceleration_m_per_s2),
        ]
        messages.extend(m for m in candidates if m is not None)
        if (
            rate_message is None
            and positive_number_error("watchdog_min_hz", self.watchdog_min_hz) is None
            and self.watchdog_min_hz > self.effective_rate_hz
        ):
            messages.append(
                Issue(
                    "watchdog_min_hz",
                    f"{self.watchdog_min_hz:g} Hz is faster than the "
                    f"{self.effective_rate_hz:g} Hz cycle that kicks it; it would always trip",
                )
            )
        return messages

    def warnings(self) -> list[str]:
        """Valid but unusual settings, one message each (empty when there are none)."""
        if self.validate() or self.rate_hz is None:
            return []
        native = _MODEL_RATE_HZ[self.model]
        if self.rate_hz == native:
            return []
        if self.model == "cb3" and self.rate_hz > native:
            return [
                f"rate_hz: {self.rate_hz:g} Hz is faster than a CB3 controller's "
                f"{native:g} Hz; commands between its cycles are lost"
            ]
        return [
            f"rate_hz: {self.rate_hz:g} Hz is not the {self.model} controller's {native:g} Hz; "
            "servoL then interpolates over a cycle the controller does not run at"
        ]


def _checked_pose(pose_base_tcp: npt.ArrayLike) -> list[float]:
    """The pose as six finite floats, or ValueError: nothing else may reach the robot."""
    return [float(v) for v in check_pose(pose_base_tcp)]


def _vector6(values: Sequence[float]) -> FloatArray | None:
    """A reading of six numbers as an array, or None if it is not one (short, not numbers)."""
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (6,) else None


class UrRobot(Device):
    """A UR arm servoed with ``servoL`` over ur_rtde; see the module docstring for the cycle.

    Parameters
    ----------
    config : UrConfig
        Checked here: ValueError with the :meth:`UrConfig.validate` messages joined by "; ".
    control_factory, receive_factory : callable or None
        ``(hostname, frequency_hz) -> interface``; None: ur_rtde's ``RTDEControlInterface``
        and ``RTDEReceiveInterface``, imported on :meth:`connect`. Tests pass fakes.

    Notes
    -----
    :meth:`stop` and :meth:`close` never raise: they run on exit paths after a fault, where the
    connection may be gone; what fails is logged and kept in :attr:`close_errors`.
    """

    #: The worker paces its loop on initPeriod/waitPeriod (start_cycle/wait_cycle): the
    #: robot's own clock, which servoL's cycle time must match.
    paces_itself = True

    def __init__(
        self,
        config: UrConfig,
        control_factory: ControlFactory | None = None,
        receive_factory: ReceiveFactory | None = None,
    ) -> None:
        messages = config.validate()
        if messages:
            raise ValueError("; ".join(messages))
        for message in config.warnings():
            log.warning("UR at %s: %s", config.host, message)
        self.config = config
        self.rate_hz: float = config.effective_rate_hz
        self._control_factory = control_factory or _real_control
        self._receive_factory = receive_factory or _real_receive
        self._control: RtdeControl | None = None
        self._receive: RtdeReceive | None = None
        self._servoing = False
        self._freedrive = False
        self._t_cycle_start: timedelta | None = None
        self._last_pose: FloatArray = np.full(6, np.nan)
        self._last_speed: FloatArray = np.zeros(6)
        self._read_failing = False
        #: servoL calls the robot did not accept (it answered False), since connect.
        self.rejected_commands = 0
        #: kickWatchdog calls the robot did not accept, since connect.
        self.rejected_kicks = 0
        #: What failed during the last :meth:`close` (and :meth:`stop`), as text.
        self.close_errors: list[str] = []

    # -- connection -------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """Connected and not yet closed."""
        return self._control is not None

    @property
    def receive_interface(self) -> RtdeReceive:
        """The open receive interface (for :class:`UrTcpForceSensor`); DriverError if closed."""
        if self._receive is None:
            raise DriverError(f"UR at {self.config.host}: not connected")
        return self._receive

    def connect(self) -> None:
        """Open receive, then control; arm the watchdog at once; refuse a dead link.

        Raises
        ------
        DriverError
            ur_rtde could not connect, the watchdog was not accepted, or either interface
            reports itself disconnected; whatever was opened is released first.
        """
        if self._control is not None:
            return
        host = self.config.host
        rate = self.rate_hz
        self.close_errors = []
        try:
            self._receive = self._receive_factory(host, rate)
            self._control = self._control_factory(host, rate)
            # Before anything else: from here the script on the robot stops by itself if this
            # process hangs or dies.
            armed = self._control.setWatchdog(self.config.watchdog_min_hz)
            if not armed:
                raise DriverError(f"UR at {host}: the watchdog was not accepted")
            if not (self._receive.isConnected() and self._control.isConnected()):
                raise DriverError(f"UR at {host}: RTDE reports not connected")
        except Exception as e:
            self._release()
            if isinstance(e, DriverError):
                raise
            raise DriverError(f"UR at {host}: could not connect over RTDE: {e}") from e
        self._servoing = False
        self._freedrive = False
        self._read_failing = False
        self.rejected_commands = 0
        self.rejected_kicks = 0

    def close(self) -> None:
        """Stop servoing, end freedrive, stop the script, disconnect both. Idempotent.

        Every step is tried even when one before it failed; nothing is raised.
        """
        if self._control is None and self._receive is None:
            return
        self.close_errors = []
        self._release()

    def _release(self) -> None:
        control, receive = self._control, self._receive
        if control is not None:
            if self._freedrive:
                self._attempt("endTeachMode", control.endTeachMode)
                self._freedrive = False
            self.stop()
            self._attempt("stopScript", control.stopScript)
            self._attempt("control.disconnect", control.disconnect)
        if receive is not None:
            self._attempt("receive.disconnect", receive.disconnect)
        self._control = None
        self._receive = None
        self._t_cycle_start = None

    def _attempt(self, what: str, call: Callable[..., object], *args: float) -> None:
        try:
            call(*args)
        except Exception as e:
            message = f"{what}: {type(e).__name__}: {e}"
            self.close_errors.append(message)
            log.warning("UR at %s: %s failed on the way out", self.config.host, message)

    # -- the cycle --------------------------------------------------------------------------

    def _open_control(self) -> RtdeControl:
        if self._control is None:
            raise DriverError(f"UR at {self.config.host}: not connected")
        return self._control

    def start_cycle(self) -> None:
        """``initPeriod``: mark the cycle's start for :meth:`wait_cycle`."""
        self._t_cycle_start = self._open_control().initPeriod()

    def wait_cycle(self) -> None:
        """``waitPeriod``: sleep to the end of the cycle begun by :meth:`start_cycle`."""
        control = self._open_control()
        if self._t_cycle_start is None:
            raise RuntimeError("wait_cycle() without start_cycle() in this cycle")
        t_start, self._t_cycle_start = self._t_cycle_start, None
        control.waitPeriod(t_start)

    def state(self) -> RobotState:
        """Read pose, speed, both safety bits, the safety mode, both links and the program.

        A read that raises, or a pose or speed that is not six numbers, is reported as
        ``connected=False, safety="fault"`` with the last good pose (NaN before the first):
        the worker stops on that, and never servoes from a made-up pose.
        """
        control = self._open_control()
        receive = self._receive
        assert receive is not None
        try:
            pose = _vector6(receive.getActualTCPPose())
            speed = _vector6(receive.getActualTCPSpeed())
            protective = bool(receive.isProtectiveStopped())
            emergency = bool(receive.isEmergencyStopped())
            mode = int(receive.getSafetyMode())
            connected = bool(receive.isConnected()) and bool(control.isConnected())
            program_running = bool(control.isProgramRunning())
            force = None
            if self.config.model == "e-series":
                force = _vector6(receive.getActualTCPForce())
        except Exception as e:
            return self._fault_state(f"state read failed: {type(e).__name__}: {e}")
        if pose is None or speed is None:
            return self._fault_state("pose or speed from RTDE is not six numbers")
        self._read_failing = False
        self._last_pose, self._last_speed = pose, speed
        return RobotState(
            pose_base_tcp=pose,
            speed_base_tcp=speed,
            connected=connected,
            safety=safety_from_rtde(protective, emergency, mode),
            program_running=program_running,
            tcp_force_n=force,
        )

    def _fault_state(self, why: str) -> RobotState:
        # Once per run of failures: the worker reads every cycle, at up to 500 Hz.
        if not self._read_failing:
            log.warning("UR at %s: %s", self.config.host, why)
        self._read_failing = True
        return RobotState(
            pose_base_tcp=self._last_pose.copy(),
            speed_base_tcp=self._last_speed.copy(),
            connected=False,
            safety="fault",
            program_running=False,
        )

    def keepalive(self) -> None:
        """``kickWatchdog``. A lost link raises DriverError (the watchdog then stops the arm)."""
        control = self._open_control()
        try:
            kicked = control.kickWatchdog()
        except Exception as e:
            raise DriverError(f"UR at {self.config.host}: kickWatchdog failed: {e}") from e
        if not kicked:
            self.rejected_kicks += 1

    def servo(self, pose_base_tcp: FloatArray) -> None:
        """``servoL`` to ``pose_base_tcp`` (6,), m and rad, over one cycle.

        Raises
        ------
        ValueError
            The pose is not six finite numbers, or freedrive is on; nothing is sent.
        DriverError
            Not connected, or servoL raised (the link is gone).

        A command the robot answers False to (protective stop, script not running) is counted
        in :attr:`rejected_commands`, not raised: :meth:`state` reports why.
        """
        pose = _checked_pose(pose_base_tcp)
        control = self._open_control()
        if self._freedrive:
            raise ValueError("servo() refused: freedrive is on")
        config = self.config
        # Set first: should servoL raise half-way, the exit path still sends servoStop.
        self._servoing = True
        try:
            accepted = control.servoL(
                pose,
                config.servo_speed_m_per_s,
                config.servo_acceleration_m_per_s2,
                config.period_s,
                config.lookahead_time_s,
                config.gain,
            )
        except Exception as e:
            raise DriverError(f"UR at {config.host}: servoL failed: {e}") from e
        if not accepted:
            self.rejected_commands += 1

    def stop(self) -> None:
        """``servoStop`` at the configured deceleration if servoing. Idempotent; never raises."""
        control = self._control
        if control is None or not self._servoing:
            return
        self._servoing = False
        self._attempt("servoStop", control.servoStop, self.config.stop_deceleration_m_per_s2)

    def freedrive(self, on: bool) -> None:
        """Hand-guiding: ``teachMode`` (servoing stops first) or ``endTeachMode``.

        Raises
        ------
        DriverError
            Not connected, or the robot did not accept the mode change.
        """
        control = self._open_control()
        if on:
            self.stop()
            accepted = control.teachMode()
        else:
            accepted = control.endTeachMode()
        if not accepted:
            verb = "teachMode" if on else "endTeachMode"
            raise DriverError(f"UR at {self.config.host}: {verb} not accepted")
        self._freedrive = on


class UrTcpForceSensor(Device):
    """The arm's own TCP wrench (``getActualTCPForce``) as a :class:`ForceSensor`.

    Meant for e-Series, whose flange sensor measures it; a CB3 estimates it from joint
    currents, tens of newtons off. It shares the receive interface of a connected
    :class:`UrRobot`, which owns the connection: :meth:`connect` and :meth:`close` open and
    release nothing of their own.

    Every :meth:`latest` call while started polls one reading: ``sequence`` counts readings from
    1, ``status`` is 0 and ``t_s`` is the clock at the read. While the receive interface reports
    disconnected, or a reading is not six finite numbers, :meth:`latest` returns the previous
    sample unchanged (its ``t_s`` ages, so the worker's staleness check trips) and the health
    counts it.

    The wrench is UR's: at the TCP, payload compensated, expressed in the robot's **base**
    frame (:attr:`frame`), not in a sensor frame. :meth:`bias` is done here, by subtracting the
    reading at that moment, so it works the same on CB3 and leaves the robot's own F/T zero
    (``zeroFtSensor``) to whatever else runs on it.
    """

    #: The frame :attr:`ForceSample.wrench_n` is expressed in.
    frame: Literal["base"] = "base"

    def __init__(self, robot: UrRobot, clock: Callable[[], float] = time.monotonic) -> None:
        self._robot = robot
        self._clock = clock
        self._connected = False
        self._streaming = False
        self._sequence = 0
        self._latest: ForceSample | None = None
        self._bias: FloatArray = np.zeros(6)
        self._stale = False
        self._health = SensorHealth()

    def connect(self) -> None:
        """Check the robot is connected. DriverError if not."""
        self._robot.receive_interface  # noqa: B018 - raises DriverError when not connected
        self._connected = True

    def close(self) -> None:
        self.stop()
        self._connected = False

    def start(self) -> None:
        if not self._connected:
            raise DriverError("UR TCP force: start() before connect()")
        self._streaming = True
        self._health = SensorHealth()

    def stop(self) -> None:
        self._streaming = False

    def _read(self) -> FloatArray | None:
        """One raw reading, or None (and a health entry) when there is no good one."""
        try:
            receive = self._robot.receive_interface
            if not receive.isConnected():
                if not self._stale:
                    self._health.faults.append("receive interface disconnected")
                self._stale = True
                return None
            wrench = _vector6(receive.getActualTCPForce())
        except Exception as e:
            if not self._stale:
                self._health.faults.append(f"getActualTCPForce failed: {type(e).__name__}: {e}")
            self._stale = True
            return None
        self._stale = False
        if wrench is None or not np.all(np.isfinite(wrench)):
            self._health.status_errors += 1
            return None
        return wrench

    def latest(self) -> ForceSample | None:
        """Poll one reading (while started) and return the newest good sample, or None."""
        if not self._streaming:
            return self._latest
        wrench = self._read()
        if wrench is None:
            return self._latest
        self._sequence += 1
        self._health.samples += 1
        self._latest = ForceSample(
            wrench_n=wrench - self._bias, sequence=self._sequence, t_s=self._clock(), status=0
        )
        return self._latest

    def bias(self) -> None:
        """Take the current reading as zero. DriverError if there is no good reading now."""
        wrench = self._read()
        if wrench is None:
            raise DriverError("UR TCP force: no reading to bias against")
        self._bias = wrench

    def health(self) -> SensorHealth:
        return self._health
