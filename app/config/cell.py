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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt

from app.config.toml_table import CELL_WORDING, TomlTable
from app.worker.limits import SafetyLimits
from core.gravity import Payload, R_base_sensor_from_pose_base_tcp
from core.poses import MM_PER_M
from core.validation import Issue, issue_fields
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


class CellConfigError(ValueError):
    """A cell file that cannot be used.

    Attributes
    ----------
    errors : list of Issue
        One per problem: its ``fields`` the dotted TOML keys (none for a file that cannot be
        read at all), as text starting with them.
    source : str
        The file (or ``<text>``).
    """

    def __init__(self, errors: Sequence[Issue], source: str) -> None:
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
# Reading tables, collecting errors (app.config.toml_table)
# --------------------------------------------------------------------------------------------


def _reader(data: dict[str, Any], prefix: str, errors: list[Issue]) -> TomlTable:
    """A cell file's table: every problem collected, in the cell file's wording."""
    return TomlTable(data, prefix, wording=CELL_WORDING, errors=errors)


def _pose6(values: tuple[float, ...]) -> Pose6:
    a, b, c, d, e, f = values
    return (a, b, c, d, e, f)


def _vec3(values: tuple[float, ...]) -> tuple[float, float, float]:
    a, b, c = values
    return (a, b, c)


def _mm_key(field_name: str) -> str:
    """The file's key for an SI field: a metre token ``m`` becomes ``mm``."""
    return "_".join("mm" if token == "m" else token for token in field_name.split("_"))


def _backstop(messages: Sequence[str], t: TomlTable, keys: Mapping[str, str]) -> None:
    """A driver's own ``validate()`` issues as problems of table ``t``: what the file checks
    missed (cross-field rules, checks added to the driver later). Field names become file keys
    (``keys``); an issue on a field the file has no key for is the table's. The driver's value
    is in SI, not the file's unit: not carried over."""
    for message in messages:
        shown = message.renamed(keys) if isinstance(message, Issue) else None
        if shown is None:
            t.error((), str(message))
        else:
            t.error(shown.fields, shown.reason)


# --------------------------------------------------------------------------------------------
# The tables
# --------------------------------------------------------------------------------------------


def _robot(t: TomlTable, sim: SimSpec) -> RobotSpec | None:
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
            own = [m for m in config.validate() if "rate_hz" in issue_fields(m)]
            _backstop(own, t, {"rate_hz": "rate_hz"})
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
        _backstop(ur.validate(), t, keys)
    return RobotSpec("ur", ur, lag)


def _sensor(t: TomlTable, robot: RobotSpec | None) -> SensorSpec | None:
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
        _backstop(netft.validate(), t, {f.name: f.name for f in fields(NetFtConfig)})
    return SensorSpec("netft", netft=netft)


def _payload(t: TomlTable | None) -> Payload:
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


def _limits(t: TomlTable | None) -> SafetyLimits:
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
                f"{CELL_WORDING.show(list(lo_mm))} and {CELL_WORDING.show(list(hi_mm))})",
            )
            values["workspace_min_m"], values["workspace_max_m"] = (
                d.workspace_min_m,
                d.workspace_max_m,
            )
    limits = SafetyLimits(**values)
    if not t.failed:
        keys = {name: key for key, name in LIMIT_KEYS.items()}
        _backstop(limits.validate(), t, keys)
    return limits


def _sim(t: TomlTable | None) -> SimSpec:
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
    errors: list[Issue] = []
    top = _reader(data, "", errors)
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
    sim_errors: list[Issue] = []
    sim = _sim(None if sim_table is None else _reader(sim_table.data, "sim", sim_errors))
    robot = None
    if robot_table is None:
        if "robot" not in data:
            errors.append(Issue("robot", "required (a table with kind = 'sim' or 'ur')"))
    else:
        robot = _robot(robot_table, sim)
    if sim_table is not None and robot is not None and robot.kind != "sim":
        errors.append(
            Issue("sim", f"only for robot.kind = 'sim' (this cell's arm is {robot.kind!r})")
        )
    sensor = None
    if sensor_table is None:
        if "sensor" not in data:
            errors.append(
                Issue("sensor", "required (a table with kind = 'sim', 'netft' or 'ur-tcp')")
            )
    else:
        sensor = _sensor(sensor_table, robot)
    payload = _payload(payload_table)
    if sensor is not None and sensor.kind == "ur-tcp":
        # UR's TCP wrench has the controller's payload setting taken off already.
        if payload.mass_kg > 0:
            errors.append(
                Issue(
                    "payload.mass_kg",
                    "must be 0 with sensor.kind = 'ur-tcp': the controller compensates the "
                    "payload set on the pendant, and would be compensated twice",
                    payload.mass_kg,
                )
            )
        for key, bias in (
            ("force_bias_n", payload.force_bias_n),
            ("torque_bias_nm", payload.torque_bias_nm),
        ):
            if np.any(bias):
                errors.append(
                    Issue(
                        f"payload.{key}",
                        "must be 0 with sensor.kind = 'ur-tcp': its wrench is in the base "
                        "frame, and the worker takes nothing off it (ZeroSensor tares it)",
                    )
                )
    limits = _limits(limits_table)
    errors += sim_errors
    if robot is not None and robot.kind == "sim":
        # The servo's own cross-field checks (delay against the cycle, say).
        servo_keys = {"delay_s": "delay_s", "lag_s": "lag_s", "ideal": "ideal_robot"}
        assert isinstance(robot.config, SimRobotConfig)
        if not any(f.startswith(("sim.", "robot.")) for e in errors for f in e.fields):
            servo = robot.config.servo.validate()
            own = [m for m in servo if "sample_time_s" not in issue_fields(m)]
            _backstop(own, _reader({}, "sim", errors), servo_keys)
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
            raise CellConfigError([Issue((), "no such file")], source) from None
        except (OSError, UnicodeDecodeError) as e:
            reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            raise CellConfigError([Issue((), f"cannot read: {reason}")], source) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CellConfigError([Issue((), f"not valid TOML: {e}")], source) from None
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
