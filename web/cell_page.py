"""``/cell``: the served cell's file, read only, in words and units.

An operator sees which robot, control rate, tool (TCP), payload, sensor and safety limits are
in force: the :class:`~app.config.cell.CellSpec` the service loaded at start-up (SI inside,
shown in the file's mm and rad), and the payload calibration results that
``polishcell calibrate-payload`` wrote above the ``[payload]`` table, if the file holds them
(:func:`app.cli.calibrate.read_calibration`). Every role may look; nothing here changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated

from fastapi import Request
from fastapi.responses import HTMLResponse, Response

from app.api.deps import SessionDep
from app.api.routing import api_router
from app.cli.calibrate import PayloadCalibration, read_calibration
from app.config.cell import CellSpec, Pose6
from app.services import cell_limits as limits_svc
from app.worker.limits import SafetyLimits
from core.poses import MM_PER_M
from drivers.netft import NetFtConfig
from drivers.sim.robot import SimRobotConfig
from drivers.ur import UrConfig
from web.pages import ALL, PageContext, page, render

router = api_router(include_in_schema=False)

Anyone = Annotated[PageContext, page(*ALL)]

#: A cell file larger than this is not read for its calibration comments (it is an input).
MAX_CELL_FILE_BYTES = 1 << 20

#: Every safety limit as the page names it: field → (plain name, unit, factor from SI to the
#: unit shown). ``tests/app/test_missing_pages.py`` fails when a limit has no entry here.
LIMIT_LABELS: dict[str, tuple[str, str, float]] = {
    "force_cap_n": ("Force cap along the tool axis", "N", 1.0),
    "recipe_force_factor": ("A job's force cap, times the recipe's force", "×", 1.0),
    "sensor_stale_s": ("No new force sample for longer than this is a fault", "s", 1.0),
    "max_sequence_gap": ("Most sensor samples that may go missing in a row", "samples", 1.0),
    "workspace_min_m": ("Workspace box, lower corner (x, y, z)", "mm", MM_PER_M),
    "workspace_max_m": ("Workspace box, upper corner (x, y, z)", "mm", MM_PER_M),
    "max_path_deviation_m": ("Largest deviation of a command from the plan", "mm", MM_PER_M),
    "contact_loss_s": ("Contact lost while polishing for longer than this is a fault", "s", 1.0),
    "overrun_factor": ("A control period longer than this × nominal is an overrun", "×", 1.0),
    "max_consecutive_overruns": ("Overruns in a row that make a fault", "periods", 1.0),
    "jog_timeout_s": ("A jog stops this long after the button is let go", "s", 1.0),
    "jog_max_speed_m_per_s": ("Fastest jog", "mm/s", MM_PER_M),
    "jog_max_angular_speed_rad_per_s": ("Fastest jog, turning", "rad/s", 1.0),
    "max_command_speed_m_per_s": ("Fastest move between two commands", "mm/s", MM_PER_M),
    "max_command_angular_speed_rad_per_s": (
        "Fastest turn between two commands",
        "rad/s",
        1.0,
    ),
    "frozen_sensor_samples": (
        "Identical force samples in a row while pressing that mean a frozen sensor",
        "samples",
        1.0,
    ),
    "min_sensor_rate_fraction": ("Slowest sensor rate allowed, share of its own rate", "×", 1.0),
    "sensor_rate_window_s": ("Time over which the sensor's rate is counted", "s", 1.0),
    "max_push_beyond_contact_m": (
        "Farthest push along the tool axis beyond the contact point",
        "mm",
        MM_PER_M,
    ),
    "fault_retract_m": ("Back-off after a fault, at least", "mm", MM_PER_M),
    "fault_retract_speed_m_per_s": ("Back-off speed after a fault", "mm/s", MM_PER_M),
}

#: The engineers' limits for recipes (``/api/v1/limits``): field → (plain name, unit).
RECIPE_LIMIT_LABELS: dict[str, tuple[str, str]] = {
    "max_force_n": ("Largest contact force a recipe may ask for", "N"),
    "max_speed_mm_per_s": ("Fastest polishing speed", "mm/s"),
    "max_approach_speed_mm_per_s": ("Fastest approach to the part", "mm/s"),
    "max_tool_speed_rpm": ("Fastest tool spindle speed", "rpm"),
    "max_air_pressure_bar": ("Highest air pressure", "bar"),
    "max_passes": ("Most passes over the path", "passes"),
    "max_retract_mm": ("Longest retract", "mm"),
    "control_rate_hz": ("Control rate the stability check assumes", "Hz"),
    "servo_delay_s": ("Servo delay the stability check assumes", "s"),
    "servo_lag_s": ("Servo lag the stability check assumes", "s"),
    "ke_min_factor": ("Softest surface checked, times the recipe's stiffness", "×"),
    "ke_max_factor": ("Stiffest surface checked, times the recipe's stiffness", "×"),
}

_ROBOT_KINDS = {"sim": "simulated arm (UR-like servo)", "ur": "Universal Robots arm (ur_rtde)"}
_UR_MODELS = {"cb3": "CB3 controller", "e-series": "e-Series controller"}
_SENSOR_KINDS = {
    "sim": "simulated wrist force/torque sensor",
    "netft": "ATI Net F/T over RDT (UDP)",
    "ur-tcp": "the robot's own TCP force/torque (e-Series)",
}


@dataclass(frozen=True)
class Row:
    """One line of a table: a plain name, the value as text, its unit ("" for none)."""

    label: str
    value: str
    unit: str = ""


@dataclass(frozen=True)
class Section:
    id: str
    title: str
    rows: tuple[Row, ...]
    note: str = ""


def number(x: float | int | None, digits: int = 6) -> str:
    """A value as the file would write it: up to ``digits`` significant digits, ``–`` for
    none; -0 shows as 0."""
    if x is None:
        return "–"
    value = float(x)
    if not math.isfinite(value):
        return "–"
    return f"{value + 0.0:.{digits}g}"


def _triple(values: object, scale: float = 1.0) -> str:
    return ", ".join(number(float(v) * scale) for v in values)  # type: ignore[attr-defined]


def _pose_rows(what: str, pose: Pose6) -> tuple[Row, Row]:
    return (
        Row(f"{what}: position (x, y, z)", _triple(pose[:3], MM_PER_M), "mm"),
        Row(f"{what}: rotation vector (rx, ry, rz)", _triple(pose[3:]), "rad"),
    )


def _robot(spec: CellSpec) -> Section:
    config = spec.robot.config
    rows = [
        Row("Arm", _ROBOT_KINDS.get(spec.robot.kind, spec.robot.kind)),
        Row("Control rate", number(spec.robot.rate_hz), "Hz"),
    ]
    if isinstance(config, UrConfig):
        rows += [
            Row("Controller", _UR_MODELS.get(config.model, config.model)),
            Row("Controller address", config.host),
            Row("Servo look-ahead time", number(config.lookahead_time_s), "s"),
            Row("Servo gain", number(config.gain)),
            Row("Script stops without a kick below", number(config.watchdog_min_hz), "Hz"),
            Row(
                "Deceleration of a stop",
                number(config.stop_deceleration_m_per_s2 * MM_PER_M),
                "mm/s²",
            ),
        ]
    elif isinstance(config, SimRobotConfig) and spec.sim is not None:
        sim = spec.sim
        rows += [
            Row("Servo delay", number(sim.delay_s * 1000.0), "ms"),
            Row("Servo lag", number(sim.lag_s * 1000.0), "ms"),
            Row("Ideal arm (goes exactly where commanded)", "yes" if sim.ideal_robot else "no"),
            Row("Simulated surface stiffness", number(sim.ke_n_per_m), "N/m"),
            Row("Simulated surface damping", number(sim.de_n_s_per_m), "N·s/m"),
            *_pose_rows("Resting pose", sim.initial_pose),
        ]
    return Section("cell-robot", "Robot", tuple(rows))


def _tool(spec: CellSpec) -> Section:
    rows = (
        *_pose_rows("Tool centre point in the flange frame", spec.tcp),
        *_pose_rows("Tool centre point in the sensor frame", spec.sensor_to_tool),
    )
    return Section(
        "cell-tool",
        "Tool (TCP)",
        rows,
        note="Set the same tool centre point on the robot's pendant.",
    )


def _payload(spec: CellSpec) -> Section:
    p = spec.payload
    rows = (
        Row("Mass after the sensor", number(p.mass_kg), "kg"),
        Row("Centre of mass (x, y, z), sensor frame", _triple(p.com_sensor_m, MM_PER_M), "mm"),
        Row("Force bias (x, y, z)", _triple(p.force_bias_n), "N"),
        Row("Torque bias (x, y, z)", _triple(p.torque_bias_nm), "N·m"),
    )
    note = ""
    if spec.sensor.kind == "ur-tcp":
        note = "The robot compensates the payload itself: set it on the pendant."
    return Section("cell-payload", "Payload (what the sensor carries)", rows, note=note)


def _sensor(spec: CellSpec) -> Section:
    rows = [Row("Sensor", _SENSOR_KINDS.get(spec.sensor.kind, spec.sensor.kind))]
    rate = spec.sensor_rate_hz
    rows.append(
        Row(
            "Expected sample rate",
            number(rate) if rate else "one per control period",
            "Hz" if rate else "",
        )
    )
    netft = spec.sensor.netft
    if isinstance(netft, NetFtConfig):
        rows += [
            Row("Sensor address", f"{netft.host}:{netft.port}"),
            Row("Counts per newton", number(netft.counts_per_force)),
            Row("Counts per newton-metre", number(netft.counts_per_torque)),
            Row(
                "No sample while streaming for longer than this is a fault",
                number(netft.stale_after_s),
                "s",
            ),
            Row("First sample must arrive within", number(netft.first_sample_timeout_s), "s"),
            Row(
                "Most samples missing within the gap window",
                f"{netft.max_gap_burst} in {number(netft.gap_window_s)} s",
            ),
        ]
    sim = spec.sensor.sim
    if sim is not None:
        rows += [
            Row("Force noise (1σ, each axis)", number(sim.noise_n), "N"),
            Row("Torque noise (1σ, each axis)", number(sim.torque_noise_nm), "N·m"),
            Row("Force offset left after compensation", number(sim.bias_n), "N"),
            Row("Force resolution (0: none)", number(sim.quantisation_n), "N"),
        ]
        if sim.true_mass_kg is not None:
            rows.append(
                Row("Mass the simulated sensor really carries", number(sim.true_mass_kg), "kg")
            )
    return Section("cell-sensor", "Force sensor", tuple(rows))


def _limits(limits: SafetyLimits) -> Section:
    rows = []
    for f in fields(SafetyLimits):
        label, unit, scale = LIMIT_LABELS[f.name]
        value = getattr(limits, f.name)
        text = _triple(value, scale) if isinstance(value, tuple) else number(value * scale)
        rows.append(Row(label, text, "" if unit == "×" else unit))
    return Section(
        "cell-limits",
        "Safety limits the worker enforces",
        tuple(rows),
        note="The engineer's limits for recipes may only narrow these.",
    )


def recipe_limits_section(data: limits_svc.LimitsData) -> Section:
    """The engineers' limits every recipe is checked against (stored, not in the file)."""
    rows = []
    for f in fields(limits_svc.LimitsData):
        label, unit = RECIPE_LIMIT_LABELS[f.name]
        rows.append(Row(label, number(getattr(data, f.name)), "" if unit == "×" else unit))
    return Section(
        "cell-recipe-limits",
        "Limits for recipes (set by the process engineers)",
        tuple(rows),
        note="Every recipe is checked against these before a job runs; they stay within the "
        "safety limits above.",
    )


def cell_sections(spec: CellSpec) -> list[Section]:
    """The page's tables, in the file's order: robot, tool, payload, sensor, limits."""
    return [_robot(spec), _tool(spec), _payload(spec), _sensor(spec), _limits(spec.limits)]


def cell_file_calibration(source: str) -> PayloadCalibration | None:
    """The calibration comments in the served cell file, or None (no file, unreadable, too
    large, or no comments)."""
    if source.startswith("<"):
        return None
    try:
        with Path(source).open("rb") as f:
            data = f.read(MAX_CELL_FILE_BYTES + 1)
    except OSError:
        return None
    if len(data) > MAX_CELL_FILE_BYTES:
        return None
    return read_calibration(data.decode("utf-8", errors="replace"))


@router.get("/cell", response_class=HTMLResponse)
def cell_page(request: Request, ctx: Anyone, session: SessionDep) -> Response:
    spec: CellSpec = request.app.state.cell.cell
    stored = limits_svc.data_of(limits_svc.get_limits(session, ctx.user))
    return render(
        request,
        "cell.html",
        ctx,
        spec=spec,
        sections=[*cell_sections(spec), recipe_limits_section(stored)],
        calibration=cell_file_calibration(spec.source),
    )
