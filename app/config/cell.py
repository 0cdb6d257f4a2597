"""The cell configuration: one TOML file describes one robot cell (arm, sensor, tool, limits).

:func:`load_cell_config` reads and checks a file (or TOML text) into a :class:`CellSpec`,
:func:`build_devices` turns that into driver objects (not connected). The file speaks mm and rad
like the API and names its unit in every key (``_mm``, ``_s``, ``_n``, ``_hz``, ...); the spec
is SI. The format, every key, its unit and default: ``docs/cell.md``.

Which file: ``polishcell check-cell --config PATH``; the service reads the path in
``POLISHCELL_CELL_CONFIG`` (:data:`CELL_CONFIG_ENV`); with neither, the built-in simulated cell
``app/cells/sim.toml`` (:func:`default_cell_config_path`).

Errors name the dotted key and are collected, so one run lists everything wrong with a file
(:class:`CellConfigError`). A key nobody reads is an error too: in a safety file a typo such as
``force_cap_N`` must not silently leave the default in force.
"""

from __future__ import annotations

import math
import os
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt

from app.worker.limits import SafetyLimits
from core.gravity import Payload, R_base_sensor_from_pose_base_tcp
from core.poses import MM_PER_M
from drivers.base import ForceSensor, Robot
from drivers.netft import RDT_PORT, NetFtConfig, NetFtSensor
from drivers.sim.devices import SimCell, SimCellConfig, WristSensorConfig
from drivers.sim.robot import SimRobot, SimRobotConfig
from drivers.sim.servo import UR_SERVO_DELAY_S, UR_SERVO_LAG_S
from drivers.ur import GAIN_RANGE, LOOKAHEAD_RANGE_S, UrConfig, UrRobot, UrTcpForceSensor

__all__ = [
    "CELLS_DIR",
    "CELL_CONFIG_ENV",
    "DEFAULT_CELL",
    "LIMIT_KEYS",
    "CellConfigError",
    "CellSpec",
    "Pose6",
    "RobotKind",
    "RobotSpec",
    "SensorKind",
    "SensorSpec",
    "SimSensorSpec",
    "SimSpec",
    "build_devices",
    "builtin_cells",
    "default_cell_config_path",
    "load_cell_config",
    "resolve_cell_config",
]

FloatArray = npt.NDArray[np.float64]
RobotKind = Literal["sim", "ur"]
SensorKind = Literal["sim", "netft", "ur-tcp"]
#: ``[x, y, z, rx, ry, rz]``: m and rad in the spec (mm and rad in the file).
Pose6 = tuple[float, float, float, float, float, float]

#: The environment variable the service reads the cell file's path from.
CELL_CONFIG_ENV = "POLISHCELL_CELL_CONFIG"
CELLS_DIR = Path(str(resources.files("app").joinpath("cells")))
#: The cell used when none is configured.
DEFAULT_CELL = "sim"

ROBOT_KINDS: tuple[RobotKind, ...] = ("sim", "ur")
SENSOR_KINDS: tuple[SensorKind, ...] = ("sim", "netft", "ur-tcp")
#: A TCP or sensor offset farther than this from the flange is a unit slip, not a tool.
MAX_TOOL_OFFSET_MM = 1000.0
#: Heavier than any UR's rated payload by a wide margin: grams typed as kilograms.
MAX_PAYLOAD_KG = 50.0
#: The issue's bound on jogging, and :class:`SafetyLimits`'s.
MAX_JOG_SPEED_MM_PER_S = 250.0
MAX_SIM_RATE_HZ = 10_000.0
MAX_UR_RATE_HZ = 500.0
#: A real UR's servo lag, s, when its cell file gives none (``[robot] servo_lag_s``): the
#: first-order time constant of the arm's tracking behind its servoL delay that the sequencer
#: pre-compensates corner cutting for. An assumption (the same as the simulated arm's), not a
#: measurement: measure the arm's and set it.
DEFAULT_UR_SERVO_LAG_S = 0.010
#: Longest servo lag a cell file may give, s (the simulator's own bound).
MAX_SERVO_LAG_S = 1.0
_ZERO_POSE: Pose6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: SimRobot's resting pose (tool pointing down), mm and rad.
_SIM_INITIAL_POSE_MM_RAD: Pose6 = (400.0, -100.0, 300.0, 0.0, math.pi, 0.0)

#: Unit text shown in range messages, by key suffix (longest suffix first wins).
_UNITS: tuple[tuple[str, str], ...] = (
    ("_mm_per_s2", " mm/s²"),
    ("_mm_per_s", " mm/s"),
    ("_rad_per_s", " rad/s"),
    ("_n_s_per_m", " N·s/m"),
    ("_n_per_m", " N/m"),
    ("_mm_rad", ""),
    ("_mm", " mm"),
    ("_hz", " Hz"),
    ("_nm", " N·m"),
    ("_kg", " kg"),
    ("_n", " N"),
    ("_s", " s"),
)


class CellConfigError(ValueError):
    """A cell file that cannot be used.

    Attributes
    ----------
    errors : list of str
        One message per problem, each starting with the dotted TOML key.
    source : str
        The file (or ``<text>``).
    """

    def __init__(self, errors: Sequence[str], source: str) -> None:
        self.errors = list(errors)
        self.source = source
        super().__init__(f"{source}: " + "; ".join(self.errors))


# --------------------------------------------------------------------------------------------
# The spec
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimSensorSpec:
    """The simulated sensor's imperfections.

    Attributes
    ----------
    noise_n, torque_noise_nm : float
        Standard deviation of white noise on each force (N) and torque (N·m) axis.
    bias_n : float
        Offset on the sensor's z force left after gravity compensation, N: the sensor's true
        bias is ``payload.force_bias_n + [0, 0, bias_n]``.
    quantisation_n : float
        Force resolution, N (0: none); torques are not quantised.
    rate_hz : float or None
        Output rate; None: one sample per control cycle.
    true_mass_kg : float or None
        The mass the simulated sensor really carries; None: ``payload.mass_kg``. Another
        value is a mis-calibrated payload: compensation then leaves ``(true − payload) · g``
        along gravity (the offline model's ``tool_mass_kg`` against ``compensation_mass_kg``).
    """

    noise_n: float = 0.5
    torque_noise_nm: float = 0.005
    bias_n: float = 0.0
    quantisation_n: float = 0.0
    rate_hz: float | None = None
    true_mass_kg: float | None = None


@dataclass(frozen=True)
class SimSpec:
    """The simulated cell around the simulated arm (``[sim]``), SI.

    Attributes
    ----------
    ke_n_per_m, de_n_s_per_m : float
        Surface stiffness and damping.
    delay_s, lag_s : float
        The servo's transport delay and first-order lag.
    ideal_robot : bool
        Actual pose = commanded pose.
    initial_pose : Pose6
        Where the arm rests at start, m and rad.
    """

    ke_n_per_m: float = 5000.0
    de_n_s_per_m: float = 0.0
    delay_s: float = UR_SERVO_DELAY_S
    lag_s: float = UR_SERVO_LAG_S
    ideal_robot: bool = False
    initial_pose: Pose6 = (0.4, -0.1, 0.3, 0.0, math.pi, 0.0)


@dataclass(frozen=True)
class RobotSpec:
    """The arm: its kind and the driver's configuration (SI).

    ``servo_lag_s`` is the arm's first-order servo lag, s, that a job's sequencer
    pre-compensates: a simulated arm's own (``[sim] lag_s``, 0 for an ideal one), a UR's from
    ``[robot] servo_lag_s`` (default :data:`DEFAULT_UR_SERVO_LAG_S`).
    """

    kind: RobotKind
    config: SimRobotConfig | UrConfig
    servo_lag_s: float = 0.0

    @property
    def rate_hz(self) -> float:
        """The control rate the arm expects, Hz."""
        if isinstance(self.config, UrConfig):
            return self.config.effective_rate_hz
        return float(self.config.rate_hz)


@dataclass(frozen=True)
class SensorSpec:
    """The force sensor: its kind and, for ``netft`` and ``sim``, its configuration."""

    kind: SensorKind
    netft: NetFtConfig | None = None
    sim: SimSensorSpec | None = None


@dataclass(frozen=True, eq=False)
class CellSpec:
    """One cell, checked and in SI.

    Attributes
    ----------
    name, description : str
    robot : RobotSpec
    sensor : SensorSpec
    tcp : Pose6
        The tool centre point in the flange frame, m and rad (what the robot's TCP setting is).
    sensor_to_tool : Pose6
        The tool frame (the TCP) in the sensor frame, m and rad.
    payload : Payload
        What the sensor carries, in the sensor frame.
    limits : SafetyLimits
    sim : SimSpec or None
        The simulated cell; set exactly when ``robot.kind`` is ``sim``.
    source : str
        The file it was read from, or ``<text>``.
    """

    name: str
    robot: RobotSpec
    sensor: SensorSpec
    tcp: Pose6 = _ZERO_POSE
    sensor_to_tool: Pose6 = _ZERO_POSE
    payload: Payload = field(default_factory=Payload)
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    sim: SimSpec | None = None
    description: str = ""
    source: str = "<text>"

    def R_base_sensor(self, pose_base_tcp: npt.ArrayLike) -> FloatArray:
        """The sensor's orientation for a TCP pose (m, rad), shape (..., 3, 3)."""
        return R_base_sensor_from_pose_base_tcp(pose_base_tcp, self.sensor_to_tool)

    @property
    def sensor_rate_hz(self) -> float | None:
        """The rate the cell's sensor should deliver samples at, Hz: a ``sim`` sensor's
        ``rate_hz`` (unset: one per control cycle), a ``netft``'s ``expected_rate_hz`` (unset:
        None, the worker then expects one sample per control cycle), the robot's rate for
        ``ur-tcp`` (a reading per cycle). The worker's rate rule compares against it."""
        if self.sensor.kind == "netft":
            return None if self.sensor.netft is None else self.sensor.netft.expected_rate_hz
        if self.sensor.sim is not None and self.sensor.sim.rate_hz is not None:
            return float(self.sensor.sim.rate_hz)
        return self.robot.rate_hz

    def warnings(self) -> list[str]:
        """Valid but doubtful settings, each starting with the dotted key."""
        out: list[str] = []
        if isinstance(self.robot.config, UrConfig):
            out += [f"robot.{m}" for m in self.robot.config.warnings()]
        rate = self.sensor.netft.expected_rate_hz if self.sensor.netft else None
        if self.sensor.sim is not None:
            rate = self.sensor.sim.rate_hz
        if rate is not None and rate < self.robot.rate_hz:
            out.append(
                f"sensor.{'expected_' if self.sensor.netft else ''}rate_hz: {rate:g} Hz is "
                f"below the robot's {self.robot.rate_hz:g} Hz; the loop sees repeated samples"
            )
        return out

    def sim_true_payload(self) -> Payload:
        """What the simulated sensor really carries: :attr:`payload` with the sim sensor's
        ``true_mass_kg`` and its ``bias_n`` added to the force bias's z."""
        sensor = self.sensor.sim or SimSensorSpec()
        p = self.payload
        mass = p.mass_kg if sensor.true_mass_kg is None else sensor.true_mass_kg
        return Payload(
            mass_kg=mass,
            com_sensor_m=p.com_sensor_m,
            force_bias_n=p.force_bias_n + np.array([0.0, 0.0, sensor.bias_n]),
            torque_bias_nm=p.torque_bias_nm,
        )

    def sim_device_config(self, *, realtime: bool = True, seed: int = 0) -> SimCellConfig:
        """The simulated cell as devices (:class:`drivers.sim.devices.SimCellConfig`): the
        arm from ``[robot]`` and ``[sim]`` (``realtime``: its ``wait_cycle`` paces the loop),
        the surface, and a wrist sensor on ``sensor_to_tool`` carrying
        :meth:`sim_true_payload`, with the sim sensor's noise, quantisation and rate."""
        sim = self.sim or SimSpec()
        sensor = self.sensor.sim or SimSensorSpec()
        robot = self.robot.config
        if not isinstance(robot, SimRobotConfig):
            raise ValueError(f"sim_device_config: robot.kind is {self.robot.kind!r}, not 'sim'")
        return SimCellConfig(
            robot=replace(robot, realtime=realtime),
            ke_n_per_m=sim.ke_n_per_m,
            de_n_s_per_m=sim.de_n_s_per_m,
            sensor=WristSensorConfig(
                payload=self.sim_true_payload(),
                sensor_to_tool=self.sensor_to_tool,
                noise_n=sensor.noise_n,
                torque_noise_nm=sensor.torque_noise_nm,
                quantisation_n=sensor.quantisation_n,
                rate_hz=sensor.rate_hz,
            ),
            initial_pose=sim.initial_pose,
            seed=seed,
        )


# --------------------------------------------------------------------------------------------
# Where the file is
# --------------------------------------------------------------------------------------------


def builtin_cells() -> dict[str, Path]:
    """The example cells shipped with the package: name → TOML file."""
    if not CELLS_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(CELLS_DIR.glob("*.toml"))}


def default_cell_config_path() -> Path:
    """``$POLISHCELL_CELL_CONFIG`` if set (and not empty), else the built-in ``sim`` cell."""
    configured = os.environ.get(CELL_CONFIG_ENV, "").strip()
    if configured:
        return Path(configured).expanduser()
    return CELLS_DIR / f"{DEFAULT_CELL}.toml"


def resolve_cell_config(name_or_path: str | os.PathLike[str] | None) -> Path:
    """A path as given, a built-in cell's name (``sim``, ``ur10e``), or None for the default."""
    if name_or_path is None:
        return default_cell_config_path()
    text = os.fspath(name_or_path)
    builtins = builtin_cells()
    if text in builtins and not Path(text).exists():
        return builtins[text]
    return Path(text)


# --------------------------------------------------------------------------------------------
# Reading tables, collecting errors
# --------------------------------------------------------------------------------------------


class _Missing:
    pass


_MISSING = _Missing()


def _show(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return str(value)


def _unit(key: str) -> str:
    for suffix, text in _UNITS:
        if key.endswith(suffix):
            return text
    return ""


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _range_error(
    value: float,
    unit: str,
    lo: float | None,
    hi: float | None,
    lo_open: bool,
) -> str | None:
    """Why ``value`` is out of range, in the file's unit, or None."""
    below = lo is not None and (value <= lo if lo_open else value < lo)
    above = hi is not None and value > hi
    if not (below or above):
        return None
    if lo is not None and hi is not None:
        if lo == 0 and lo_open:
            text = f"positive and at most {hi:g}{unit}"
        elif lo_open:
            text = f"above {lo:g}{unit} and at most {hi:g}{unit}"
        else:
            text = f"{lo:g}–{hi:g}{unit}"
    elif lo is not None:
        if lo == 0:
            text = "positive" if lo_open else "zero or positive"
        else:
            text = f"above {lo:g}{unit}" if lo_open else f"at least {lo:g}{unit}"
    else:
        text = f"at most {hi:g}{unit}"
    return f"must be {text}, got {value:g}"


class _Table:
    """One TOML table read key by key; errors go to a shared list; :meth:`done` reports the
    keys nobody read."""

    def __init__(self, data: dict[str, Any], prefix: str, errors: list[str]) -> None:
        self.data = data
        self.prefix = prefix
        self.errors = errors
        self.known: list[str] = []
        self.failed = False

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def error(self, k: str, reason: str) -> None:
        self.failed = True
        self.errors.append(f"{self.key(k)}: {reason}")

    def take(self, k: str) -> object:
        if k not in self.known:
            self.known.append(k)
        return self.data.get(k, _MISSING)

    def number(
        self,
        k: str,
        default: float | None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        scale: float = 1.0,
        required: bool = False,
    ) -> float | None:
        """The value in SI (file value × ``scale``), or ``default`` (already SI)."""
        v = self.take(k)
        if v is _MISSING:
            if required:
                self.error(k, "required")
            return default
        if not _is_number(v):
            self.error(k, f"must be a number, got {_show(v)}")
            return default
        x = float(cast(float, v))
        if not math.isfinite(x):
            self.error(k, f"must be finite, got {_show(v)}")
            return default
        reason = _range_error(x, _unit(k), lo, hi, lo_open)
        if reason is not None:
            self.error(k, reason)
            return default
        return x * scale

    def real(self, k: str, default: float, **kw: Any) -> float:
        x = self.number(k, default, **kw)
        return default if x is None else x

    def integer(self, k: str, default: int, *, lo: int, hi: int | None = None) -> int:
        v = self.take(k)
        if v is _MISSING:
            return default
        if isinstance(v, bool) or not isinstance(v, int):
            self.error(k, f"must be a whole number, got {_show(v)}")
            return default
        reason = _range_error(float(v), "", lo, hi, False)
        if reason is not None:
            self.error(k, reason)
            return default
        return v

    def string(
        self, k: str, default: str | None, choices: Sequence[str] | None = None
    ) -> str | None:
        v = self.take(k)
        if v is _MISSING:
            if default is None:
                self.error(k, "required")
            return default
        if not isinstance(v, str):
            self.error(k, f"must be a string, got {_show(v)}")
            return default
        if choices is not None and v not in choices:
            self.error(k, f"must be one of {', '.join(repr(c) for c in choices)}, got {v!r}")
            return default
        return v

    def host(self, k: str) -> str:
        v = self.string(k, None)
        if v is not None and (not v.strip() or any(c.isspace() for c in v)):
            self.error(k, f"must be a host name or address without spaces, got {v!r}")
            return "-"
        return v or "-"

    def boolean(self, k: str, default: bool) -> bool:
        v = self.take(k)
        if v is _MISSING:
            return default
        if not isinstance(v, bool):
            self.error(k, f"must be true or false, got {_show(v)}")
            return default
        return v

    def vector(
        self,
        k: str,
        default: tuple[float, ...],
        length: int,
        *,
        position_limit: float | None = None,
        scale_position: float = 1.0,
    ) -> tuple[float, ...]:
        """An array of ``length`` finite numbers; the first three (a position) are scaled by
        ``scale_position`` and bounded by ``position_limit`` (file units) in magnitude."""
        v = self.take(k)
        if v is _MISSING:
            return default
        if not isinstance(v, list) or len(v) != length:
            self.error(k, f"must be an array of {length} numbers, got {_show(v)}")
            return default
        if not all(_is_number(x) and math.isfinite(float(x)) for x in v):
            self.error(k, f"must hold {length} finite numbers, got {_show(v)}")
            return default
        values = [float(x) for x in v]
        if position_limit is not None:
            worst = max(abs(x) for x in values[:3])
            if worst > position_limit:
                self.error(
                    k,
                    f"position must be within ±{position_limit:g}{_unit(k) or ' mm'} "
                    f"(millimetres, not metres?), got {_show(v)}",
                )
                return default
        n = min(3, length)
        return tuple([x * scale_position for x in values[:n]] + values[n:])

    def table(self, k: str) -> _Table | None:
        """The sub-table ``k``, or None when absent (or not a table: then an error)."""
        v = self.take(k)
        if v is _MISSING:
            return None
        if not isinstance(v, dict):
            self.error(k, f"must be a table, got {_show(v)}")
            return None
        return _Table(v, self.key(k), self.errors)

    def done(self, context: str = "") -> None:
        for k in self.data:
            if k not in self.known:
                expected = ", ".join(self.known)
                self.error(k, f"unknown key{context} (expected one of: {expected})")


def _pose6(values: tuple[float, ...]) -> Pose6:
    a, b, c, d, e, f = values
    return (a, b, c, d, e, f)


def _vec3(values: tuple[float, ...]) -> tuple[float, float, float]:
    a, b, c = values
    return (a, b, c)


def _mm_key(field_name: str) -> str:
    """The file's key for an SI field: a metre token ``m`` becomes ``mm``."""
    return "_".join("mm" if token == "m" else token for token in field_name.split("_"))


def _backstop(messages: list[str], prefix: str, keys: dict[str, str], errors: list[str]) -> None:
    """A driver's own ``validate()`` messages as file errors: what the file checks missed
    (cross-field rules, checks added to the driver later). Field names become file keys."""
    for message in messages:
        head, sep, rest = message.partition(": ")
        names = [name.strip() for name in head.split(",")]
        if sep and all(name in keys for name in names):
            errors.append(", ".join(f"{prefix}.{keys[name]}" for name in names) + f": {rest}")
        else:
            errors.append(f"{prefix}: {message}")


# --------------------------------------------------------------------------------------------
# The tables
# --------------------------------------------------------------------------------------------


def _robot(t: _Table, sim: SimSpec) -> RobotSpec | None:
    kind = t.string("kind", None, ROBOT_KINDS)
    if kind is None:
        return None
    if kind == "sim":
        rate = t.real("rate_hz", 500.0, lo=0.0, lo_open=True, hi=MAX_SIM_RATE_HZ)
        t.done(" for kind = 'sim'")
        config = SimRobotConfig(
            rate_hz=rate, delay_s=sim.delay_s, lag_s=sim.lag_s, ideal=sim.ideal_robot
        )
        if not t.failed:
            keys = {"rate_hz": "rate_hz"}
            _backstop(
                [m for m in config.validate() if m.startswith("rate_hz")], "robot", keys, t.errors
            )
        return RobotSpec("sim", config, 0.0 if sim.ideal_robot else sim.lag_s)
    d = UrConfig(host="-")
    ur = UrConfig(
        host=t.host("host"),
        model=cast(Any, t.string("model", d.model, ("cb3", "e-series"))),
        rate_hz=t.number("rate_hz", None, lo=0.0, lo_open=True, hi=MAX_UR_RATE_HZ),
        lookahead_time_s=t.real(
            "lookahead_time_s", d.lookahead_time_s, lo=LOOKAHEAD_RANGE_S[0], hi=LOOKAHEAD_RANGE_S[1]
        ),
        gain=t.real("gain", d.gain, lo=GAIN_RANGE[0], hi=GAIN_RANGE[1]),
        servo_speed_m_per_s=t.real(
            "servo_speed_mm_per_s", d.servo_speed_m_per_s, lo=0.0, scale=1 / MM_PER_M
        ),
        servo_acceleration_m_per_s2=t.real(
            "servo_acceleration_mm_per_s2",
            d.servo_acceleration_m_per_s2,
            lo=0.0,
            scale=1 / MM_PER_M,
        ),
        watchdog_min_hz=t.real("watchdog_min_hz", d.watchdog_min_hz, lo=0.0, lo_open=True),
        stop_deceleration_m_per_s2=t.real(
            "stop_deceleration_mm_per_s2",
            d.stop_deceleration_m_per_s2,
            lo=0.0,
            lo_open=True,
            scale=1 / MM_PER_M,
        ),
    )
    lag = t.real("servo_lag_s", DEFAULT_UR_SERVO_LAG_S, lo=0.0, hi=MAX_SERVO_LAG_S)
    t.done(" for kind = 'ur'")
    if not t.failed:
        keys = {f.name: _mm_key(f.name) for f in fields(UrConfig)}
        _backstop(ur.validate(), "robot", keys, t.errors)
    return RobotSpec("ur", ur, lag)


def _sensor(t: _Table, robot: RobotSpec | None) -> SensorSpec | None:
    kind = t.string("kind", None, SENSOR_KINDS)
    if kind is None:
        return None
    if kind == "sim":
        d = SimSensorSpec()
        spec = SimSensorSpec(
            noise_n=t.real("noise_n", d.noise_n, lo=0.0),
            torque_noise_nm=t.real("torque_noise_nm", d.torque_noise_nm, lo=0.0),
            bias_n=t.real("bias_n", d.bias_n),
            quantisation_n=t.real("quantisation_n", d.quantisation_n, lo=0.0),
            rate_hz=t.number("rate_hz", None, lo=0.0, lo_open=True, hi=MAX_SIM_RATE_HZ),
            true_mass_kg=t.number("true_mass_kg", None, lo=0.0, hi=MAX_PAYLOAD_KG),
        )
        t.done(" for kind = 'sim'")
        if robot is not None and robot.kind != "sim":
            # A real arm force-controlled on made-up readings would press on regardless.
            t.error("kind", f"'sim' needs robot.kind = 'sim' (this cell's arm is {robot.kind!r})")
        return SensorSpec("sim", sim=spec)
    if kind == "ur-tcp":
        t.done(" for kind = 'ur-tcp'")
        if robot is not None:
            if not isinstance(robot.config, UrConfig):
                t.error("kind", f"'ur-tcp' needs robot.kind = 'ur' (got {robot.kind!r})")
            elif robot.config.model != "e-series":
                t.error(
                    "kind",
                    "'ur-tcp' needs robot.model = 'e-series': a CB3 estimates its TCP force "
                    "from joint currents, tens of newtons off",
                )
        return SensorSpec("ur-tcp")
    nd = NetFtConfig(host="-")
    netft = NetFtConfig(
        host=t.host("host"),
        port=t.integer("port", RDT_PORT, lo=1, hi=65535),
        counts_per_force=t.real("counts_per_force", nd.counts_per_force, lo=0.0, lo_open=True),
        counts_per_torque=t.real("counts_per_torque", nd.counts_per_torque, lo=0.0, lo_open=True),
        expected_rate_hz=t.number("expected_rate_hz", None, lo=0.0, lo_open=True),
        stale_after_s=t.real("stale_after_s", nd.stale_after_s, lo=0.0, lo_open=True),
        first_sample_timeout_s=t.real(
            "first_sample_timeout_s", nd.first_sample_timeout_s, lo=0.0, lo_open=True
        ),
        max_gap_burst=t.integer("max_gap_burst", nd.max_gap_burst, lo=0),
        gap_window_s=t.real("gap_window_s", nd.gap_window_s, lo=0.0, lo_open=True),
        recv_buffer_bytes=t.integer("recv_buffer_bytes", nd.recv_buffer_bytes, lo=4096),
    )
    t.done(" for kind = 'netft'")
    if not t.failed:
        _backstop(
            netft.validate(), "sensor", {f.name: f.name for f in fields(NetFtConfig)}, t.errors
        )
    return SensorSpec("netft", netft=netft)


def _payload(t: _Table | None) -> Payload:
    if t is None:
        return Payload()
    mass = t.real("mass_kg", 0.0, lo=0.0, hi=MAX_PAYLOAD_KG)
    com = t.vector(
        "com_mm", (0.0, 0.0, 0.0), 3, position_limit=MAX_TOOL_OFFSET_MM, scale_position=1 / MM_PER_M
    )
    force_bias = t.vector("force_bias_n", (0.0, 0.0, 0.0), 3)
    torque_bias = t.vector("torque_bias_nm", (0.0, 0.0, 0.0), 3)
    t.done()
    return Payload(
        mass_kg=mass,
        com_sensor_m=np.array(com),
        force_bias_n=np.array(force_bias),
        torque_bias_nm=np.array(torque_bias),
    )


#: ``[limits]`` key → :class:`SafetyLimits` field; every field has one (a test holds it so).
LIMIT_KEYS: dict[str, str] = {_mm_key(f.name): f.name for f in fields(SafetyLimits)}


#: Range checks of ``[limits]`` keys beyond the generic ones (a float: positive; a whole
#: number: at least 1), in the file's units.
_LIMIT_RANGES: dict[str, dict[str, Any]] = {
    "overrun_factor": {"lo": 1.0, "lo_open": True},
    "jog_max_speed_mm_per_s": {"lo": 0.0, "lo_open": True, "hi": MAX_JOG_SPEED_MM_PER_S},
    "min_sensor_rate_fraction": {"lo": 0.0, "lo_open": True, "hi": 1.0},
    "fault_retract_speed_mm_per_s": {"lo": 0.0, "lo_open": True, "hi": 50.0},
}


def _limits(t: _Table | None) -> SafetyLimits:
    """``[limits]``, one key per :class:`SafetyLimits` field, read from the dataclass itself
    so that a limit added there is configurable (and checked) here at once."""
    d = SafetyLimits()
    if t is None:
        return d
    values: dict[str, Any] = {}
    box_mm: dict[str, tuple[float, ...]] = {}
    for key, name in LIMIT_KEYS.items():
        default = getattr(d, name)
        scale = 1.0 / MM_PER_M if key != name else 1.0
        if isinstance(default, tuple):
            # Read in the file's unit, so the box's messages speak it; converted below.
            mm = t.vector(key, tuple(x / scale for x in default), len(default))
            box_mm[key] = mm
            values[name] = tuple(x * scale for x in mm)
        elif isinstance(default, int) and not isinstance(default, bool):
            values[name] = t.integer(key, default, lo=2 if key == "frozen_sensor_samples" else 1)
        else:
            checks = _LIMIT_RANGES.get(key, {"lo": 0.0, "lo_open": True})
            values[name] = t.real(key, float(default), scale=scale, **checks)
    t.done()
    lo_mm, hi_mm = box_mm.get("workspace_min_mm"), box_mm.get("workspace_max_mm")
    if lo_mm is not None and hi_mm is not None:
        bad_axes = [axis for axis, a, b in zip("xyz", lo_mm, hi_mm, strict=True) if not a < b]
        if bad_axes:
            t.error(
                "workspace_min_mm",
                f"must be below workspace_max_mm on every axis (not on {', '.join(bad_axes)}: "
                f"{_show(list(lo_mm))} and {_show(list(hi_mm))})",
            )
            values["workspace_min_m"], values["workspace_max_m"] = (
                d.workspace_min_m,
                d.workspace_max_m,
            )
    limits = SafetyLimits(**values)
    if not t.failed:
        keys = {name: key for key, name in LIMIT_KEYS.items()}
        _backstop(limits.validate(), "limits", keys, t.errors)
    return limits


def _sim(t: _Table | None) -> SimSpec:
    d = SimSpec()
    if t is None:
        return d
    initial_mm = t.vector("initial_pose_mm_rad", _SIM_INITIAL_POSE_MM_RAD, 6)
    spec = SimSpec(
        ke_n_per_m=t.real("ke_n_per_m", d.ke_n_per_m, lo=0.0, lo_open=True),
        de_n_s_per_m=t.real("de_n_s_per_m", d.de_n_s_per_m, lo=0.0),
        delay_s=t.real("delay_s", d.delay_s, lo=0.0, hi=1.0),
        lag_s=t.real("lag_s", d.lag_s, lo=0.0, hi=1.0),
        ideal_robot=t.boolean("ideal_robot", d.ideal_robot),
        initial_pose=_pose6(tuple([x / MM_PER_M for x in initial_mm[:3]] + list(initial_mm[3:]))),
    )
    t.done()
    return spec


def _parse(data: dict[str, Any], source: str, default_name: str) -> CellSpec:
    errors: list[str] = []
    top = _Table(data, "", errors)
    name = top.string("name", default_name) or default_name
    if not name.strip():
        top.error("name", "must not be empty")
    description = top.string("description", "") or ""
    tcp = top.vector(
        "tcp_mm_rad", _ZERO_POSE, 6, position_limit=MAX_TOOL_OFFSET_MM, scale_position=1 / MM_PER_M
    )
    sensor_to_tool = top.vector(
        "sensor_to_tool_mm_rad",
        _ZERO_POSE,
        6,
        position_limit=MAX_TOOL_OFFSET_MM,
        scale_position=1 / MM_PER_M,
    )
    robot_table = top.table("robot")
    sensor_table = top.table("sensor")
    payload_table = top.table("payload")
    limits_table = top.table("limits")
    sim_table = top.table("sim")
    top.done()

    # [sim] first, the simulated arm's servo lives there; its errors are listed after the
    # robot's and the sensor's, in the order a file is usually written.
    sim_errors: list[str] = []
    sim = _sim(None if sim_table is None else _Table(sim_table.data, "sim", sim_errors))
    robot = None
    if robot_table is None:
        if "robot" not in data:
            errors.append("robot: required (a table with kind = 'sim' or 'ur')")
    else:
        robot = _robot(robot_table, sim)
    if sim_table is not None and robot is not None and robot.kind != "sim":
        errors.append(f"sim: only for robot.kind = 'sim' (this cell's arm is {robot.kind!r})")
    sensor = None
    if sensor_table is None:
        if "sensor" not in data:
            errors.append("sensor: required (a table with kind = 'sim', 'netft' or 'ur-tcp')")
    else:
        sensor = _sensor(sensor_table, robot)
    payload = _payload(payload_table)
    if sensor is not None and sensor.kind == "ur-tcp":
        # UR's TCP wrench has the controller's payload setting taken off already.
        if payload.mass_kg > 0:
            errors.append(
                "payload.mass_kg: must be 0 with sensor.kind = 'ur-tcp': the controller "
                "compensates the payload set on the pendant, and would be compensated twice"
            )
        for key, bias in (
            ("force_bias_n", payload.force_bias_n),
            ("torque_bias_nm", payload.torque_bias_nm),
        ):
            if np.any(bias):
                errors.append(
                    f"payload.{key}: must be 0 with sensor.kind = 'ur-tcp': its wrench is in the "
                    "base frame, and the worker takes nothing off it (ZeroSensor tares it)"
                )
    limits = _limits(limits_table)
    errors += sim_errors
    if robot is not None and robot.kind == "sim":
        # The servo's own cross-field checks (delay against the cycle, say).
        servo_keys = {"delay_s": "delay_s", "lag_s": "lag_s", "ideal": "ideal_robot"}
        assert isinstance(robot.config, SimRobotConfig)
        if not any(e.startswith(("sim.", "robot.")) for e in errors):
            _backstop(
                [m for m in robot.config.servo.validate() if not m.startswith("sample_time_s")],
                "sim",
                servo_keys,
                errors,
            )
    if errors or robot is None or sensor is None:
        raise CellConfigError(errors, source)
    return CellSpec(
        name=name,
        description=description,
        robot=robot,
        sensor=sensor,
        tcp=_pose6(tcp),
        sensor_to_tool=_pose6(sensor_to_tool),
        payload=payload,
        limits=limits,
        sim=sim if robot.kind == "sim" else None,
        source=source,
    )


def load_cell_config(
    path: str | os.PathLike[str] | None = None, *, text: str | None = None
) -> CellSpec:
    """Read and check a cell file (or TOML ``text``); the default cell when given neither.

    ``path`` may also be the name of a built-in cell (:func:`resolve_cell_config`).

    Raises
    ------
    CellConfigError
        The file cannot be read, is not TOML, or has bad, missing or unknown keys: every
        problem found, each naming its dotted key.
    """
    if path is not None and text is not None:
        raise TypeError("load_cell_config: give a path or text, not both")
    if text is not None:
        source, default_name = "<text>", "cell"
    else:
        file = resolve_cell_config(path)
        source, default_name = str(file), file.stem
        try:
            text = file.read_text("utf-8")
        except FileNotFoundError:
            raise CellConfigError(["no such file"], source) from None
        except (OSError, UnicodeDecodeError) as e:
            reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            raise CellConfigError([f"cannot read: {reason}"], source) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CellConfigError([f"not valid TOML: {e}"], source) from None
    return _parse(data, source, default_name)


def cell_from_table(data: dict[str, Any], source: str, default_name: str = "cell") -> CellSpec:
    """A cell file's TOML already read: a table embedded in another file (a scenario's
    ``[cell]``). Checked as :func:`load_cell_config` checks a file (``CellConfigError``)."""
    return _parse(data, source, default_name)


# --------------------------------------------------------------------------------------------
# Devices
# --------------------------------------------------------------------------------------------


def build_devices(
    spec: CellSpec,
    *,
    realtime: bool = True,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    seed: int = 0,
) -> tuple[Robot, ForceSensor]:
    """The cell's arm and sensor as driver objects, not connected.

    A ``sim`` arm with a ``sim`` sensor is one :class:`drivers.sim.devices.SimCell` (the
    robot) and its ``sensor``, configured by :meth:`CellSpec.sim_device_config`: the sensor
    reads the full wrench in its frame (contact, the true payload's weight and bias at the
    arm's orientation, noise), which the worker's hook compensates
    (:func:`app.worker.contact.contact_force_for`). A ``sim`` arm with a real sensor is a bare
    :class:`~drivers.sim.robot.SimRobot`.

    ``realtime`` (simulated arm only): its ``wait_cycle`` sleeps to the end of the period, so
    it paces the loop (``paces_itself``); False for virtual time. ``clock`` and ``sleep`` are
    the simulated cell's time (a :class:`app.worker.loop.VirtualClock`'s in tests); ``seed``
    seeds its noise. A UR ignores all four.
    """
    robot: Robot
    config = spec.robot.config
    if isinstance(config, UrConfig):
        robot = UrRobot(config)
    elif spec.sensor.kind == "sim":
        cell = SimCell(spec.sim_device_config(realtime=realtime, seed=seed), clock, sleep)
        return cell, cell.sensor
    else:
        initial = (spec.sim or SimSpec()).initial_pose
        robot = SimRobot(replace(config, realtime=realtime), initial, clock, sleep)
    sensor: ForceSensor
    if spec.sensor.kind == "netft":
        assert spec.sensor.netft is not None
        sensor = NetFtSensor(spec.sensor.netft)
    else:
        assert isinstance(robot, UrRobot) and spec.sensor.kind == "ur-tcp"
        sensor = UrTcpForceSensor(robot)
    return robot, sensor
