"""The simulated cell as devices: a :class:`~drivers.base.Robot` whose every cycle also feeds
a :class:`~drivers.sim.sensor.SimForceSensor` what a wrist sensor would read there.

:class:`SimCell` is what the worker runs against in simulation (the default cell), served or
offline (:mod:`app.sim.runner`: the one simulated cell). The arm is a
:class:`~drivers.sim.robot.SimRobot` (servo delay and lag); after each of its ticks the cell
finds the actual tool on the surface, computes the spring's force along the tool axis and
pushes the reading of a six-axis wrist sensor (:class:`WristSensorConfig`). The worker reads
it back through the ordinary :class:`~drivers.base.ForceSensor` interface and removes the
payload itself (:mod:`app.worker.contact`), as it must on a real cell.

The surface is either

- the true surface along a job's planned path (:meth:`SimCell.prepare_job_surface` and
  :meth:`SimCell.use_job_surface`, the :class:`~drivers.base.SimulatedSurface` the worker
  checks for; the depth of :class:`core.contact.SurfaceAlongPath`): the tool is located on the
  plan where it really is (:func:`core.job.locate_on_plan`), exactly as the offline simulator
  does; or
- a flat plane ``z = plane_z_m`` (material below it) when no job surface is loaded (none is
  before the first job, and the worker clears a job's when the job has ended).

A job's part exists only over its footprint. The rule: a point is over the part when its
distance from the nearest planned tool line, measured square to the planned tool axis, is at
most ``surface_margin_m`` (20 mm by default: the band the strokes sweep, widened by a pad's
radius and a rim, and rounded off 20 mm beyond the path's two ends) and, where the job gives
the workpiece's box (a mesh's bounds), the surface point under the tool lies in that box; the
material reaches :data:`PART_THICKNESS_M` beyond the surface along the axis. Anywhere else the
tool is in free space: no spring, the sensor reads its payload, bias and noise only. So the
approach from the arm's home, however far from the part, touches nothing, and nothing is
pressed against the surface along the plan's tool axis far out to the side of it (the surface
along a plan is not an infinite sheet). Along the plan the tool is located from where it last
touched, forward: the search moves on only while the tool presses.

The reading is the full wrench in the **sensor** frame, as a real wrist sensor gives it
(``[Fx, Fy, Fz, Tx, Ty, Tz]``, N and N·m, about the sensor origin):

- the contact: the spring pushes the tool back along its own axis at the TCP, towards the
  flange (``core.gravity.wrench_sensor_from_wrench_tool`` of ``[0, 0, -f, 0, 0, 0]``: with the
  sensor aligned with the tool, ``Fz = -f``, which an ATI Net F/T reads for a pressed tool);
- the payload the sensor truly carries, at the arm's current orientation: its weight and its
  bias (``core.gravity.wrench_sensor_from_payload``; the sensor's orientation is
  ``R_base_tcp · R_sensor_toolᵀ``, gravity ``[0, 0, -g]`` in the base frame);
- white noise on every axis and the force axes quantised.

With the default :class:`WristSensorConfig` (a massless payload, the sensor aligned with the
tool and at the TCP) the reading is ``-f`` on ``Fz`` plus noise, so the worker's default
:func:`app.worker.runner.axial_force_n` reads the contact force.

Fault drills (:class:`~drivers.base.FaultInjectable`): :meth:`SimCell.inject` arms a fault
now or ``after_s`` later on the cell's clock, :meth:`SimCell.clear` ends them all. A drill sets
the same knobs a test may set by hand (``surface_shift_m``, ``silent``, ``inject_nan``, the
arm's ``safety`` and ``connected``), or freezes the reading, slows the sensor or adds a force
spike to what it reads.

Seeded: the same configuration, seed and commands give the same readings. Sample times are the
cell's clock, which should be the worker's (a :class:`app.worker.loop.VirtualClock` in tests).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import get_args

import numpy as np
import numpy.typing as npt

from core.contact import spring_force
from core.gravity import (
    GRAVITY_BASE_M_PER_S2,
    Payload,
    R_base_sensor_from_pose_base_tcp,
    gravity_wrench_sensor,
    wrench_sensor_from_wrench_tool,
)
from core.job import locate_on_plan, plan_point_and_axis, rows_as_lists
from core.validation import Issue
from drivers.base import Device, FaultName, FloatArray, InjectedFault, RobotState
from drivers.sim.faults import FORCE_SPIKE_S, check_fault
from drivers.sim.robot import SimRobot, SimRobotConfig
from drivers.sim.sensor import SimForceSensor

__all__ = [
    "DEFAULT_SURFACE_MARGIN_M",
    "PART_THICKNESS_M",
    "SimCell",
    "SimCellConfig",
    "WristSensorConfig",
]

_NOISE_BLOCK = 4096
Pose6 = tuple[float, float, float, float, float, float]
DEFAULT_POSE: Pose6 = (0.4, -0.1, 0.3, 0.0, math.pi, 0.0)
_ZERO_POSE: Pose6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_FAULTS: tuple[FaultName, ...] = get_args(FaultName)
#: How far a job's simulated part reaches beyond its planned path, square to the tool axis, m:
#: the pad's radius and a rim of material around the strokes (module docstring).
DEFAULT_SURFACE_MARGIN_M = 0.02
#: How deep a job's simulated part is beyond its surface along the tool axis, m: deeper, the
#: tool has gone through it (at the default 5000 N/m this is 500 N, far above any cap).
PART_THICKNESS_M = 0.1
#: How far past a workpiece's box (a mesh's bounds) its surface still counts, m: rounding.
BOX_TOLERANCE_M = 0.001


@dataclass(frozen=True, eq=False)
class WristSensorConfig:
    """The simulated six-axis wrist sensor: where it sits, what it carries, how it reads.

    Attributes
    ----------
    payload : Payload
        What the sensor *truly* carries (sensor frame): its weight and bias are in every
        reading. Compensating with another payload than this one is a mis-calibration.
        Default: nothing (a massless tool, no bias).
    sensor_to_tool : six floats
        The tool frame (the TCP) in the sensor frame, m and rad (the cell file's
        ``sensor_to_tool_mm_rad``). The contact force acts at the TCP along the tool's z.
    noise_n, torque_noise_nm : float
        White noise (1σ) on each force axis (N) and each torque axis (N·m).
    quantisation_n : float
        Force resolution, N (0: none); torques are not quantised.
    rate_hz : float or None
        Output rate; the reading is held between samples. None: every cycle.
    """

    payload: Payload = field(default_factory=Payload)
    sensor_to_tool: Pose6 = _ZERO_POSE
    noise_n: float = 0.5
    torque_noise_nm: float = 0.0
    quantisation_n: float = 0.0
    rate_hz: float | None = None

    def validate(self) -> list[Issue]:
        """One issue per bad field (its own names: ``noise_n``); empty when valid."""
        errors = []
        for name in ("noise_n", "torque_noise_nm", "quantisation_n"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(Issue(name, f"must be ≥ 0 and finite (got {value})", value))
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            errors.append(Issue("rate_hz", f"must be positive (got {self.rate_hz})", self.rate_hz))
        pose = self.sensor_to_tool
        if len(pose) != 6 or not all(math.isfinite(x) for x in pose):
            errors.append(Issue("sensor_to_tool", f"must be six finite numbers (got {pose})", pose))
        return errors


@dataclass(frozen=True)
class SimCellConfig:
    """The simulated cell.

    Attributes
    ----------
    robot : SimRobotConfig
        The arm (rate, servo delay and lag; ``realtime`` makes it pace the loop itself).
    ke_n_per_m, de_n_s_per_m : float
        Surface stiffness and damping along the tool axis.
    plane_z_m : float
        Height of the flat plane used when no job surface is loaded, m.
    surface_margin_m : float
        How far a job's part reaches beyond the planned path, square to the tool axis, m
        (:data:`DEFAULT_SURFACE_MARGIN_M`).
    sensor : WristSensorConfig
        The force sensor: its mounting, its true payload, its noise.
    initial_pose : six floats
        Where the arm rests at the start, m and rad.
    seed : int
        Seeds the sensor noise.
    """

    robot: SimRobotConfig = field(default_factory=SimRobotConfig)
    ke_n_per_m: float = 5000.0
    de_n_s_per_m: float = 0.0
    plane_z_m: float = 0.0
    surface_margin_m: float = DEFAULT_SURFACE_MARGIN_M
    sensor: WristSensorConfig = field(default_factory=WristSensorConfig)
    initial_pose: Pose6 = DEFAULT_POSE
    seed: int = 0

    def validate(self) -> list[Issue]:
        """One issue per bad field, a nested config's under its name (``robot.rate_hz``,
        ``sensor.noise_n``); empty when valid."""
        errors = [m.prefixed("robot") for m in self.robot.validate()]
        ke, de = self.ke_n_per_m, self.de_n_s_per_m
        if not (math.isfinite(ke) and ke > 0):
            errors.append(Issue("ke_n_per_m", f"must be positive (got {ke})", ke))
        if not (math.isfinite(de) and de >= 0):
            errors.append(Issue("de_n_s_per_m", f"must be ≥ 0 and finite (got {de})", de))
        if not math.isfinite(self.plane_z_m):
            errors.append(
                Issue("plane_z_m", f"must be finite (got {self.plane_z_m})", self.plane_z_m)
            )
        margin = self.surface_margin_m
        if not (math.isfinite(margin) and margin > 0):
            errors.append(Issue("surface_margin_m", f"must be positive (got {margin})", margin))
        return errors + [m.prefixed("sensor") for m in self.sensor.validate()]


def _reading_rows(sensor: WristSensorConfig) -> list[tuple[float, float, float, float, float]]:
    """Per wrench axis ``(bias, ∂/∂g_x, ∂/∂g_y, ∂/∂g_z, ∂/∂f)``: the reading is linear in the
    gravity vector in the tool frame ``g_tool = R_base_tcpᵀ g`` and in the contact force ``f``.

    Worked out once with :mod:`core.gravity`, so that a cycle costs a few float operations
    instead of the ~100 µs the vectorised functions take per call.
    """
    s2t = np.asarray(sensor.sensor_to_tool, dtype=np.float64)
    # With the base frame put on the tool, R_base_sensor = R_sensor_toolᵀ and gravity e_j
    # gives column j of the map g_tool -> the payload's weight wrench in the sensor frame.
    R_tool_sensor = R_base_sensor_from_pose_base_tcp(np.zeros(6), s2t)
    weight = np.stack(
        [gravity_wrench_sensor(sensor.payload, R_tool_sensor, e) for e in np.eye(3)], axis=1
    )
    contact = wrench_sensor_from_wrench_tool(np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), s2t)
    bias = sensor.payload.bias_n
    return [
        (
            float(bias[i]),
            float(weight[i, 0]),
            float(weight[i, 1]),
            float(weight[i, 2]),
            float(contact[i]),
        )
        for i in range(6)
    ]


def _tool_axis(rx: float, ry: float, rz: float) -> tuple[float, float, float]:
    """The tool z axis in the base frame for a UR rotation vector (plain floats, per tick)."""
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    if theta < 1e-12:
        return 0.0, 0.0, 1.0
    kx, ky, kz = rx / theta, ry / theta, rz / theta
    s, c = math.sin(theta), math.cos(theta)
    v = 1.0 - c
    return kx * kz * v + ky * s, ky * kz * v - kx * s, c + kz * kz * v


def _gravity_in_tool(rx: float, ry: float, rz: float) -> tuple[float, float, float]:
    """Gravity in the tool frame, ``R_base_tcpᵀ g`` for an upright robot, m/s² (plain floats).

    ``g = [0, 0, -g]`` in the base frame, so this is ``-g`` times the bottom row of
    ``R_base_tcp`` (Rodrigues' formula, one row of it).
    """
    g_z = float(GRAVITY_BASE_M_PER_S2[2])
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    if theta < 1e-12:
        return 0.0, 0.0, g_z
    kx, ky, kz = rx / theta, ry / theta, rz / theta
    s, c = math.sin(theta), math.cos(theta)
    v = 1.0 - c
    return g_z * (kz * kx * v - ky * s), g_z * (kz * ky * v + kx * s), g_z * (c + kz * kz * v)


class _PathSurface:
    """The true surface along a planned path, over the part's footprint only.

    Depth along the axis at each sample, and the footprint rule (module docstring): a point is
    over the part when it lies within ``margin_m`` of the planned tool lines, measured square
    to the planned axis; the material reaches :data:`PART_THICKNESS_M` beyond the surface.
    Elsewhere the penetration is ``-inf``: free space, no spring.
    """

    def __init__(
        self,
        p_ref_m: FloatArray,
        axis: FloatArray,
        depth_m: FloatArray,
        margin_m: float,
        bounds_m: FloatArray | None = None,
    ) -> None:
        p = np.asarray(p_ref_m, dtype=np.float64)
        a = np.asarray(axis, dtype=np.float64)
        d = np.asarray(depth_m, dtype=np.float64)
        m = p.shape[0] if p.ndim == 2 else -1
        if m < 2 or p.shape != (m, 3) or a.shape != (m, 3) or d.shape != (m,):
            raise ValueError(
                f"p_ref_m, axis, depth_m must have shapes (m ≥ 2, 3), (m, 3), (m,); "
                f"got {p.shape}, {a.shape}, {d.shape}"
            )
        if not (np.isfinite(p).all() and np.isfinite(a).all() and np.isfinite(d).all()):
            raise ValueError("p_ref_m, axis and depth_m must be finite")
        a = a / np.linalg.norm(a, axis=1, keepdims=True)
        self._p: list[list[float]] = rows_as_lists(p)
        self._a: list[list[float]] = rows_as_lists(a)
        self._d: list[float] = rows_as_lists(d)
        self._j = 0
        self._margin2 = margin_m * margin_m
        # Nothing farther than this from every planned point is over the part and in it: a
        # box test that spares the search on every tick of a long approach through free space.
        reach = math.hypot(margin_m, float(np.abs(d).max()) + PART_THICKNESS_M)
        self._lo: list[float] = (p.min(axis=0) - reach).tolist()
        self._hi: list[float] = (p.max(axis=0) + reach).tolist()
        self._part: tuple[list[float], list[float]] | None = None
        if bounds_m is not None:
            b = np.asarray(bounds_m, dtype=np.float64)
            if b.shape != (2, 3) or not np.isfinite(b).all() or (b[0] > b[1]).any():
                raise ValueError(
                    f"bounds_m must be the part box's lowest and highest corner, (2, 3), "
                    f"finite, lowest ≤ highest; got {b.tolist()}"
                )
            self._part = ((b[0] - BOX_TOLERANCE_M).tolist(), (b[1] + BOX_TOLERANCE_M).tolist())

    def penetration(self, point: list[float], shift_m: float = 0.0) -> float:
        """Penetration of ``point`` (m, base frame) into the part, the surface moved
        ``shift_m`` towards the tool; ``-inf`` off the part."""
        lo, hi = self._lo, self._hi
        x, y, z = point[0], point[1], point[2]
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
            return -math.inf
        j, f = locate_on_plan(self._p, self._a, point, self._j, len(self._p) - 1)
        offset, lateral2, a = _offset_and_lateral2(self._p, self._a, point, j, f)
        if lateral2 > self._margin2:
            return -math.inf
        depth = self._d[j] if f == 0.0 else self._d[j] + f * (self._d[j + 1] - self._d[j])
        pen = offset - depth + shift_m
        if pen > PART_THICKNESS_M:
            return -math.inf  # through the part: the search stays where it was
        if pen > 0.0 and self._part is not None:
            # The surface point under the tool must lie on the part (within its box): past the
            # edge of a mesh the band around the path is air.
            plo, phi = self._part
            for i in range(3):
                q = point[i] - pen * a[i]
                if not plo[i] <= q <= phi[i]:
                    return -math.inf
        if pen > 0.0:
            # The tool moves forward along a job's plan only while it presses: the search
            # starts where it last touched, and a free-space approach that passes over later
            # samples does not move it on.
            self._j = j
        return pen


def _offset_and_lateral2(
    p: list[list[float]], axis: list[list[float]], point: list[float], j: int, f: float
) -> tuple[float, float, tuple[float, float, float]]:
    """The offset of ``point`` along the plan's tool axis at ``(j, f)`` (m), its squared
    distance from that tool line (m²) and that axis (unit), as
    :func:`core.job.offset_on_plan` (plain floats)."""
    (bx, by, bz), (ax, ay, az), norm = plan_point_and_axis(p, axis, j, f)
    ax, ay, az = ax / norm, ay / norm, az / norm
    dx, dy, dz = point[0] - bx, point[1] - by, point[2] - bz
    along = dx * ax + dy * ay + dz * az
    return along, max(dx * dx + dy * dy + dz * dz - along * along, 0.0), (ax, ay, az)


@dataclass
class _Drill:
    """A fault armed on the cell: it takes effect at ``due_s`` on the cell's clock."""

    fault: FaultName
    value: float | None
    after_s: float
    due_s: float
    active: bool = False


class SimCell(Device):
    """A simulated arm, spring surface and force sensor; the arm is this object's
    :class:`~drivers.base.Robot` interface, the sensor is :attr:`sensor`.

    Parameters
    ----------
    config : SimCellConfig
        Checked here: ValueError with its ``validate()`` messages.
    clock, sleep : callables
        The cell's time (sample times, and the arm's sleeping when ``robot.realtime``).

    Attributes
    ----------
    arm : SimRobot
        The simulated arm: its knobs (``safety``, ``connected``, ``program_running``,
        ``move_to``) are the tests' way to a protective stop or a lost link.
    sensor : SimForceSensor
        Hand it to the worker as the force sensor. It reads the full wrench in the sensor
        frame: contact, the true payload at the current orientation, noise (module docstring).
    surface_shift_m : float
        Knob: the surface moves this far towards the tool along its axis (a bump, a badly
        clamped part): the penetration grows by it.
    silent : bool
        Knob: the sensor stops sending (a dead cable).
    inject_nan : bool
        Knob: the sensor sends non-finite readings.
    status_word : int
        Knob: the status the sensor reports with every sample.
    force_true_n, penetration_m : float
        The spring's true force along the tool axis and the penetration, last cycle.
    paces_itself : bool
        ``robot.realtime``: :meth:`wait_cycle` sleeps to the cycle's deadline (a fixed grid,
        :class:`~drivers.sim.robot.SimRobotConfig`), so the worker leaves the pacing to it.

    It is a :class:`~drivers.base.FaultInjectable`: :meth:`inject`, :meth:`clear`,
    :meth:`injected` (the faults' values and bounds: :mod:`drivers.sim.faults`).
    """

    def __init__(
        self,
        config: SimCellConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.config = config if config is not None else SimCellConfig()
        errors = self.config.validate()
        if errors:
            raise ValueError("; ".join(errors))
        self._clock = clock
        self.arm = SimRobot(self.config.robot, self.config.initial_pose, clock, sleep)
        self.sensor = SimForceSensor()
        self.rate_hz: float = self.arm.rate_hz
        self.paces_itself: bool = bool(self.config.robot.realtime)
        self._dt = 1.0 / self.rate_hz
        sensor = self.config.sensor
        self._rows = _reading_rows(sensor)
        # A weightless payload (the default) reads no gravity: the turn of the arm need not be
        # worked out each cycle. Only when dropping the terms cannot change a bit: every weight
        # coefficient exactly zero and no bias -0.0 (to which a +0.0 product would add).
        self._weightless = all(
            wx == 0.0 and wy == 0.0 and wz == 0.0 and math.copysign(1.0, b) > 0.0
            for b, wx, wy, wz, _ in self._rows
        )
        self._contact_rows = [(b, wf) for b, _, _, _, wf in self._rows]
        self._sigma = (sensor.noise_n,) * 3 + (sensor.torque_noise_nm,) * 3
        rate = sensor.rate_hz
        self._hold = 1 if rate is None else max(round(self.rate_hz / rate), 1)
        self._rng = np.random.default_rng(self.config.seed)
        self._noise: list[list[float]] = []
        self._surface: _PathSurface | None = None
        self._clear_when_free = False
        self._prev_pen = 0.0
        self._cycle = 0
        self.surface_shift_m = 0.0
        self.silent = False
        self.inject_nan = False
        self.status_word = 0
        self.force_true_n = 0.0
        self.penetration_m = -math.inf
        self._drills: dict[FaultName, _Drill] = {}
        self._waiting = 0  # drills not yet in effect: their times are checked only while any are
        self._last_wrench: list[float] | None = None
        self._freeze = False
        self._frozen: list[float] | None = None
        self._slow_hz: float | None = None
        self._slow_phase = 0.0
        self._spike_n = 0.0
        self._spike_until_s = -math.inf

    # -- the surface -------------------------------------------------------------------------

    def load_job_surface(self, p_ref_m: FloatArray, axis: FloatArray, depth_m: FloatArray) -> None:
        """Use the true surface along a job's plan (one depth per planned sample, m)."""
        self.use_job_surface(self.prepare_job_surface(p_ref_m, axis, depth_m))

    def prepare_job_surface(
        self,
        p_ref_m: FloatArray,
        axis: FloatArray,
        depth_m: FloatArray,
        bounds_m: FloatArray | None = None,
    ) -> object:
        """Build a job's surface without using it: the worker builds it on its preparation
        thread (tens of ms for a minute of plan) and swaps it in within a tick
        (:meth:`use_job_surface`)."""
        return _PathSurface(p_ref_m, axis, depth_m, self.config.surface_margin_m, bounds_m)

    def use_job_surface(self, prepared: object) -> None:
        """Swap in a surface from :meth:`prepare_job_surface`."""
        if not isinstance(prepared, _PathSurface):
            raise TypeError("use_job_surface: not a prepared job surface")
        self._surface = prepared
        self._clear_when_free = False
        self._prev_pen = 0.0
        # Each job's noise and sample phase start from the seed: its readings do not depend on
        # how long the cell idled before it, so a served job and the offline run of it
        # (app.sim.runner) read the same.
        self._rng = np.random.default_rng(self.config.seed)
        self._noise = []
        self._cycle = 0

    def clear_surface(self) -> None:
        """The job's part is gone, back to the flat plane: now if the tool is off it, else on
        the first cycle it is (a tool a protective stop left pressed into the part still
        presses, until it is jogged away)."""
        if self._surface is not None and self.penetration_m > 0.0:
            self._clear_when_free = True
        else:
            self._drop_surface()

    def _drop_surface(self) -> None:
        self._surface = None
        self._clear_when_free = False
        self._prev_pen = 0.0

    def _penetration(self, pose: Pose6) -> float:
        """The penetration this cycle, the knob's ``surface_shift_m`` included (m)."""
        if self._surface is not None:
            return self._surface.penetration([pose[0], pose[1], pose[2]], self.surface_shift_m)
        _, _, az = _tool_axis(pose[3], pose[4], pose[5])
        if az > -1e-6:
            return -math.inf  # the tool does not point down into the plane
        return (pose[2] - self.config.plane_z_m) / az + self.surface_shift_m

    def _next_noise(self) -> list[float]:
        if not self._noise:
            if any(self._sigma):
                block = self._rng.normal(0.0, 1.0, (_NOISE_BLOCK, 6)) * np.array(self._sigma)
            else:
                block = np.zeros((1, 6))
            self._noise = block.tolist()[::-1]
        return self._noise.pop()

    def _sense(self) -> None:
        """The physics of one cycle, after the arm has moved: spring, then the sensor."""
        now = self._clock()
        if self._waiting:
            self._take_due(now)
        pose = self.arm.pose_floats()
        cfg = self.config
        pen = self._penetration(pose)
        if self._clear_when_free and not pen > 0.0:
            self._drop_surface()
            pen = self._penetration(pose)
        rate = (pen - self._prev_pen) / self._dt if math.isfinite(self._prev_pen) else 0.0
        self._prev_pen = pen
        self.penetration_m = pen
        f = spring_force(pen, rate, cfg.ke_n_per_m, cfg.de_n_s_per_m) if math.isfinite(pen) else 0.0
        self.force_true_n = f
        self._cycle += 1
        if not self._sample_due() or self.silent:
            return
        if self._frozen is not None:
            wrench = self._frozen
        else:
            if self._spike_n and now >= self._spike_until_s:
                self._spike_n = 0.0
            wrench = self._reading(pose, f + self._spike_n)
            if self._freeze:
                self._frozen = wrench
        self._last_wrench = wrench
        if self.inject_nan:
            wrench = [math.nan] * 6
        self.sensor.push(wrench, now, self.status_word)

    def _sample_due(self) -> bool:
        if self._slow_hz is None:
            return (self._cycle - 1) % self._hold == 0
        # A drill's slower rate, exact on average whatever its ratio to the cycle rate.
        self._slow_phase += self._slow_hz * self._dt
        if self._slow_phase < 1.0:
            return False
        self._slow_phase -= 1.0
        return True

    def _reading(self, pose: Pose6, f: float) -> list[float]:
        """The wrist sensor's wrench for a contact force ``f`` along the tool axis."""
        if self._weightless:
            wrench = [
                b + wf * f + e
                for (b, wf), e in zip(self._contact_rows, self._next_noise(), strict=True)
            ]
        else:
            wrench = self._weighed(pose, f)
        q = self.config.sensor.quantisation_n
        if q > 0:
            for i in range(3):
                wrench[i] = round(wrench[i] / q) * q
        return wrench

    def _weighed(self, pose: Pose6, f: float) -> list[float]:
        """The reading with the payload's weight at the arm's orientation, before rounding."""
        gx, gy, gz = _gravity_in_tool(pose[3], pose[4], pose[5])
        return [
            b + wx * gx + wy * gy + wz * gz + wf * f + e
            for (b, wx, wy, wz, wf), e in zip(self._rows, self._next_noise(), strict=True)
        ]

    # -- fault drills (FaultInjectable) ----------------------------------------------------------

    def inject(
        self, fault: FaultName, value: float | None = None, after_s: float | None = None
    ) -> None:
        """Arm ``fault`` (its meaning and value: :class:`~drivers.base.FaultInjectable`, SI)
        ``after_s`` from now on the cell's clock (default: now). Re-injecting a fault replaces
        it (its effect ends until the new one is due).

        Raises
        ------
        ValueError
            ``"field: reason"``: an unknown fault, a value it does not take or out of its
            range (:data:`drivers.sim.faults.FAULTS`), a rate not below the sensor's own, a
            delay out of range. Nothing changes then.
        """
        check_fault(fault, value, after_s)
        if fault == "sensor_rate" and value is not None:
            rate = self.rate_hz / self._hold
            if not value < rate:
                raise ValueError(f"value: {value:g} Hz is not below the sensor's {rate:g} Hz")
        now = self._clock()
        previous = self._drills.pop(fault, None)
        if previous is not None:
            self._waiting -= not previous.active
            self._set(fault, None, False, now)
        delay = 0.0 if after_s is None else float(after_s)
        number = None if value is None else float(value)
        self._drills[fault] = _Drill(fault, number, delay, now + delay)
        self._waiting += 1
        self._take_due(now)

    def clear(self) -> None:
        """End every drill and put every knob a drill sets back to healthy (a protective stop
        released, the link up); the arm stays where it is and nothing moves by itself."""
        now = self._clock()
        self._drills.clear()
        self._waiting = 0
        for fault in _FAULTS:
            self._set(fault, None, False, now)
        self.sensor.clear_faults()

    def injected(self) -> list[InjectedFault]:
        return [InjectedFault(d.fault, d.value, d.after_s, d.active) for d in self._drills.values()]

    def _take_due(self, now: float) -> None:
        for drill in self._drills.values():
            if not drill.active and now >= drill.due_s:
                drill.active = True
                self._waiting -= 1
                self._set(drill.fault, drill.value, True, now)

    def _set(self, fault: FaultName, value: float | None, on: bool, now: float) -> None:
        """Turn one fault's effect on (with its value) or off."""
        if fault == "sensor_frozen":
            self._freeze = on
            self._frozen = self._last_wrench if on else None
        elif fault == "sensor_silent":
            self.silent = on
        elif fault == "sensor_nan":
            self.inject_nan = on
        elif fault == "sensor_rate":
            self._slow_hz = value if on else None
            self._slow_phase = 0.0
        elif fault == "force_spike":
            self._spike_n = value if on and value is not None else 0.0
            self._spike_until_s = now + FORCE_SPIKE_S
        elif fault == "surface_shift":
            self.surface_shift_m = value if on and value is not None else 0.0
        elif fault == "protective_stop":
            self.arm.safety = "protective_stop" if on else "normal"
        elif fault == "link_lost":
            self.arm.connected = not on

    # -- Robot -------------------------------------------------------------------------------

    def connect(self) -> None:
        self.arm.connect()

    def close(self) -> None:
        self.arm.close()

    def state(self) -> RobotState:
        return self.arm.state()

    def start_cycle(self) -> None:
        self.arm.start_cycle()

    def wait_cycle(self) -> None:
        self.arm.wait_cycle()
        self._sense()

    def keepalive(self) -> None:
        self.arm.keepalive()

    def servo(self, pose_base_tcp: FloatArray) -> None:
        self.arm.servo(pose_base_tcp)

    def stop(self) -> None:
        self.arm.stop()

    def freedrive(self, on: bool) -> None:
        self.arm.freedrive(on)

    def move_to(self, pose_base_tcp: npt.ArrayLike) -> None:
        """The arm pushed there (by hand in freedrive, say)."""
        self.arm.move_to(pose_base_tcp)
