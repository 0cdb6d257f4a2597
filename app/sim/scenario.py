"""Scenarios: one TOML file describes one simulated polishing job, start to finish.

A scenario names the cell it runs on (a cell file, default the built-in ``sim``) and adds what
a scenario needs: the path, the true workpiece surface, the teach error, the recipe, the force
controller, where the arm starts and any disturbance. :func:`load_scenario` reads and
validates it (with ``--set`` overrides), :func:`build` turns it into the job the service would
send (:class:`~app.worker.commands.StartJob`) and the cell, and :func:`simulate` runs it on the
worker's own loop against that cell's :class:`~drivers.sim.devices.SimCell`, in virtual time
(:func:`app.sim.runner.run_offline`): the cell's safety limits apply as on a served job. The
built-in scenarios are the TOML files of ``app/scenarios/`` (:data:`BUILTINS`).

Schema
------
Units in the file are those its keys name: mm, mm/s, degrees, N, s, Hz (core works in SI; the
conversion happens here). Every key is optional unless marked *required*; a missing key takes
the default of the core class it feeds. An unknown key, a value of the wrong type or out of
range is a :class:`ScenarioError` naming the dotted key (``recipe.foo: unknown key``,
``surface.ke_n_per_m: must be positive (got -1)``)::

    name = "realistic-table2-ke5000-f10"   # default: the file name; a built-in's must match it
    description = "one line"
    seed = 1                        # int ≥ 0: sensor noise and the random force disturbance
    cell = "sim"                    # a built-in cell, a cell file (relative to this one) or
                                    # a [cell] table holding a cell file's keys:
                                    # the arm, the sensor, the payload, the limits; the keys
                                    # of [robot], [sensor] and surface.ke_n_per_m /
                                    # de_n_s_per_m a scenario gives replace the file's

    [path]                          # required; exactly one of table, points, on_surface
    table = "paper-table2"          # paper-table1 | 2 | 3 | 3-corrected (shipped)
    points = [[x, y, z, rx, ry, rz], ...]   # ≥ 2 taught UR poses, mm and rad, base frame
    on_surface = { n_points = 9, tool = "normal" }
        # n_points (≥ 2) taught points evenly spaced on the NOMINAL analytic surface
        # (surface.shape), along its direction from its origin, z on the surface; tool axis
        # -normal ("normal") or straight down ("vertical"). Optional: length_mm (default the
        # surface's length_mm, else 600), start_mm (0), origin_xy_mm and direction_deg (default
        # the surface's own; the flat surface has none and uses the paper's: (-760, 300) mm
        # along -y).
    fit = "interpolate"             # interpolate | approximate | composite
    degree = 7                      # approximate only
    timing = "accurate"             # accurate | quintic
    spin = "fixed"                  # fixed | free
    vmax_mm_per_s = 50              # exactly one of vmax_mm_per_s, duration_s (default v 50)
    duration_s = 10
    t_acc_s = 1.0
    t_dec_s = 1.0
    rate_hz = 500                   # control rate (default: the cell's robot.rate_hz)

    [surface]
    shape = "taught"                # default. "taught": the true surface passes through the
                                    # planned path, off it only by the teach error. Or a key of
                                    # core.contact.SURFACES (flat, sine, ramp, curved, complex,
                                    # curved-complex) with that class's fields as parameters,
                                    # ``_m`` → ``_mm`` and ``_rad`` → ``_deg`` (amplitude_mm,
                                    # origin_xy_mm = [x, y], direction_deg, taper_fraction, ...).
                                    # Or "mesh" with mesh = "part.stl" (any format trimesh
                                    # reads, path relative to the TOML file; mesh_unit = "mm"
                                    # (default) or "m").
    ke_n_per_m = 5000               # true stiffness, > 0
    de_n_s_per_m = 0                # true damping, ≥ 0

    [teach_error]                   # how far the true surface lies from the taught one,
                                    # ALONG THE TOOL AXIS: positive = further away from the
                                    # tool (the tool must go deeper to touch it), the sign of
                                    # core.contact's depth.
    offset_mm = 0.0
    drift_mm = 0.0                  # grows linearly from 0 at the path's start to this at its
                                    # end (a tilt; what ``--set teach_error_mm=`` sets)
    tilt_deg = 0.0                  # |tilt| < 90: the true surface falls away along the path
    waviness_mm = 0.0               # amplitude of a sine along the path
    waviness_wavelength_mm = 200
    direction_deg = ...             # analytic surfaces only: the direction tilt, drift and
                                    # waviness run along (default: from the first to the last
                                    # taught point); they pivot on the first taught point

    [recipe]                        # core.job.JobRecipe, lengths in mm
    force_n = 10                    # required
    contact_threshold_n, contact_confirm_s, approach_speed_mm_per_s, standoff_mm,
    contact_speed_mm_per_s (≤ 10), max_search_mm, ramp_s, ramp_tolerance, ramp_timeout_s,
    ramp_down_s, retract_mm, retract_speed_mm_per_s

    [controller]
    name = "polishcell"             # default controller: a key of core.control.CONTROLLERS
    ke_known = false                # true: a controller that takes the stiffness is told the
                                    # true K_e (abbifc: ke_nominal_n_per_m; polishcell:
                                    # ke_min = ke_max = K_e) unless its gains say otherwise
    [controller.abbifc]             # gains of one controller, by name, in core's own SI
    mass_kg = 1.0                   # parameter names; used whenever that controller runs
    damping_n_s_per_m = 40.0        # (the default one or ``--controller``)

    [robot]
    model = "ur"                    # ur (transport delay + first-order lag) | ideal (B_a = B_t)
    delay_s = 0.024                 # ur only
    lag_s = 0.010                   # ur only
    approach_mm = 10                # the tool starts this far above the standoff point
    start = "approach"              # approach: there, turned to the plan; rest: at the cell's
                                    # [sim] initial_pose_mm_rad, as a served job starts

    [sensor]                        # SensorConfig: set on the cell's sim sensor
    noise_n = 0.5, bias_n = 0, quantisation_n = 0, rate_hz (default: every tick),
    tool_mass_kg = 0.6, compensation_mass_kg (default: the tool's)

    [disturbance]                   # paper 4.3
    force_offset_n = 0.0            # added to the desired force the controller sees
    force_random_n = 0.0            # std of a band-limited (2nd-order low-pass) random signal,
    force_random_hz = 2.0           # seeded, added likewise; both scale with F_d(t) / force_n,
                                    # so they fade in over the ramp and out over the ramp-down
    surface_sine_amplitude_mm = 0.0 # a sinusoid moving the surface along the tool axis
    surface_sine_hz = 0.18

The desired-force disturbance is applied by :class:`DisturbedController`, a wrapper around the
core controller (core is not changed); it logs the desired force it was given and the one the
controller saw. The job still leaves the ramp only when the *measured* force is within
``recipe.ramp_tolerance`` of ``recipe.force_n``, so a force offset larger than that tolerance is
refused (the job could never start polishing).

``--set KEY=VALUE`` overrides (:func:`parse_override`): KEY is dotted (``surface.ke_n_per_m``)
or a short alias (:data:`ALIASES`): ``ke_n_per_m``, ``force_n``, ``teach_error_mm`` (=
``teach_error.drift_mm``: a growing tilt that reaches that many mm, away from the tool, at the
path's end), ``noise_n``, ``robot_lag_s``, ``rate_hz``, ``seed``, ``duration_s``,
``vmax_mm_per_s``, ``controller``. VALUE is a TOML value (``2000``, ``true``, ``[1, 2]``,
``"text"``); a bare word such as ``polishcell`` is taken as a string. Setting one of a pair
that excludes each other (``path.vmax_mm_per_s`` / ``path.duration_s``, the path sources)
drops the other.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from app.config.cell import (
    CellConfigError,
    CellSpec,
    SimSensorSpec,
    SimSpec,
    builtin_cells,
    cell_from_table,
    load_cell_config,
    resolve_cell_config,
)
from app.config.toml_table import SCENARIO_WORDING, TomlTable, is_number
from app.formats.pose_csv import parse_ur_poses_csv
from app.planning import (
    DEFAULT_RAMP_S,
    DEFAULT_RATE_HZ,
    DEFAULT_VMAX_MM_PER_S,
    names_for,
    shown_issues,
)
from app.sim.runner import (
    RUN_MARGIN_S,
    OfflineJob,
    SimResult,
    rest_above_start,
    run_offline,
    sim_result,
)
from app.worker.commands import JobPlan, StartJob
from core import contact
from core.control import (
    CONTROLLERS,
    GAIN_NAMES,
    AxisInput,
    ForceController,
    build_controller,
    controller_issue,
)
from core.job import JobRecipe
from core.planner import (
    PlannerInput,
    PlannerOptions,
    PlanningError,
    Trajectory,
    plan_trajectory,
)
from core.poses import pq_from_ur_pose_mm, quat_from_two_vectors, quat_multiply
from core.validation import Issue
from drivers.sim.robot import SimRobotConfig
from drivers.sim.servo import UR_SERVO_DELAY_S, UR_SERVO_LAG_S

FloatArray = npt.NDArray[np.float64]

MM = 1e-3
#: Paper tables shipped as package data (copies of tests/fixtures/paper-table*.csv), and
#: Table 3 with P4's rx sign restored (-1.8732: as printed P4 is 172° from P3 and 177° from P5,
#: with the sign 13° and 16°; see tests/fixtures/README.md).
PAPER_TABLES = ("paper-table1", "paper-table2", "paper-table3", "paper-table3-corrected")

#: Short ``--set`` keys and the dotted key each stands for.
ALIASES: dict[str, str] = {
    "ke_n_per_m": "surface.ke_n_per_m",
    "force_n": "recipe.force_n",
    "teach_error_mm": "teach_error.drift_mm",
    "noise_n": "sensor.noise_n",
    "robot_lag_s": "robot.lag_s",
    "rate_hz": "path.rate_hz",
    "seed": "seed",
    "duration_s": "path.duration_s",
    "vmax_mm_per_s": "path.vmax_mm_per_s",
    "controller": "controller.name",
}

# Setting one key of a group through --set drops the others of its group.
_EXCLUSIVE = (
    ("path.table", "path.points", "path.on_surface"),
    ("path.vmax_mm_per_s", "path.duration_s"),
)


class ScenarioError(ValueError):
    """Bad scenario input; ``key`` is the dotted key (or option) at fault, ``reason`` why."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason

    @classmethod
    def of(cls, issue: Issue) -> ScenarioError:
        """An issue on dotted keys (``surface.ke_n_per_m``) as a ScenarioError."""
        return cls(", ".join(issue.fields), issue.reason)


# --------------------------------------------------------------------------------------------
# Built-ins and package data
# --------------------------------------------------------------------------------------------


def _package_dir(name: str) -> Path:
    return Path(str(resources.files("app").joinpath(name)))


SCENARIO_DIR = _package_dir("scenarios")


def _builtins() -> dict[str, Path]:
    if not SCENARIO_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(SCENARIO_DIR.glob("*.toml"))}


#: Built-in scenario names → their TOML files.
BUILTINS: dict[str, Path] = _builtins()


def paper_table_mm(name: str) -> FloatArray:
    """Poses of a paper table shipped with the package, shape (n, 6), mm and rad."""
    text = resources.files("app").joinpath("paper_tables", f"{name}.csv").read_text("utf-8")
    return parse_ur_poses_csv(text)


def builtin_description(name: str) -> str:
    """The one-line description of a built-in scenario (without validating the rest)."""
    with BUILTINS[name].open("rb") as f:
        data = tomllib.load(f)
    return str(data.get("description", "")).splitlines()[0] if data.get("description") else ""


def match_builtins(pattern: str) -> list[str]:
    """Built-in names matching a glob-like pattern (``realistic-*``), sorted."""
    return [n for n in BUILTINS if fnmatch.fnmatchcase(n, pattern)]


# --------------------------------------------------------------------------------------------
# Reading tables (app.config.toml_table)
# --------------------------------------------------------------------------------------------


def _reader(data: dict[str, Any]) -> TomlTable:
    """A scenario's top table: reading stops at the first problem, in the scenario's words."""
    return TomlTable(data, "", wording=SCENARIO_WORDING, raise_as=ScenarioError.of)


_show = SCENARIO_WORDING.show


# --------------------------------------------------------------------------------------------
# The validated scenario
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PathSpec:
    """Where the taught poses come from and how to plan through them (SI)."""

    source: str  # "table" | "points" | "on_surface"
    table: str | None
    poses_mm: tuple[tuple[float, ...], ...]
    n_points: int = 0
    tool: str = "normal"
    length_m: float | None = None
    start_m: float = 0.0
    origin_xy_m: tuple[float, float] | None = None
    direction_rad: float | None = None
    options: PlannerOptions = field(default_factory=PlannerOptions)
    v_max_m_per_s: float | None = DEFAULT_VMAX_MM_PER_S * MM
    duration_s: float | None = None
    t_acc_s: float = DEFAULT_RAMP_S
    t_dec_s: float = DEFAULT_RAMP_S
    rate_hz: float = DEFAULT_RATE_HZ


@dataclass(frozen=True)
class SurfaceSpec:
    """The true surface: its shape (SI parameters for ``make_surface``) and its spring."""

    shape: str
    params: Mapping[str, Any] = field(default_factory=dict)
    mesh: Path | None = None
    mesh_unit_m: float = MM
    ke_n_per_m: float = 5000.0
    de_n_s_per_m: float = 0.0


@dataclass(frozen=True)
class TeachErrorSpec:
    """Teach error along the tool axis (positive: away from the tool), SI."""

    offset_m: float = 0.0
    drift_m: float = 0.0
    tilt_rad: float = 0.0
    waviness_amplitude_m: float = 0.0
    waviness_wavelength_m: float = 0.2
    direction_rad: float | None = None

    @property
    def is_zero(self) -> bool:
        return not (self.offset_m or self.drift_m or self.tilt_rad or self.waviness_amplitude_m)

    def along_path(self, s_m: FloatArray, length_m: float) -> FloatArray:
        """The depth error along arc length ``s_m`` of a path of ``length_m``, m."""
        slope = math.tan(self.tilt_rad) + (self.drift_m / length_m if length_m > 0 else 0.0)
        wave = self.waviness_amplitude_m * np.sin(2 * math.pi * s_m / self.waviness_wavelength_m)
        out: FloatArray = self.offset_m + slope * s_m + wave
        return out


@dataclass(frozen=True)
class ControllerSpec:
    name: str = "polishcell"
    ke_known: bool = False
    gains: Mapping[str, Mapping[str, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class RobotSpec:
    ideal: bool = False
    delay_s: float = UR_SERVO_DELAY_S
    lag_s: float = UR_SERVO_LAG_S
    approach_m: float = 0.01
    #: "approach": the tool starts ``approach_m`` above the standoff point, turned to the
    #: plan; "rest": at the cell's resting pose (``[sim] initial_pose_mm_rad``), as a served job.
    start: str = "approach"


@dataclass(frozen=True)
class SensorConfig:
    """A scenario's ``[sensor]``, along the tool axis: what it sets on the cell file's sim
    sensor (:func:`scenario_cell`).

    Attributes
    ----------
    noise_n : float
        Standard deviation of white noise on each force axis, N.
    bias_n : float
        Offset left on the sensor's z force after compensation, N.
    quantisation_n : float
        Resolution (0: none), N.
    rate_hz : float or None
        Output rate; the reading is held between samples. None: every control tick.
    tool_mass_kg, compensation_mass_kg : float
        The tool's true mass and the mass the gravity compensation assumes (None: the same).
    """

    noise_n: float = 0.5
    bias_n: float = 0.0
    quantisation_n: float = 0.0
    rate_hz: float | None = None
    tool_mass_kg: float = 0.6
    compensation_mass_kg: float | None = None


@dataclass(frozen=True)
class DisturbanceSpec:
    force_offset_n: float = 0.0
    force_random_n: float = 0.0
    force_random_hz: float = 2.0
    surface_sine_amplitude_m: float = 0.0
    surface_sine_hz: float = 0.18

    @property
    def on_force(self) -> bool:
        return bool(self.force_offset_n or self.force_random_n)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, in SI units (see the module docstring for the file)."""

    name: str
    description: str
    seed: int
    path: PathSpec
    surface: SurfaceSpec
    teach_error: TeachErrorSpec
    recipe: JobRecipe
    controller: ControllerSpec
    robot: RobotSpec
    sensor: SensorConfig
    disturbance: DisturbanceSpec
    #: The simulated cell the job runs on: the cell file the scenario names (default the
    #: built-in ``sim``) with the scenario's own ``[robot]``, ``[sensor]`` and surface spring
    #: keys, where it gives them, in place of the file's.
    cell: CellSpec = field(default_factory=lambda: load_cell_config("sim"))
    source: Path | None = None
    #: The TOML data after the overrides, as read.
    data: Mapping[str, Any] = field(default_factory=dict)
    #: Dotted key → the key as typed on the command line, for each ``--set``.
    overrides: Mapping[str, str] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Overrides
# --------------------------------------------------------------------------------------------

_BARE_WORD = re.compile(r"^[A-Za-z_][A-Za-z0-9_.+\-/]*$")


def parse_override(text: str) -> tuple[str, str, Any]:
    """``KEY=VALUE`` → (dotted key, key as typed, value).

    Raises
    ------
    ScenarioError
        For a missing ``=``, an empty or malformed key, or a value that is not TOML.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    raw = raw.strip()
    if not sep or not key:
        raise ScenarioError("--set", f"{text!r} is not KEY=VALUE")
    if any(not part for part in key.split(".")) or any(c.isspace() for c in key):
        raise ScenarioError(f"--set {key}", "not a valid key (dotted names, no spaces)")
    if not raw:
        raise ScenarioError(f"--set {key}", "missing value after '='")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if not _BARE_WORD.match(raw):
            raise ScenarioError(f"--set {key}", f"{raw!r} is not a TOML value") from None
        value = raw
    dotted = ALIASES.get(key, key)
    return dotted, key, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[tuple[str, str, Any]]) -> None:
    """Set each dotted key in ``data`` (in place), creating tables on the way."""
    for dotted, typed, value in overrides:
        parts = dotted.split(".")
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                where = ".".join(parts[: i + 1])
                raise ScenarioError(f"--set {typed}", f"{where} is not a table")
            node = child
        for group in _EXCLUSIVE:
            if dotted in group:
                for other in group:
                    if other != dotted:
                        table, _, leaf = other.rpartition(".")
                        parent = data.get(table)
                        if isinstance(parent, dict):
                            parent.pop(leaf, None)
        node[parts[-1]] = value


def _blame(exc: ScenarioError, overrides: Mapping[str, str]) -> ScenarioError:
    """Name the ``--set`` a bad key came from, as the user typed it."""
    for dotted, typed in overrides.items():
        if exc.key == dotted or exc.key.startswith(dotted + "."):
            shown = typed if typed == dotted else f"{typed} ({exc.key})"
            return ScenarioError(f"--set {shown}", exc.reason)
    return exc


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def resolve(name_or_path: str | Path) -> Path:
    """The TOML file of a built-in name or a path."""
    text = str(name_or_path)
    if text in BUILTINS:
        return BUILTINS[text]
    path = Path(text)
    if path.suffix == ".toml" or path.exists() or "/" in text:
        if not path.is_file():
            raise ScenarioError(text, "no such file")
        return path
    raise ScenarioError("scenario", f"{text!r} is neither a built-in (see --list) nor a .toml file")


def load_scenario(name_or_path: str | Path, overrides: Iterable[str] = ()) -> Scenario:
    """Read, override and validate a scenario.

    Parameters
    ----------
    name_or_path : str or Path
        A key of :data:`BUILTINS` or a TOML file.
    overrides : iterable of str
        ``KEY=VALUE`` strings (see :func:`parse_override`).

    Raises
    ------
    ScenarioError
        Naming the key (or ``--set KEY``) and the reason.
    """
    parsed = [parse_override(o) for o in overrides]
    path = resolve(name_or_path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise ScenarioError(str(path), exc.strerror or str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), f"not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "not valid TOML: not UTF-8 text") from None
    apply_overrides(data, parsed)
    blame = {dotted: typed for dotted, typed, _ in parsed}
    try:
        scenario = _validate(data, path, builtin=str(name_or_path) in BUILTINS)
        # Everything that can go wrong before the path exists is caught here; the controller
        # gains are checked by building each controller once.
        for name in {scenario.controller.name, *scenario.controller.gains}:
            make_controller(scenario, name)
    except ScenarioError as exc:
        raise _blame(exc, blame) from None
    return dataclasses.replace(scenario, overrides=blame)


def _validate(data: dict[str, Any], path: Path | None, builtin: bool) -> Scenario:
    top = _reader(data)
    default_name = path.stem if path is not None else "scenario"
    name = top.string("name", default_name)
    if builtin and name != default_name:
        raise top.fail("name", f"must be the file name {default_name!r} (got {name!r})")
    description = top.string("description", "")
    if "\n" in description.strip():
        raise top.fail("description", "must be one line")
    seed = top.integer("seed", 0, lo=0)
    base_cell = _cell_file(top, path)
    surface = _surface(top.table_or_empty("surface"), path)
    path_spec = _path(top.table_or_empty("path"), surface)
    teach_error = _teach_error(top.table_or_empty("teach_error"), surface)
    recipe = _recipe(top.table_or_empty("recipe"))
    controller = _controller(top.table_or_empty("controller"))
    robot = _robot(top.table_or_empty("robot"))
    sensor = _sensor(top.table_or_empty("sensor"))
    cell = scenario_cell(base_cell, data, surface, robot, sensor, path_spec)
    path_spec = dataclasses.replace(path_spec, rate_hz=cell.robot.rate_hz)
    disturbance = _disturbance(top.table_or_empty("disturbance"), recipe, path_spec)
    top.done()
    return Scenario(
        name=name,
        description=description.strip(),
        seed=seed,
        path=path_spec,
        surface=surface,
        teach_error=teach_error,
        recipe=recipe,
        controller=controller,
        robot=robot,
        sensor=sensor,
        disturbance=disturbance,
        cell=cell,
        source=path,
        data=data,
    )


def _cell_file(top: TomlTable, toml_path: Path | None) -> CellSpec:
    """``cell = NAME | FILE`` or a ``[cell]`` table: a built-in cell (``sim``), a cell file
    relative to the scenario's, or a cell file's keys embedded; default the built-in ``sim``.
    It must be a simulated cell."""
    if not top.has("cell"):
        name: str | Path = "sim"
    elif isinstance(top.data["cell"], dict):
        # Embedded: the cell file's own keys in a [cell] table of the scenario.
        source = f"{toml_path or 'scenario'} [cell]"
        try:
            cell = cell_from_table(top.data["cell"], source, "embedded")
        except CellConfigError as exc:
            # The cell reader's issues name its dotted keys; here they are under [cell].
            raise ScenarioError.of(exc.errors[0].prefixed("cell")) from None
        return _simulated(top, cell)
    else:
        text = top.data["cell"]
        if not isinstance(text, str) or not text:
            raise top.fail(
                "cell", f"must be a cell's name, a cell file or a table (got {_show(text)})"
            )
        name = text
        if text not in builtin_cells():
            base = toml_path.parent if toml_path is not None else Path.cwd()
            name = (base / text).resolve()
            if not name.is_file():
                raise top.fail("cell", f"no such cell file {str(name)!r}")
    try:
        cell = load_cell_config(resolve_cell_config(name))
    except CellConfigError as exc:
        raise top.fail("cell", "; ".join(exc.errors)) from None
    return _simulated(top, cell)


def _simulated(top: TomlTable, cell: CellSpec) -> CellSpec:
    if cell.robot.kind != "sim" or cell.sensor.kind != "sim":
        raise top.fail(
            "cell",
            f"{cell.name!r} is not a simulated cell (robot {cell.robot.kind!r}, sensor "
            f"{cell.sensor.kind!r}): a scenario runs on robot and sensor kind 'sim'",
        )
    return cell


def scenario_cell(
    base: CellSpec,
    data: Mapping[str, Any],
    surface: SurfaceSpec,
    robot: RobotSpec,
    sensor: SensorConfig,
    path: PathSpec,
) -> CellSpec:
    """The cell file with the keys the scenario gives in ``[robot]``, ``[sensor]``,
    ``surface.ke_n_per_m``/``de_n_s_per_m`` and ``path.rate_hz`` in place of its own.

    A key the scenario leaves out keeps the cell file's value (the built-in ``sim`` cell's
    are the scenario defaults the module docstring lists). ``sensor.tool_mass_kg`` is what the
    simulated sensor truly carries and ``compensation_mass_kg`` the payload the worker
    compensates (default: the tool's, a calibrated payload).
    """

    def given(table: str) -> Mapping[str, Any]:
        value = data.get(table, {})
        return value if isinstance(value, dict) else {}

    r, s, f, p = given("robot"), given("sensor"), given("surface"), given("path")
    sim = base.sim or SimSpec()
    arm = base.robot.config
    assert isinstance(arm, SimRobotConfig)
    ideal = robot.ideal if "model" in r else arm.ideal
    delay = robot.delay_s if "delay_s" in r else arm.delay_s
    lag = robot.lag_s if "lag_s" in r else arm.lag_s
    rate = path.rate_hz if "rate_hz" in p else arm.rate_hz
    arm = dataclasses.replace(arm, rate_hz=rate, delay_s=delay, lag_s=lag, ideal=ideal)
    sim = dataclasses.replace(
        sim,
        ke_n_per_m=surface.ke_n_per_m if "ke_n_per_m" in f else sim.ke_n_per_m,
        de_n_s_per_m=surface.de_n_s_per_m if "de_n_s_per_m" in f else sim.de_n_s_per_m,
        delay_s=delay,
        lag_s=lag,
        ideal_robot=ideal,
    )
    simsensor = base.sensor.sim or SimSensorSpec()
    payload = base.payload
    true_mass = simsensor.true_mass_kg
    if "tool_mass_kg" in s or "compensation_mass_kg" in s:
        tool = sensor.tool_mass_kg if "tool_mass_kg" in s else base.sim_true_payload().mass_kg
        comp = sensor.compensation_mass_kg if "compensation_mass_kg" in s else None
        payload = dataclasses.replace(payload, mass_kg=tool if comp is None else comp)
        true_mass = None if comp is None else tool
    simsensor = dataclasses.replace(
        simsensor,
        noise_n=sensor.noise_n if "noise_n" in s else simsensor.noise_n,
        bias_n=sensor.bias_n if "bias_n" in s else simsensor.bias_n,
        quantisation_n=sensor.quantisation_n if "quantisation_n" in s else simsensor.quantisation_n,
        rate_hz=sensor.rate_hz if "rate_hz" in s else simsensor.rate_hz,
        true_mass_kg=true_mass,
    )
    return dataclasses.replace(
        base,
        robot=dataclasses.replace(base.robot, config=arm),
        sensor=dataclasses.replace(base.sensor, sim=simsensor),
        payload=payload,
        sim=sim,
    )


def _path(t: TomlTable, surface: SurfaceSpec) -> PathSpec:
    if not t.data:
        raise ScenarioError("path", "required (a table with table, points or on_surface)")
    sources = [k for k in ("table", "points", "on_surface") if t.has(k)]
    if len(sources) != 1:
        got = f" (got {', '.join(sources)})" if sources else ""
        raise ScenarioError("path", f"give exactly one of table, points, on_surface{got}")
    source = sources[0]
    poses: tuple[tuple[float, ...], ...] = ()
    table_name: str | None = None
    extra: dict[str, Any] = {}
    if source == "table":
        table_name = t.string("table", None, PAPER_TABLES)
        assert table_name is not None  # a scenario's reader raised at a missing key
        poses = tuple(tuple(float(x) for x in row) for row in paper_table_mm(table_name))
    elif source == "points":
        rows = t.data["points"]
        if not isinstance(rows, list) or len(rows) < 2:
            raise t.fail("points", f"must be an array of at least 2 poses (got {_show(rows)})")
        out = []
        for i, row in enumerate(rows):
            ok = isinstance(row, list) and len(row) == 6
            if not ok or not all(is_number(x) and math.isfinite(float(x)) for x in row):
                raise t.fail(
                    f"points[{i}]",
                    f"must be [x, y, z, rx, ry, rz] of finite numbers (got {_show(row)})",
                )
            out.append(tuple(float(x) for x in row))
        poses = tuple(out)
    else:
        extra = _on_surface(t.table_or_empty("on_surface"), surface)
    fit = t.string("fit", "interpolate", ("interpolate", "approximate", "composite"))
    degree: int | None = None
    if t.has("degree"):
        if fit != "approximate":
            raise t.fail("degree", "only applies to fit 'approximate'")
        degree = t.integer("degree", 0, lo=1)
    timing = t.string("timing", "accurate", ("accurate", "quintic"))
    spin = t.string("spin", "fixed", ("fixed", "free"))
    vmax = t.number("vmax_mm_per_s", lo=0.0, lo_open=True)
    duration = t.number("duration_s", lo=0.0, lo_open=True)
    if vmax is not None and duration is not None:
        raise ScenarioError("path", "give one of vmax_mm_per_s, duration_s, not both")
    if vmax is None and duration is None:
        vmax = DEFAULT_VMAX_MM_PER_S
    spec = PathSpec(
        source=source,
        table=table_name,
        poses_mm=poses,
        options=PlannerOptions(fit=fit, degree=degree, timing=timing, spin=spin),  # type: ignore[arg-type]
        v_max_m_per_s=None if vmax is None else vmax * MM,
        duration_s=duration,
        t_acc_s=t.real("t_acc_s", DEFAULT_RAMP_S, lo=0.0, lo_open=True),
        t_dec_s=t.real("t_dec_s", DEFAULT_RAMP_S, lo=0.0, lo_open=True),
        rate_hz=t.real("rate_hz", DEFAULT_RATE_HZ, lo=0.0, lo_open=True, hi=10000.0),
        **extra,
    )
    if degree is not None and spec.source != "on_surface" and degree > len(poses) - 1:
        raise t.fail("degree", f"{degree} needs at least {degree + 1} points, got {len(poses)}")
    t.done()
    return spec


def _on_surface(t: TomlTable, surface: SurfaceSpec) -> dict[str, Any]:
    if surface.shape in ("taught", "mesh"):
        raise ScenarioError(
            "path.on_surface",
            f"needs an analytic surface.shape (one of {', '.join(contact.SURFACES)}), "
            f"got {surface.shape!r}",
        )
    n = t.integer("n_points", 0, lo=2)
    if not t.has("n_points"):
        raise t.fail("n_points", "required")
    tool = t.string("tool", "normal", ("normal", "vertical"))
    length = t.number("length_mm", lo=0.0, lo_open=True)
    start = t.real("start_mm", 0.0)
    origin = t.vector("origin_xy_mm", (0.0, 0.0), 2) if t.has("origin_xy_mm") else None
    direction = t.number("direction_deg")
    t.done()
    return {
        "n_points": n,
        "tool": tool,
        "length_m": None if length is None else length * MM,
        "start_m": start * MM,
        "origin_xy_m": None if origin is None else (origin[0] * MM, origin[1] * MM),
        "direction_rad": None if direction is None else math.radians(direction),
    }


def _file_key(field_name: str) -> tuple[str, float]:
    """Core field → (file key, file-to-SI factor): ``_m`` → ``_mm``, ``_rad`` → ``_deg``."""
    if field_name.endswith("_m"):
        return field_name[:-2] + "_mm", MM
    if field_name.endswith("_rad"):
        return field_name[:-4] + "_deg", math.pi / 180.0
    return field_name, 1.0


_GOT = re.compile(r"\s*\(got [^)]*\)\s*$|,\s*got .*$")


def _core_messages(
    messages: Iterable[str], prefix: str, keys: Mapping[str, str], raw: Mapping[str, Any]
) -> ScenarioError | None:
    """The first of core's issues as a ScenarioError on the file keys (``keys``: core field →
    file key), showing the value as the file wrote it rather than core's in SI. An issue on no
    field the file has a key for is the table's (``prefix``)."""
    for message in messages:
        shown = message.renamed(keys) if isinstance(message, Issue) else None
        if shown is None:
            return ScenarioError(prefix, message)
        reason = shown.reason
        if len(shown.fields) == 1 and shown.fields[0] in raw and _GOT.search(reason):
            reason = _GOT.sub("", reason) + f" (got {_show(raw[shown.fields[0]])})"
        return ScenarioError.of(Issue(shown.prefixed(prefix).fields, reason))
    return None


def _surface(t: TomlTable, toml_path: Path | None) -> SurfaceSpec:
    shapes = ("taught", *contact.SURFACES, "mesh")
    shape = t.string("shape", "mesh" if "mesh" in t.data else "taught", shapes)
    ke = t.real("ke_n_per_m", 5000.0, lo=0.0, lo_open=True)
    de = t.real("de_n_s_per_m", 0.0, lo=0.0)
    params: dict[str, Any] = {}
    mesh: Path | None = None
    unit = MM
    if shape == "mesh":
        rel = t.string("mesh", None)
        assert rel is not None  # a scenario's reader raised at a missing key
        base = toml_path.parent if toml_path is not None else Path.cwd()
        mesh = (base / rel).resolve()
        if not mesh.is_file():
            raise t.fail("mesh", f"no such file {str(mesh)!r}")
        unit = {"mm": MM, "m": 1.0}[t.string("mesh_unit", "mm", ("mm", "m"))]
    elif t.has("mesh"):
        raise t.fail("mesh", f"only with shape 'mesh' (got shape {shape!r})")
    elif shape != "taught":
        # Every SURFACES factory is a dataclass: its fields are the surface's parameters.
        factory: Any = contact.SURFACES[shape]
        keys: dict[str, str] = {}
        raw: dict[str, Any] = {}
        for f in dataclasses.fields(factory):
            key, scale = _file_key(f.name)
            keys[f.name] = key
            if not t.has(key):
                continue
            value = t.data[key]
            raw[key] = value
            default = f.default
            if isinstance(default, tuple):
                params[f.name] = tuple(x * scale for x in t.vector(key, default, len(default)))
            else:
                params[f.name] = t.real(key, 0.0) * scale
        try:
            surface = factory(**params)
        except TypeError as exc:  # what contact.make_surface reports as "params"
            raise ScenarioError("surface", f"params: {exc}") from None
        err = _core_messages(surface.validate(), "surface", keys, raw)
        if err is not None:
            raise err
    t.done()
    return SurfaceSpec(shape, params, mesh, unit, ke, de)


def _teach_error(t: TomlTable, surface: SurfaceSpec) -> TeachErrorSpec:
    direction = t.number("direction_deg")
    if direction is not None and surface.shape in ("taught", "mesh"):
        raise t.fail("direction_deg", "only applies to analytic surfaces (not along the path)")
    spec = TeachErrorSpec(
        offset_m=t.real("offset_mm", 0.0) * MM,
        drift_m=t.real("drift_mm", 0.0) * MM,
        tilt_rad=math.radians(t.real("tilt_deg", 0.0, abs_below=90.0)),
        waviness_amplitude_m=t.real("waviness_mm", 0.0) * MM,
        waviness_wavelength_m=t.real("waviness_wavelength_mm", 200.0, lo=0.0, lo_open=True) * MM,
        direction_rad=None if direction is None else math.radians(direction),
    )
    t.done()
    return spec


def _recipe(t: TomlTable) -> JobRecipe:
    d = JobRecipe(force_n=1.0)
    kw: dict[str, float] = {}
    keys: dict[str, str] = {}
    spec = (
        ("force_n", 1.0, {"lo": 0.0, "lo_open": True, "required": True}),
        ("contact_threshold_n", 1.0, {"lo": 0.0, "lo_open": True}),
        ("contact_confirm_s", 1.0, {"lo": 0.0, "lo_open": True}),
        ("approach_speed_m_per_s", MM, {"lo": 0.0, "lo_open": True}),
        ("standoff_m", MM, {"lo": 0.0}),
        ("contact_speed_m_per_s", MM, {"lo": 0.0, "lo_open": True, "hi": 10.0}),
        ("max_search_m", MM, {"lo": 0.0, "lo_open": True}),
        ("ramp_s", 1.0, {"lo": 0.0, "lo_open": True}),
        ("ramp_tolerance", 1.0, {"lo": 0.0, "lo_open": True}),
        ("ramp_timeout_s", 1.0, {"lo": 0.0, "lo_open": True}),
        ("ramp_down_s", 1.0, {"lo": 0.0, "lo_open": True}),
        ("retract_m", MM, {"lo": 0.0}),
        ("retract_speed_m_per_s", MM, {"lo": 0.0, "lo_open": True}),
    )
    for name, scale, checks in spec:
        key = name.replace("_m_per_s", "_mm_per_s") if scale == MM else name
        if key.endswith("_m"):
            key = key[:-2] + "_mm"
        keys[name] = key
        kw[name] = t.real(key, getattr(d, name) / scale, **checks) * scale
    recipe = JobRecipe(**kw)
    err = _core_messages(recipe.validate(), "recipe", keys, t.data)
    if err is not None:
        raise err
    t.done()
    return recipe


#: Controller name → (class, fixed constructor arguments); gains are the other parameters.
def gain_names(controller: str) -> tuple[str, ...]:
    """The gains a controller takes in a ``[controller.NAME]`` table."""
    return GAIN_NAMES.get(controller, ())


def _controller(t: TomlTable) -> ControllerSpec:
    name = t.string("name", "polishcell", tuple(CONTROLLERS))
    ke_known = t.boolean("ke_known", False)
    gains: dict[str, dict[str, float]] = {}
    for key in list(t.data):
        if key in ("name", "ke_known"):
            continue
        if key not in CONTROLLERS:
            raise t.fail(
                key,
                "unknown key (expected name, ke_known or a controller's gains table: "
                f"{', '.join(CONTROLLERS)})",
            )
        sub = t.table_or_empty(key)
        allowed = gain_names(key)
        if not allowed and sub.data:
            raise sub.fail(next(iter(sub.data)), "this controller takes no gains")
        gains[key] = {g: sub.real(g, 0.0) for g in allowed if sub.has(g)}
        sub.done()
    t.done()
    return ControllerSpec(name, ke_known, gains)


def _robot(t: TomlTable) -> RobotSpec:
    model = t.string("model", "ur", ("ur", "ideal"))
    for k in ("delay_s", "lag_s"):
        if model == "ideal" and t.has(k):
            raise t.fail(k, "only applies to model 'ur' (this robot is ideal)")
    spec = RobotSpec(
        ideal=model == "ideal",
        delay_s=t.real("delay_s", UR_SERVO_DELAY_S, lo=0.0, hi=1.0),
        lag_s=t.real("lag_s", UR_SERVO_LAG_S, lo=0.0, hi=1.0),
        approach_m=t.real("approach_mm", 10.0, lo=0.0) * MM,
        start=t.string("start", "approach", ("approach", "rest")),
    )
    if spec.start == "rest" and t.has("approach_mm"):
        raise t.fail("approach_mm", "only applies to start 'approach' (this job starts at rest)")
    t.done()
    return spec


def _sensor(t: TomlTable) -> SensorConfig:
    d = SensorConfig()
    s = SensorConfig(
        noise_n=t.real("noise_n", d.noise_n, lo=0.0),
        bias_n=t.real("bias_n", d.bias_n),
        quantisation_n=t.real("quantisation_n", d.quantisation_n, lo=0.0),
        rate_hz=t.number("rate_hz", d.rate_hz, lo=0.0, lo_open=True),
        tool_mass_kg=t.real("tool_mass_kg", d.tool_mass_kg, lo=0.0),
        compensation_mass_kg=t.number("compensation_mass_kg", d.compensation_mass_kg, lo=0.0),
    )
    t.done()
    return s


def _disturbance(t: TomlTable, recipe: JobRecipe, path: PathSpec) -> DisturbanceSpec:
    d = DisturbanceSpec(
        force_offset_n=t.real("force_offset_n", 0.0),
        force_random_n=t.real("force_random_n", 0.0, lo=0.0),
        force_random_hz=t.real("force_random_hz", 2.0, lo=0.0, lo_open=True),
        surface_sine_amplitude_m=t.real("surface_sine_amplitude_mm", 0.0) * MM,
        surface_sine_hz=t.real("surface_sine_hz", 0.18, lo=0.0),
    )
    if d.force_random_hz >= path.rate_hz / 2:
        raise t.fail(
            "force_random_hz",
            f"must be below half the control rate, {path.rate_hz / 2:g} Hz "
            f"(got {d.force_random_hz:g})",
        )
    tolerance_n = recipe.ramp_tolerance * recipe.force_n
    if abs(d.force_offset_n) > tolerance_n:
        raise t.fail(
            "force_offset_n",
            f"{d.force_offset_n:g} N is beyond the ramp's acceptance band (recipe.ramp_tolerance "
            f"× force_n = {tolerance_n:g} N): the job would never leave the ramp; raise "
            "recipe.ramp_tolerance",
        )
    t.done()
    return d


# --------------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------------


class DisturbedController:
    """A controller that sees a disturbed desired force (the paper's 4.3), around any other.

    Each step adds ``d_k · F_d / force_n`` to ``inp.force_desired_n`` before the inner
    controller runs (``k`` counts the steps since :meth:`reset`; past the end of ``d`` the
    last value holds). Scaling by ``F_d / force_n`` fades the disturbance in over the ramp and
    out over the ramp-down instead of stepping it in at contact. ``given_n`` and ``seen_n``
    log, step by step, the desired force the job asked for and the one the controller saw.
    """

    def __init__(self, inner: ForceController, disturbance_n: FloatArray, force_n: float) -> None:
        self.inner = inner
        self.name = inner.name
        self.faulted = inner.faulted
        self.fault_reason = inner.fault_reason
        self._d: list[float] = np.asarray(disturbance_n, dtype=np.float64).tolist() or [0.0]
        self._scale = 1.0 / force_n
        self._inp = AxisInput()
        self._k = 0
        self.given_n: list[float] = []
        self.seen_n: list[float] = []

    def reset(self, sample_time_s: float, offset_m: float = 0.0) -> None:
        self.inner.reset(sample_time_s, offset_m)
        self.faulted = self.inner.faulted
        self.fault_reason = self.inner.fault_reason
        self._k = 0
        self.given_n.clear()
        self.seen_n.clear()

    def step(self, inp: AxisInput) -> float:
        d = self._d
        k = self._k
        fd = inp.force_desired_n
        seen = fd + d[k if k < len(d) else -1] * fd * self._scale
        self._k = k + 1
        x = self._inp
        x.force_measured_n = inp.force_measured_n
        x.force_desired_n = seen
        x.ref_velocity_m_per_s = inp.ref_velocity_m_per_s
        x.actual_offset_m = inp.actual_offset_m
        self.given_n.append(fd)
        self.seen_n.append(seen)
        out = self.inner.step(x)
        self.faulted = self.inner.faulted
        self.fault_reason = self.inner.fault_reason
        return out


def _controller_gains(scenario: Scenario, name: str) -> dict[str, float]:
    gains = dict(scenario.controller.gains.get(name, {}))
    if scenario.controller.ke_known:
        ke = scenario.surface.ke_n_per_m
        if name in ("abbifc", "abbifc-eq26"):
            gains.setdefault("ke_nominal_n_per_m", ke)
        elif name == "polishcell":
            gains.setdefault("ke_min_n_per_m", ke)
            gains.setdefault("ke_max_n_per_m", ke)
    return gains


def make_controller(scenario: Scenario, name: str | None = None) -> ForceController:
    """The scenario's controller ``name`` (default its own) with its gains, undisturbed.

    Raises
    ------
    ScenarioError
        ``--controller`` for an unknown name, ``controller.NAME.GAIN`` for a bad gain.
    """
    name = scenario.controller.name if name is None else name
    if name not in CONTROLLERS:
        expected = ", ".join(CONTROLLERS)
        raise ScenarioError(
            "--controller", f"unknown controller {name!r} (expected one of {expected})"
        )
    gains = _controller_gains(scenario, name)
    try:
        return build_controller(name, gains)
    except ValueError as exc:
        issue = controller_issue(exc)
        if len(issue.fields) == 1 and issue.fields[0] in gains:
            (gain,) = issue.fields
            reason = issue.reason
            if _GOT.search(reason):
                reason = _GOT.sub("", reason) + f" (got {_show(gains[gain])})"
            raise ScenarioError(f"controller.{name}.{gain}", reason) from None
        raise ScenarioError(f"controller.{name}", str(issue)) from None


def random_force_n(spec: DisturbanceSpec, n: int, rate_hz: float, seed: int) -> FloatArray:
    """The desired-force disturbance per controller step: offset + band-limited noise, N.

    White Gaussian noise through a 2nd-order Butterworth low-pass at ``force_random_hz``,
    scaled to exactly ``force_random_n`` standard deviation; its own stream of the seed, so
    the sensor noise is the same with and without it.
    """
    out = np.full(n, spec.force_offset_n)
    if spec.force_random_n > 0 and n > 1:
        from scipy.signal import butter, sosfilt

        white = np.random.default_rng([seed, 0x4D15]).standard_normal(n)
        sos = butter(2, spec.force_random_hz, fs=rate_hz, output="sos")
        y = np.asarray(sosfilt(sos, white), dtype=np.float64)
        std = float(np.std(y))
        if std > 0:
            out += y * (spec.force_random_n / std)
    return out


# --------------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------------


class Built(NamedTuple):
    """What the offline run (:func:`app.sim.runner.run_offline`) takes, and what went into it.

    ``controller`` is the scenario's controller, checked; with a desired-force disturbance,
    the :class:`DisturbedController` the worker's own controller runs inside. ``cell`` is the
    scenario's cell with the arm resting where the job starts; ``command`` the job as the
    service would send it.
    """

    trajectory: Trajectory
    depth_m: FloatArray
    recipe: JobRecipe
    controller: ForceController
    cell: CellSpec
    seed: int
    command: StartJob


def _planning_error(exc: PlanningError, source_key: str) -> ScenarioError:
    """The planner's first error on the scenario file's key (``path.vmax_mm_per_s``, the
    taught points' ``source_key``), else on ``path``."""
    errors = exc.errors or [str(exc)]
    names = names_for("file", points=source_key, prefix="path.")
    (issue,) = shown_issues(errors[:1], names, whole="path")
    if issue.fields == ("path",):
        return ScenarioError("path", issue.reason)
    return ScenarioError(", ".join(issue.fields), issue.reason)


def _nominal_surface(scenario: Scenario) -> contact.HeightField:
    return contact.make_surface(scenario.surface.shape, **scenario.surface.params)


def _along(surface: object, name: str, default: Any) -> Any:
    return getattr(surface, name, default)


def taught_poses(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """Taught positions (n, 3) in m and orientations (n, 4) wxyz."""
    spec = scenario.path
    if spec.source != "on_surface":
        return pq_from_ur_pose_mm(np.asarray(spec.poses_mm, dtype=np.float64))
    surface = _nominal_surface(scenario)
    origin = spec.origin_xy_m or _along(surface, "origin_xy_m", contact.PAPER_ORIGIN_XY_M)
    direction = (
        spec.direction_rad
        if spec.direction_rad is not None
        else _along(surface, "direction_rad", contact.PAPER_DIRECTION_RAD)
    )
    length = spec.length_m or _along(surface, "length_m", contact.PAPER_LENGTH_M)
    xi = spec.start_m + np.linspace(0.0, length, spec.n_points)
    c, s = math.cos(direction), math.sin(direction)
    x = origin[0] + xi * c
    y = origin[1] + xi * s
    p = np.stack([x, y, surface.height(x, y)], axis=1)
    # Straight down with tool x along the direction of travel: R_z(direction) · R_x(π).
    q_down = quat_multiply(
        [math.cos(direction / 2), 0.0, 0.0, math.sin(direction / 2)], [0, 1, 0, 0]
    )
    q = np.tile(q_down, (spec.n_points, 1))
    if spec.tool == "normal":
        tilt = quat_from_two_vectors(np.array([0.0, 0.0, -1.0]), -surface.normal(x, y))
        q = quat_multiply(tilt, q)
    return p, q


def _path_direction(scenario: Scenario, p: FloatArray) -> tuple[float, float]:
    """Direction of the teach error (rad) and the length of the path's ends along it (m)."""
    te = scenario.teach_error
    if te.direction_rad is not None:
        direction = te.direction_rad
    elif scenario.path.source == "on_surface":
        surface = _nominal_surface(scenario)
        d = scenario.path.direction_rad
        direction = (
            d if d is not None else _along(surface, "direction_rad", contact.PAPER_DIRECTION_RAD)
        )
    else:
        dx, dy = p[-1, 0] - p[0, 0], p[-1, 1] - p[0, 1]
        direction = math.atan2(dy, dx) if math.hypot(dx, dy) > 0 else 0.0
    span = float(
        (p[-1, 0] - p[0, 0]) * math.cos(direction) + (p[-1, 1] - p[0, 1]) * math.sin(direction)
    )
    return direction, span


def surface_depth_m(scenario: Scenario, traj: Trajectory, p_taught_m: FloatArray) -> FloatArray:
    """Depth of the true surface along the tool axis at each planned sample, m."""
    te = scenario.teach_error
    shape = scenario.surface.shape
    along = te.along_path(traj.s_m, traj.length_m)
    if shape == "taught":
        return along
    if shape == "mesh":
        import trimesh

        mesh_path = scenario.surface.mesh
        assert mesh_path is not None
        try:
            mesh: Any = trimesh.load(str(mesh_path), force="mesh")
            vertices = np.asarray(mesh.vertices, dtype=np.float64) * scenario.surface.mesh_unit_m
            faces = np.asarray(mesh.faces, dtype=np.int64)
        except Exception as exc:  # trimesh raises many kinds on a bad file
            raise ScenarioError("surface.mesh", f"cannot read {mesh_path}: {exc}") from None
        try:
            found = contact.SurfaceAlongPath.from_mesh(
                vertices, faces, traj.t_s, traj.p_base_m, traj.tool_axis_base
            )
        except ValueError as exc:
            raise ScenarioError("surface.mesh", str(exc)) from None
        out: FloatArray = found.depth_m + along
        return out
    true: contact.HeightField = _nominal_surface(scenario)
    if not te.is_zero:
        direction, span = _path_direction(scenario, p_taught_m)
        slope = math.tan(te.tilt_rad)
        if te.drift_m:
            if abs(span) < 1e-3:
                raise ScenarioError(
                    "teach_error.drift_mm",
                    "the path's ends are less than 1 mm apart along the teach-error direction; "
                    "use tilt_deg or teach_error.direction_deg",
                )
            slope += te.drift_m / span
        true = contact.TeachErrorSurface(
            true,
            contact.TeachError(
                offset_m=-te.offset_m,
                tilt_rad=-math.atan(slope),
                tilt_direction_rad=direction,
                waviness_amplitude_m=-te.waviness_amplitude_m,
                waviness_wavelength_m=te.waviness_wavelength_m,
                waviness_direction_rad=direction,
                pivot_xy_m=(float(p_taught_m[0, 0]), float(p_taught_m[0, 1])),
            ),
        )
    try:
        return contact.SurfaceAlongPath.from_surface(
            true, traj.t_s, traj.p_base_m, traj.tool_axis_base
        ).depth_m
    except ValueError as exc:
        raise ScenarioError("surface", f"the planned path cannot see it: {exc}") from None


def _build(scenario: Scenario, controller_name: str | None) -> Built:
    spec = scenario.path
    p, q = taught_poses(scenario)
    inp = PlannerInput(
        p_base_m=p,
        q_base_tcp=q,
        v_max_m_per_s=spec.v_max_m_per_s,
        duration_s=spec.duration_s,
        t_acc_s=spec.t_acc_s,
        t_dec_s=spec.t_dec_s,
        rate_hz=spec.rate_hz,
        options=spec.options,
    )
    try:
        traj = plan_trajectory(inp)
    except PlanningError as exc:
        raise _planning_error(exc, f"path.{spec.source}") from None
    if traj.n_samples < 2:
        raise ScenarioError("path.rate_hz", "gives fewer than 2 samples over the move")
    depth = surface_depth_m(scenario, traj, p)
    name = scenario.controller.name if controller_name is None else controller_name
    controller = make_controller(scenario, name)
    if scenario.disturbance.on_force:
        n = math.ceil((traj.duration_s + RUN_MARGIN_S) * spec.rate_hz) + 2
        d = random_force_n(scenario.disturbance, n, spec.rate_hz, scenario.seed)
        controller = DisturbedController(controller, d, scenario.recipe.force_n)
    sim = scenario.cell.sim or SimSpec()
    command = StartJob(
        job_id=1,
        plan=JobPlan.from_trajectory(traj),
        recipe=scenario.recipe,
        controller=name,
        gains=_controller_gains(scenario, name),
        # As the service sends it (app.services.cell): the servo lag the sequencer
        # pre-compensates, none on an ideal arm.
        servo_lag_s=0.0 if sim.ideal_robot else sim.lag_s,
        surface_depth_m=depth,
    )
    cell = scenario.cell
    if scenario.robot.start == "approach":
        cell = rest_above_start(
            cell, command, scenario.recipe.standoff_m + scenario.robot.approach_m
        )
    return Built(traj, depth, scenario.recipe, controller, cell, scenario.seed, command)


def build(scenario: Scenario, controller_name: str | None = None) -> Built:
    """Plan the path, place the surface along it and make the controller and the cell.

    Returns :class:`Built` for :func:`app.sim.runner.run_offline`.

    Raises
    ------
    ScenarioError
        For a path that cannot be planned, a surface the path cannot see, or an unknown
        controller (``--controller``).
    """
    try:
        return _build(scenario, controller_name)
    except ScenarioError as exc:
        raise _blame(exc, scenario.overrides) from None


@dataclass(frozen=True)
class Simulation:
    """A run of a scenario and what went into it."""

    scenario: Scenario
    controller_name: str
    built: Built
    result: SimResult
    #: Per tick: the desired force the controller saw (NaN where it did not run), or None
    #: when the scenario has no desired-force disturbance.
    force_desired_seen_n: FloatArray | None


def offline_job(scenario: Scenario, built: Built) -> OfflineJob:
    """The offline run of a built scenario: its cell, its job, its seed and disturbances."""
    shift = None
    d = scenario.disturbance
    if d.surface_sine_amplitude_m:
        amplitude, w = d.surface_sine_amplitude_m, 2 * math.pi * d.surface_sine_hz

        def shift(t_s: float) -> float:
            # The part moves along the tool axis: away from the tool first (the surface
            # "rises" by -amplitude·sin), as the paper's 0.18 Hz injection.
            return -amplitude * math.sin(w * t_s)

    wrap = None
    ctrl = built.controller
    if isinstance(ctrl, DisturbedController):
        disturbed = ctrl

        def wrap(inner: ForceController) -> ForceController:
            # The worker's own controller runs inside the disturbance.
            disturbed.inner = inner
            disturbed.name = inner.name
            disturbed.reset(1.0 / built.cell.robot.rate_hz)
            return disturbed

    limit = built.trajectory.duration_s + RUN_MARGIN_S
    return OfflineJob(built.cell, built.command, built.seed, shift, wrap, limit)


def simulate(scenario: Scenario, controller_name: str | None = None) -> Simulation:
    """Build and run on the worker's loop; see :func:`build` for the errors."""
    built = build(scenario, controller_name)
    try:
        run = run_offline(offline_job(scenario, built))
    except ValueError as exc:
        raise ScenarioError("cell", str(exc)) from None
    result = sim_result(run)
    seen: FloatArray | None = None
    ctrl = built.controller
    if isinstance(ctrl, DisturbedController):
        n_ticks = len(result.phase)
        seen = np.full(n_ticks, np.nan)
        ramp = [i for i, phase in enumerate(result.phase) if phase == "ramp"]
        if ramp and ctrl.seen_n:
            # The controller runs on every tick from the first ramp tick on, until the
            # ramp-down ends.
            start = ramp[0]
            n = min(len(ctrl.seen_n), n_ticks - start)
            seen[start : start + n] = ctrl.seen_n[:n]
    name = scenario.controller.name if controller_name is None else controller_name
    return Simulation(scenario, name, built, result, seen)


def run(scenario: Scenario, controller_name: str | None = None) -> SimResult:
    """Simulate the scenario with its controller (or ``controller_name``)."""
    return simulate(scenario, controller_name).result
