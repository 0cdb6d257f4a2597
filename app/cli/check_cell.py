"""``polishcell check-cell``: connect to the cell's arm and sensor, watch them, report health.

``polishcell check-cell [--config PATH] [--seconds N]`` loads the cell file (``--config``: a
path or a built-in cell's name; default ``$POLISHCELL_CELL_CONFIG``, else the built-in
``sim``), connects the robot and the sensor, and for N seconds (default 2) reads the robot's
state and the sensor's samples once per robot cycle, *without moving*: no servo command is
sent, only the watchdog kick a UR needs to keep its control script alive. It prints one JSON
object on stdout:

- ``config``: ``path`` and ``name`` of the cell; ``warnings``: doubtful settings;
- ``robot``: ``kind``, ``connected``, ``safety``, ``program_running``, ``pose_mm_rad`` (the
  last TCP pose, mm and rad; ``null`` if none), ``cycles`` (loop cycles run);
- ``sensor``: ``kind``, ``samples``, ``rate_hz`` (samples per second over the run), ``gaps``
  (samples missing), ``duplicates``, ``out_of_order``, ``status_errors``, ``wrench_mean``
  (six numbers, N and N·m, as read), ``compensated_mean`` (the same with the configured
  payload's weight and bias removed, sensor frame: near zero when the payload fits; ``null``
  for ``ur-tcp``, whose wrench the controller compensates), ``faults``;
- ``samples``, ``rate_hz``, ``gaps``: the sensor's, repeated at the top;
- ``faults``: every reason, robot's then sensor's; ``ok``: no fault and at least one sample.

It exits 0 only when ``ok``, else 1. Unreachable hardware is a fault in the report, not a
crash. A bad cell file exits 2 with one line naming the key.

Not while the service's worker owns the cell: on a UR, connecting the control interface
uploads ur_rtde's script in place of whatever runs, and closing stops it.

Faults: the robot does not connect, reports itself disconnected, is in any safety state but
normal or reduced, or its program is not running; the sensor does not connect or start,
latches a fault (stale, gap burst, status error, socket error), delivers no sample, or —
with ``sensor.expected_rate_hz`` — streams below 80 % of that rate.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.cli.errors import UsageError
from app.config.cell import (
    CellConfigError,
    CellSpec,
    build_devices,
    load_cell_config,
    resolve_cell_config,
)
from core.gravity import compensate
from core.poses import MM_PER_M
from drivers.base import DriverError, FloatArray, ForceSensor, Robot, RobotState, SensorHealth
from drivers.netft import NetFtSensor

DEFAULT_SECONDS = 2.0
MAX_SECONDS = 3600.0
#: A measured rate below this share of ``sensor.expected_rate_hz`` is a fault (as check-sensor).
RATE_TOLERANCE = 0.8
_MOVING = ("normal", "reduced")
#: Behind the schedule by this many cycles, the loop restarts it from now.
_RESYNC_CYCLES = 10


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "check-cell",
        help="connect to the cell's robot and sensor and print a JSON health report",
        description=(
            "Load the cell file, connect the robot and the force sensor, read state and "
            "samples for --seconds at the robot's rate without moving, and print one JSON "
            "object: config, robot, sensor, samples, rate_hz, gaps, faults and ok. "
            "Exits 0 only when ok."
        ),
    )
    p.add_argument(
        "--config",
        metavar="PATH",
        help="the cell file, or a built-in cell's name (default: $POLISHCELL_CELL_CONFIG, "
        "else the built-in sim cell)",
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=DEFAULT_SECONDS,
        metavar="N",
        help=f"how long to watch (default {DEFAULT_SECONDS:g}, at most {MAX_SECONDS:g})",
    )
    p.set_defaults(func=run)


def _call(faults: list[str], who: str, action: Any) -> bool:
    """Run a device call; a device that fails is a fault, never a crash."""
    try:
        action()
    except (DriverError, OSError) as exc:
        faults.append(f"{who}: {exc}")
        return False
    return True


def _add(faults: list[str], reason: str) -> None:
    if reason not in faults:
        faults.append(reason)


def _numbers(values: FloatArray | None) -> list[float] | None:
    if values is None:
        return None
    out = [float(v) for v in values]
    return out if all(math.isfinite(v) for v in out) else None


@dataclass
class _Watch:
    """What the loop saw."""

    cycles: int = 0
    state: RobotState | None = None
    last_sequence: int | None = None
    readings: int = 0
    wrench_sum: FloatArray = field(default_factory=lambda: np.zeros(6))
    compensated_sum: FloatArray = field(default_factory=lambda: np.zeros(6))
    compensated_readings: int = 0


def _judge_state(state: RobotState, faults: list[str]) -> None:
    if not state.connected:
        _add(faults, "robot: not connected (the controller link is down)")
    if state.safety not in _MOVING:
        _add(faults, f"robot: safety state is {state.safety}")
    if not state.program_running:
        _add(faults, "robot: program not running (the controller will not accept commands)")
    if not np.all(np.isfinite(state.pose_base_tcp)):
        _add(faults, "robot: pose is not finite")


def run_check(
    spec: CellSpec,
    seconds: float,
    devices: tuple[Robot, ForceSensor] | None = None,
) -> dict[str, Any]:
    """Watch the cell for ``seconds`` and return the report (without ``config``).

    ``devices`` replaces :func:`build_devices` (tests pass fakes). Stops early once neither
    device can tell anything more: the robot not connected and the sensor dead. A simulated
    cell (:class:`drivers.sim.devices.SimCell`) produces its reading in ``wait_cycle``: the
    payload's weight at the arm's pose, which ``compensated_mean`` takes off again.
    """
    # The loop keeps its own absolute-deadline schedule: a simulated arm must not sleep too.
    robot, sensor = devices if devices is not None else build_devices(spec, realtime=False)
    robot_faults: list[str] = []
    sensor_faults: list[str] = []
    watch = _Watch()
    elapsed = 0.0
    health = SensorHealth()
    robot_open = False
    sensor_open = False
    try:
        robot_open = _call(robot_faults, "robot", robot.connect)
        if spec.sensor.kind == "ur-tcp" and not robot_open:
            sensor_faults.append("sensor: not started: it reads through the robot's connection")
        else:
            sensor_open = _call(sensor_faults, "sensor", sensor.connect) and _call(
                sensor_faults, "sensor", sensor.start
            )
        elapsed, robot_open = _loop(
            spec, seconds, robot, sensor, robot_open, sensor_open, watch, robot_faults
        )
        if sensor_open:
            if isinstance(sensor, NetFtSensor):
                sensor.check()
            sensor.stop()
            health = sensor.health()
    finally:
        sensor.close()
        robot.close()
    return _report(spec, elapsed, watch, health, robot_open, robot_faults, sensor_faults)


def _loop(
    spec: CellSpec,
    seconds: float,
    robot: Robot,
    sensor: ForceSensor,
    robot_open: bool,
    sensor_open: bool,
    watch: _Watch,
    robot_faults: list[str],
) -> tuple[float, bool]:
    """Run the cycles; returns the time taken and whether the robot is still open."""
    period = 1.0 / robot.rate_hz
    t0 = time.monotonic()
    deadline = t0 + seconds
    next_t = t0
    while (now := time.monotonic()) < deadline:
        if robot_open:
            try:
                robot.start_cycle()
                watch.state = robot.state()
                # Not a motion command: a UR's script stops itself without it.
                robot.keepalive()
            except (DriverError, OSError) as exc:
                _add(robot_faults, f"robot: {exc}")
                robot_open = False
            if watch.state is not None:
                _judge_state(watch.state, robot_faults)
        if sensor_open:
            if isinstance(sensor, NetFtSensor):
                sensor.check(now)
            _take_reading(spec, sensor, watch)
        if robot_open:
            try:
                robot.wait_cycle()
            except (DriverError, OSError) as exc:
                _add(robot_faults, f"robot: {exc}")
                robot_open = False
        watch.cycles += 1
        sensor_dead = watch.readings == 0 and bool(sensor.health().faults)
        if not robot_open and (not sensor_open or sensor_dead):
            break
        next_t += period
        now = time.monotonic()
        if next_t > now:
            time.sleep(max(min(next_t, deadline) - now, 0.0))
        elif now - next_t > _RESYNC_CYCLES * period:
            # Far behind (the machine stalled): resynchronise instead of catching up in a burst.
            next_t = now
    if sensor_open:
        # The last cycle's reading (a simulated cell makes it in wait_cycle): without it a
        # window that only had time for one cycle counted a sample but averaged none.
        _take_reading(spec, sensor, watch)
    return time.monotonic() - t0, robot_open


def _take_reading(spec: CellSpec, sensor: ForceSensor, watch: _Watch) -> None:
    """Add the sensor's latest sample to ``watch`` if it is a new one, compensated at the
    arm's last pose when the sensor is one the payload is compensated for."""
    sample = sensor.latest()
    if sample is None or sample.sequence == watch.last_sequence:
        return
    watch.last_sequence = sample.sequence
    watch.readings += 1
    watch.wrench_sum += sample.wrench_n
    pose = None if watch.state is None else watch.state.pose_base_tcp
    if spec.sensor.kind != "ur-tcp" and pose is not None and bool(np.all(np.isfinite(pose))):
        R = spec.R_base_sensor(pose)
        watch.compensated_sum += compensate(sample.wrench_n, R, spec.payload)
        watch.compensated_readings += 1


def _report(
    spec: CellSpec,
    elapsed: float,
    watch: _Watch,
    health: SensorHealth,
    robot_open: bool,
    robot_faults: list[str],
    sensor_faults: list[str],
) -> dict[str, Any]:
    sensor_faults = sensor_faults + [f"sensor: {f}" for f in health.faults]
    rate = health.samples / elapsed if elapsed > 0 else 0.0
    netft = spec.sensor.netft
    expected = netft.expected_rate_hz if netft is not None else None
    if expected is not None and health.samples and rate < RATE_TOLERANCE * expected:
        sensor_faults.append(
            f"sensor: rate {rate:.1f} Hz is below {RATE_TOLERANCE:.0%} of the expected "
            f"{expected:g} Hz"
        )
    if health.status_errors and not health.faults:
        sensor_faults.append(f"sensor: {health.status_errors} readings with an error status")
    if health.samples == 0 and not sensor_faults:
        sensor_faults.append(f"sensor: no samples in {elapsed:.3f} s")
    state = watch.state
    pose_mm_rad = None
    if state is not None:
        pose = np.array(state.pose_base_tcp, dtype=np.float64)
        pose[:3] *= MM_PER_M
        pose_mm_rad = _numbers(pose)
    faults = robot_faults + sensor_faults
    mean = watch.wrench_sum / watch.readings if watch.readings else None
    compensated = (
        watch.compensated_sum / watch.compensated_readings if watch.compensated_readings else None
    )
    samples = health.samples
    return {
        "warnings": spec.warnings(),
        "robot": {
            "kind": spec.robot.kind,
            "connected": bool(robot_open and state is not None and state.connected),
            "safety": None if state is None else state.safety,
            "program_running": None if state is None else state.program_running,
            "pose_mm_rad": pose_mm_rad,
            "cycles": watch.cycles,
            "faults": robot_faults,
        },
        "sensor": {
            "kind": spec.sensor.kind,
            "samples": samples,
            "rate_hz": round(rate, 1),
            "gaps": health.gaps,
            "duplicates": health.duplicates,
            "out_of_order": health.out_of_order,
            "status_errors": health.status_errors,
            "wrench_mean": _numbers(mean),
            "compensated_mean": _numbers(compensated),
            "faults": sensor_faults,
        },
        "seconds": round(elapsed, 3),
        "samples": samples,
        "rate_hz": round(rate, 1),
        "gaps": health.gaps,
        "faults": faults,
        "ok": not faults and samples > 0,
    }


def run(args: argparse.Namespace) -> int:
    seconds = args.seconds
    if not (math.isfinite(seconds) and seconds > 0):
        raise UsageError(f"--seconds: must be a positive finite number, got {seconds:g}")
    if seconds > MAX_SECONDS:
        raise UsageError(f"--seconds: must be at most {MAX_SECONDS:g}, got {seconds:g}")
    path = resolve_cell_config(args.config)
    try:
        spec = load_cell_config(path)
    except CellConfigError as exc:
        raise UsageError(str(exc)) from None
    report = {"config": {"path": str(path), "name": spec.name}, **run_check(spec, seconds)}
    print(json.dumps(report))
    sys.stdout.flush()
    return 0 if report["ok"] else 1
