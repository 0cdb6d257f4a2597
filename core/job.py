"""The phases of a polishing job, tick by tick, shared by the simulator and the worker.

``approach → contact → ramp → polish → retract → done`` (or ``failed``):

approach
    Free-space move from where the tool is to a standoff point above the first planned pose,
    along the planned tool axis: at ``transfer_speed_m_per_s`` while farther than
    ``transfer_clearance_m`` from that point (accelerating and braking at
    :data:`TRANSFER_ACCEL_M_PER_S2`), then at ``approach_speed_m_per_s``. A job that starts
    at the robot's home a metre away crossed it at the approach speed before (10 mm/s: two
    minutes); the last centimetres, where a mis-placed part would be met, are as slow as ever.
contact
    Guarded move along the tool axis at ``contact_speed_m_per_s`` (≤ 10 mm/s) until the
    measured force passes ``contact_threshold_n``; past ``max_search_m`` without contact the
    job fails.
ramp
    The force controller takes over at the contact offset (bumpless) and the desired force
    rises from the force at contact to the recipe's along a half-cosine in ``ramp_s`` (zero
    rate at both ends, so no step for the controller to overshoot on). The tool does not move
    on until the force is within ``ramp_tolerance`` of the desired (on a soft part the depth
    takes longer than the ramp); past ``ramp_timeout_s`` the job fails.
polish
    The planned trajectory runs, one sample a tick, the controller holding the force.
retract
    The desired force falls to zero in ``ramp_down_s``, then the tool withdraws
    ``retract_m`` along the axis at ``retract_speed_m_per_s``.

:class:`JobSequencer` owns none of the devices: each tick it takes the measured force and the
actual TCP position and returns the commanded TCP position (orientation is the planned one)
with the phase and the desired force. SI units, base frame; the controller is any
:class:`core.control.ForceController`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from core.control import AxisInput, ForceController
from core.profile import positive_number_error
from core.validation import Issue, as_issue

FloatArray = npt.NDArray[np.float64]

PHASE_APPROACH = "approach"
PHASE_CONTACT = "contact"
PHASE_RAMP = "ramp"
PHASE_POLISH = "polish"
PHASE_RETRACT = "retract"
PHASE_DONE = "done"
PHASE_FAILED = "failed"

# Bounds on every time a recipe lets the tool stay in contact without moving along the path, or
# creep towards or away from it: past them a recipe is a typing slip (a ramp of 1e9 s), not a
# process, and the job would sit at one spot for as long as they allow.
#: Longest force ramp, up or down, s (``ramp_s``, ``ramp_down_s``).
MAX_RAMP_S = 10.0
#: Longest time in the ramp phase, the ramp itself included, s (``ramp_timeout_s``).
MAX_RAMP_TIMEOUT_S = 30.0
#: Longest guarded contact search, ``max_search_m / contact_speed_m_per_s``, s.
MAX_CONTACT_SEARCH_S = 60.0
#: Longest search distance past the standoff point and the longest standoff, m.
MAX_SEARCH_M = 0.1
MAX_STANDOFF_M = 0.1
#: Longest confirmation of a contact (the tool presses on while it waits), s.
MAX_CONTACT_CONFIRM_S = 0.5
#: Shortest retract: less leaves the tool touching the part where the force reached zero, m.
MIN_RETRACT_M = 0.001
#: Longest retract, ``retract_m / retract_speed_m_per_s``, s.
MAX_RETRACT_S = 60.0
#: Fastest free-space transfer towards the part, m/s, and the acceleration to and from it.
MAX_TRANSFER_SPEED_M_PER_S = 0.25
TRANSFER_ACCEL_M_PER_S2 = 0.5
#: Widest slow zone before the standoff point, m.
MAX_TRANSFER_CLEARANCE_M = 0.2


@dataclass(frozen=True)
class JobRecipe:
    """How a job presses and moves, SI units.

    Attributes
    ----------
    force_n : float
        Desired contact force in the polish phase.
    contact_threshold_n : float
        Force that ends the guarded contact move, once it has held ``contact_confirm_s``: one
        noisy reading over the threshold is not a contact (3σ of 0.5 N noise is crossed every
        few hundred ticks, three ticks running about once in 10⁹).
    """

    force_n: float
    contact_threshold_n: float = 1.5
    contact_confirm_s: float = 0.006
    approach_speed_m_per_s: float = 0.05
    transfer_speed_m_per_s: float = 0.1
    transfer_clearance_m: float = 0.02
    standoff_m: float = 0.005
    contact_speed_m_per_s: float = 0.008
    max_search_m: float = 0.03
    ramp_s: float = 1.0
    ramp_tolerance: float = 0.05
    ramp_timeout_s: float = 10.0
    ramp_down_s: float = 0.5
    retract_m: float = 0.02
    retract_speed_m_per_s: float = 0.02

    def validate(self) -> list[Issue]:
        """One issue per problem, on the fields it concerns; empty when valid."""
        errors: list[Issue] = []
        for name in (
            "force_n",
            "contact_threshold_n",
            "approach_speed_m_per_s",
            "contact_speed_m_per_s",
            "max_search_m",
            "ramp_s",
            "ramp_tolerance",
            "ramp_timeout_s",
            "ramp_down_s",
            "contact_confirm_s",
            "retract_speed_m_per_s",
            "transfer_speed_m_per_s",
        ):
            message = positive_number_error(name, getattr(self, name))
            if message is not None:
                errors.append(as_issue(message))
        value = self.standoff_m
        if not (math.isfinite(value) and value >= 0):
            errors.append(Issue("standoff_m", f"must be ≥ 0 and finite (got {value})", value))
        value = self.transfer_clearance_m
        if not (math.isfinite(value) and 0 <= value <= MAX_TRANSFER_CLEARANCE_M):
            errors.append(
                Issue(
                    "transfer_clearance_m",
                    f"must be 0 to {MAX_TRANSFER_CLEARANCE_M:g} m (got {value})",
                    value,
                )
            )
        if self.transfer_speed_m_per_s > MAX_TRANSFER_SPEED_M_PER_S:
            errors.append(
                Issue(
                    "transfer_speed_m_per_s",
                    f"at most {MAX_TRANSFER_SPEED_M_PER_S:g} m/s "
                    f"(got {self.transfer_speed_m_per_s:g})",
                    self.transfer_speed_m_per_s,
                )
            )
        value = self.retract_m
        if not (math.isfinite(value) and value >= MIN_RETRACT_M):
            errors.append(
                Issue(
                    "retract_m",
                    f"must be at least {MIN_RETRACT_M:g} m, or the tool stays on the part "
                    f"(got {value})",
                    value,
                )
            )
        if self.contact_speed_m_per_s > 0.010:
            errors.append(
                Issue(
                    "contact_speed_m_per_s",
                    f"at most 0.010 m/s for a guarded contact (got {self.contact_speed_m_per_s:g})",
                    self.contact_speed_m_per_s,
                )
            )
        if not errors:
            errors.extend(self._dwell_errors())
        if not errors and self.contact_threshold_n >= self.force_n:
            errors.append(
                Issue(
                    "contact_threshold_n",
                    f"{self.contact_threshold_n:g} N must be below force_n {self.force_n:g} N",
                    self.contact_threshold_n,
                )
            )
        return errors

    def _dwell_errors(self) -> list[Issue]:
        """The bounds on time spent at one spot or creeping (the module's ``MAX_*``)."""
        errors = []
        for name, most, unit in (
            ("ramp_s", MAX_RAMP_S, "s"),
            ("ramp_down_s", MAX_RAMP_S, "s"),
            ("ramp_timeout_s", MAX_RAMP_TIMEOUT_S, "s"),
            ("contact_confirm_s", MAX_CONTACT_CONFIRM_S, "s"),
            ("max_search_m", MAX_SEARCH_M, "m"),
            ("standoff_m", MAX_STANDOFF_M, "m"),
        ):
            value = getattr(self, name)
            if value > most:
                errors.append(Issue(name, f"at most {most:g} {unit} (got {value:g})", value))
        if not 0 < self.ramp_tolerance < 1:
            errors.append(
                Issue(
                    "ramp_tolerance",
                    f"must be between 0 and 1 (got {self.ramp_tolerance:g})",
                    self.ramp_tolerance,
                )
            )
        search_s = self.max_search_m / self.contact_speed_m_per_s
        if search_s > MAX_CONTACT_SEARCH_S:
            errors.append(
                Issue(
                    "contact_speed_m_per_s",
                    f"{self.contact_speed_m_per_s:g} m/s searches {self.max_search_m:g} m in "
                    f"{search_s:.3g} s, more than {MAX_CONTACT_SEARCH_S:g} s",
                    self.contact_speed_m_per_s,
                )
            )
        retract_s = self.retract_m / self.retract_speed_m_per_s
        if retract_s > MAX_RETRACT_S:
            errors.append(
                Issue(
                    "retract_speed_m_per_s",
                    f"{self.retract_speed_m_per_s:g} m/s retracts {self.retract_m:g} m in "
                    f"{retract_s:.3g} s, more than {MAX_RETRACT_S:g} s",
                    self.retract_speed_m_per_s,
                )
            )
        return errors


@dataclass
class JobCommand:
    """What the sequencer wants this tick (one instance, reused)."""

    p_cmd_m: FloatArray
    phase: str
    force_desired_n: float
    index: int
    offset_m: float
    fault: str = ""
    #: ``p_cmd_m`` as three floats, set with it by every step that returns a command.
    p_cmd_xyz: tuple[float, float, float] = (math.nan, math.nan, math.nan)


class JobSequencer:
    """Runs one job over a planned trajectory sampled at the control rate.

    Parameters
    ----------
    p_ref_m : array, shape (m, 3)
        Planned TCP positions, one per control tick.
    axis : array, shape (m, 3)
        Planned tool axes (unit, into the surface).
    sample_time_s : float
    recipe : JobRecipe
    controller : ForceController
    p_start_m : array, shape (3,)
        Where the tool is when the job starts.
    servo_lag_s : float
        The robot's first-order servo lag, if known (the cell configuration's). A lag makes
        the tool cut corners; on a path that turns about an axis square to the tool axis that
        is a depth error the force loop would see only after the fact. The plan is run
        through the lag once here and the command pre-compensated by what it predicts. A
        pure transport delay only shifts the motion in time and needs nothing.
    recipe_checked : bool
        The caller has run ``recipe.validate()`` and refused on its errors (the worker's
        JobRun does, to report them with the plan's): the check is not run a second time.
    """

    def __init__(
        self,
        p_ref_m: FloatArray,
        axis: FloatArray,
        sample_time_s: float,
        recipe: JobRecipe,
        controller: ForceController,
        p_start_m: FloatArray,
        servo_lag_s: float = 0.0,
        *,
        recipe_checked: bool = False,
    ) -> None:
        errors = [] if recipe_checked else recipe.validate()
        if errors:
            raise ValueError("; ".join(errors))
        p = np.asarray(p_ref_m, dtype=np.float64)
        a = np.asarray(axis, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or a.shape != p.shape or p.shape[0] < 2:
            raise ValueError(
                f"p_ref_m and axis must have shape (m ≥ 2, 3), got {p.shape}, {a.shape}"
            )
        if not (np.isfinite(p).all() and np.isfinite(a).all()):
            raise ValueError("p_ref_m and axis must be finite")
        self.p_ref = p
        self.axis = a / np.linalg.norm(a, axis=1, keepdims=True)
        # Plain-float copies for the per-tick geometry (see locate_on_plan).
        self._p_list: list[list[float]] = rows_as_lists(p)
        self._a_list: list[list[float]] = rows_as_lists(self.axis)
        #: The same rows for readers outside (the worker's safety input, its telemetry row).
        self.p_rows = self._p_list
        self.axis_rows = self._a_list
        self._last_point: list[float] | None = None
        self._last_f = 0.0
        # The reference's own rate along its tool axis: what ABBIFC's corrector feeds forward.
        dp = np.diff(p, axis=0, append=p[-1:])
        self.ref_rate = np.einsum("ij,ij->i", dp, self.axis) / sample_time_s
        self.dt = sample_time_s
        if not (math.isfinite(servo_lag_s) and servo_lag_s >= 0):
            raise ValueError(f"servo_lag_s: must be ≥ 0 and finite (got {servo_lag_s})")
        self.corner = _corner_cutting(
            p, self.axis, sample_time_s, servo_lag_s, self._p_list, self._a_list
        )
        # The per-tick reads of these, as plain floats.
        self._ref_rate: list[float] = self.ref_rate.tolist()
        self._corner: list[float] = self.corner.tolist()
        self._m = int(p.shape[0])
        self.recipe = recipe
        self.ctrl = controller
        self.inp = AxisInput()
        self.phase = PHASE_APPROACH
        self.k = 0
        self.j = 0  # the planned sample nearest the actual tool (it trails k by the servo lag)
        self.offset = -recipe.standoff_m
        self.phase_time = 0.0
        self.fd = 0.0
        self.f_start = 0.0
        self.retract_from = 0.0
        #: The offset along the tool axis where the guarded move found contact, m (NaN before).
        self.contact_offset_m = math.nan
        # The retract phase's force ramp-down: from the recipe's force over its ramp_down_s,
        # unless request_stop began it elsewhere.
        self.fd_ramp_down_from = recipe.force_n
        self.ramp_down_s = recipe.ramp_down_s
        self.above_s = 0.0
        self.start = np.asarray(p_start_m, dtype=np.float64).copy()
        self.standoff = p[0] - recipe.standoff_m * self.axis[0]
        self._transfer_v = 0.0
        self.cmd = JobCommand(self.start.copy(), self.phase, 0.0, 0, self.offset)

    def track(self, p_actual_m: FloatArray) -> tuple[int, float]:
        """Where the actual tool is along the plan: ``(j, f)``, ``j ≤ k`` (see
        :func:`locate_on_plan`).

        The robot trails the command by its servo delay: on a path whose tool axis is not
        square to the motion, comparing the tool with sample ``k`` would read that lag as an
        offset along the axis. ``j`` only moves forward. The simulator asks for the same
        point the sequencer then steps with: the answer is kept for it.
        """
        return self._track(p_actual_m.tolist())

    def _track(self, point: list[float]) -> tuple[int, float]:
        if point != self._last_point:
            self.j, self._last_f = locate_on_plan(self._p_list, self._a_list, point, self.j, self.k)
            self._last_point = point
        return self.j, self._last_f

    def actual_offset(self, p_actual_m: FloatArray) -> float:
        """The actual tool's offset along the tool axis from the plan where it really is, m."""
        return self._actual_offset(p_actual_m.tolist())

    def _actual_offset(self, point: list[float]) -> float:
        # offset_on_plan inlined (the same arithmetic): it runs every tick in contact.
        j, f = self._track(point)
        pj, aj = self._p_list[j], self._a_list[j]
        if f == 0.0:
            bx, by, bz = pj[0], pj[1], pj[2]
            ax, ay, az = aj[0], aj[1], aj[2]
            norm = 1.0
        else:
            pn, an = self._p_list[j + 1], self._a_list[j + 1]
            ax = aj[0] + f * (an[0] - aj[0])
            ay = aj[1] + f * (an[1] - aj[1])
            az = aj[2] + f * (an[2] - aj[2])
            bx = pj[0] + f * (pn[0] - pj[0])
            by = pj[1] + f * (pn[1] - pj[1])
            bz = pj[2] + f * (pn[2] - pj[2])
            norm = math.sqrt(ax * ax + ay * ay + az * az)
        return ((point[0] - bx) * ax + (point[1] - by) * ay + (point[2] - bz) * az) / norm

    @property
    def finished(self) -> bool:
        return self.phase in (PHASE_DONE, PHASE_FAILED)

    def _approach_speed(self, dist_m: float) -> float:
        """This tick's free-space speed, ``dist_m`` from the standoff point (module docstring):
        never below the approach speed, at most the transfer speed, braking so as to be at the
        approach speed where the slow zone begins."""
        r = self.recipe
        slow = r.approach_speed_m_per_s
        fast = max(r.transfer_speed_m_per_s, slow)
        far = dist_m - r.transfer_clearance_m
        brake = slow if far <= 0 else math.sqrt(slow * slow + 2 * TRANSFER_ACCEL_M_PER_S2 * far)
        speed = min(fast, brake, self._transfer_v + TRANSFER_ACCEL_M_PER_S2 * self.dt)
        self._transfer_v = max(speed, slow)
        return self._transfer_v

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_time = 0.0

    def request_stop(self) -> None:
        """End the job early the gentle way (an operator's stop), from the next :meth:`step`.

        In ramp or polish the desired force falls from where it is now to zero in the recipe's
        ``ramp_down_s``, then the tool withdraws ``retract_m``: the retract phase, begun here.
        In the guarded contact move there is no force to ramp down: the tool withdraws at
        once. In the free-space approach nothing touches: the job is done where the tool is.
        Finished or already retracting: nothing changes.
        """
        if self.finished or self.phase == PHASE_RETRACT:
            return
        if self.phase == PHASE_APPROACH:
            self._enter(PHASE_DONE)
            self.cmd.phase = PHASE_DONE
            return
        pressing = self.phase in (PHASE_RAMP, PHASE_POLISH)
        self.fd_ramp_down_from = self.fd if pressing else 0.0
        self.ramp_down_s = self.recipe.ramp_down_s if pressing else 0.0
        self.retract_from = self.offset
        self._enter(PHASE_RETRACT)

    def _fail(self, reason: str) -> JobCommand:
        self._enter(PHASE_FAILED)
        self.cmd.fault = reason
        self.cmd.phase = PHASE_FAILED
        return self.cmd

    def step(self, force_measured_n: float, p_actual_m: FloatArray) -> JobCommand:
        """One tick: measured force (N, compressive positive) and actual TCP position (m).

        Plain floats throughout (the plan's rows as lists, made once here at construction):
        numpy's per-call overhead on 3-vectors would cost more than the arithmetic, every
        tick. The same operations in the same order as numpy's on the rows: the same bits.
        """
        r = self.recipe
        cmd = self.cmd
        phase = self.phase
        if phase in (PHASE_DONE, PHASE_FAILED):
            return cmd
        point = p_actual_m.tolist() if isinstance(p_actual_m, np.ndarray) else list(p_actual_m)
        if not (math.isfinite(force_measured_n) and all(map(math.isfinite, point))):
            return self._fail("non-finite force or position")
        dt = self.dt
        self.phase_time += dt
        if phase == PHASE_APPROACH:
            p_cmd = cmd.p_cmd_m
            cx, cy, cz = p_cmd.tolist()
            sx, sy, sz = self.standoff.tolist()
            tx, ty, tz = sx - cx, sy - cy, sz - cz
            dist = math.sqrt(tx * tx + ty * ty + tz * tz)
            step = self._approach_speed(dist) * dt
            if dist <= step:
                p_cmd[0], p_cmd[1], p_cmd[2] = sx, sy, sz
                self._enter(PHASE_CONTACT)
                self.above_s = 0.0
            else:
                s = step / dist
                p_cmd[0], p_cmd[1], p_cmd[2] = cx + tx * s, cy + ty * s, cz + tz * s
            # The same confirmation as the guarded contact: one noisy reading is not a contact.
            self.above_s = self.above_s + dt if force_measured_n > r.contact_threshold_n else 0.0
            if self.above_s >= r.contact_confirm_s - 1e-12:
                return self._fail("contact during the free-space approach")
        elif phase == PHASE_CONTACT:
            self.above_s = self.above_s + dt if force_measured_n > r.contact_threshold_n else 0.0
            if self.above_s >= r.contact_confirm_s - 1e-12:
                actual_offset = self._actual_offset(point)
                self.ctrl.reset(dt, actual_offset)
                self.offset = actual_offset
                self.contact_offset_m = actual_offset
                self.f_start = force_measured_n
                self._enter(PHASE_RAMP)
            else:
                self.offset += r.contact_speed_m_per_s * dt
                if self.offset > r.max_search_m:
                    return self._fail(f"no contact within {r.max_search_m * 1e3:.0f} mm")
        phase = self.phase
        if phase in (PHASE_RAMP, PHASE_POLISH) or (
            phase == PHASE_RETRACT and self.phase_time <= self.ramp_down_s
        ):
            if phase == PHASE_RAMP:
                x = min(self.phase_time / r.ramp_s, 1.0)
                self.fd = self.f_start + (r.force_n - self.f_start) * 0.5 * (
                    1 - math.cos(math.pi * x)
                )
            elif phase == PHASE_POLISH:
                self.fd = r.force_n
            else:
                x = min(self.phase_time / self.ramp_down_s, 1.0)
                self.fd = self.fd_ramp_down_from * 0.5 * (1 + math.cos(math.pi * x))
            inp = self.inp
            inp.force_measured_n = force_measured_n
            inp.force_desired_n = self.fd
            inp.ref_velocity_m_per_s = self._ref_rate[self.k] if phase == PHASE_POLISH else 0.0
            inp.actual_offset_m = self._actual_offset(point)
            ctrl = self.ctrl
            self.offset = ctrl.step(inp)
            if ctrl.faulted:
                return self._fail(f"controller: {ctrl.fault_reason}")
            if phase == PHASE_RAMP and self.phase_time >= r.ramp_s:
                if abs(force_measured_n - r.force_n) <= r.ramp_tolerance * r.force_n:
                    self._enter(PHASE_POLISH)
                elif self.phase_time >= r.ramp_timeout_s:
                    return self._fail(
                        f"force {force_measured_n:.1f} N not within "
                        f"{r.ramp_tolerance * 100:.0f} % of {r.force_n:g} N after "
                        f"{r.ramp_timeout_s:g} s"
                    )
            elif phase == PHASE_POLISH:
                if self.k + 1 >= self._m:
                    self.retract_from = self.offset
                    self._enter(PHASE_RETRACT)
                else:
                    self.k += 1
        elif phase == PHASE_RETRACT:
            self.fd = 0.0
            self.offset -= r.retract_speed_m_per_s * dt
            if self.offset <= self.retract_from - r.retract_m:
                self._enter(PHASE_DONE)
        phase = self.phase
        k = self.k
        p_cmd = cmd.p_cmd_m
        if phase != PHASE_APPROACH:
            # Entering contact this tick lands exactly on the standoff point, offset -standoff.
            # In polish the command is pre-compensated for the lag's corner cutting.
            s = self.offset - (self._corner[k] if phase == PHASE_POLISH else 0.0)
            pk, ak = self._p_list[k], self._a_list[k]
            p_cmd[0] = px = pk[0] + s * ak[0]
            p_cmd[1] = py = pk[1] + s * ak[1]
            p_cmd[2] = pz = pk[2] + s * ak[2]
        else:
            px, py, pz = p_cmd.tolist()
        cmd.phase = phase
        cmd.force_desired_n = self.fd if phase in (PHASE_RAMP, PHASE_POLISH, PHASE_RETRACT) else 0.0
        cmd.index = k
        cmd.offset_m = self.offset
        cmd.p_cmd_xyz = (px, py, pz)
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            return self._fail("non-finite command")
        return cmd


ROWS_PER_CONVERSION = 1024


def rows_as_lists(a: npt.ArrayLike) -> list[Any]:
    """``np.asarray(a).tolist()`` in slices of :data:`ROWS_PER_CONVERSION` rows.

    One ``tolist()`` of a 30,000-row plan holds the GIL for 4–13 ms in one C call; a job's
    plan is converted on a helper thread while the control loop runs, and a loop that cannot
    get the GIL back for that long overruns. Slices let the interpreter switch threads
    between them (every 0.5 ms while the worker runs).
    """
    arr = np.asarray(a)
    out: list[Any] = []
    for start in range(0, arr.shape[0], ROWS_PER_CONVERSION):
        out.extend(arr[start : start + ROWS_PER_CONVERSION].tolist())
    return out


def locate_on_plan(
    p: Sequence[Sequence[float]],
    axis: Sequence[Sequence[float]],
    point: Sequence[float],
    j: int,
    k_max: int,
) -> tuple[int, float]:
    """Where ``point`` sits along the plan: sample ``j`` and fraction ``f`` towards ``j + 1``.

    Finds the segment whose tool lines pass nearest the point, measured square to the axis,
    moving forward from ``j`` up to ``k_max``; then the fraction along that segment, so that
    offsets taken there are continuous (an integer sample would leave a sawtooth of half a
    path step along an oblique axis: 70 µm at 70 mm/s and 500 Hz). Plain floats: it runs every
    control tick, where numpy's per-call overhead on 3-vectors would dominate.
    """
    x, y, z = point[0], point[1], point[2]
    # Inlined (no closures, no call per sample): the tool line's squared distance square to
    # the axis, sample after sample.
    pi, ai = p[j], axis[j]
    dx, dy, dz = x - pi[0], y - pi[1], z - pi[2]
    along = dx * ai[0] + dy * ai[1] + dz * ai[2]
    dist = dx * dx + dy * dy + dz * dz - along * along
    while j < k_max:
        pi, ai = p[j + 1], axis[j + 1]
        dx, dy, dz = x - pi[0], y - pi[1], z - pi[2]
        along = dx * ai[0] + dy * ai[1] + dz * ai[2]
        dist1 = dx * dx + dy * dy + dz * dz - along * along
        if dist1 > dist:
            break
        j, dist = j + 1, dist1
    n = len(p)
    # The foot may lie on either side of sample j: take the segment it falls in.
    if j >= n - 1:
        if j > 0:
            f_before = _fraction(p, axis, j - 1, x, y, z)
            if f_before < 1.0:
                return j - 1, min(max(f_before, 0.0), 1.0)
        return n - 1, 0.0
    f = _fraction(p, axis, j, x, y, z)
    if j > 0 and f < 0.0:
        f_before = _fraction(p, axis, j - 1, x, y, z)
        if f_before < 1.0:
            return j - 1, min(max(f_before, 0.0), 1.0)
    return j, min(max(f, 0.0), 1.0)


def _fraction(
    p: Sequence[Sequence[float]],
    axis: Sequence[Sequence[float]],
    i: int,
    x: float,
    y: float,
    z: float,
) -> float:
    """Position of point ``(x, y, z)`` along segment i → i+1, square to axis i (unclipped)."""
    pi, pn, ai = p[i], p[i + 1], axis[i]
    sx, sy, sz = pn[0] - pi[0], pn[1] - pi[1], pn[2] - pi[2]
    sa = sx * ai[0] + sy * ai[1] + sz * ai[2]
    sx, sy, sz = sx - sa * ai[0], sy - sa * ai[1], sz - sa * ai[2]
    den = sx * sx + sy * sy + sz * sz
    if den <= 0.0:
        return 0.0
    return ((x - pi[0]) * sx + (y - pi[1]) * sy + (z - pi[2]) * sz) / den


def plan_point_and_axis(
    p: Sequence[Sequence[float]], axis: Sequence[Sequence[float]], j: int, f: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """The planned point (m) and tool axis at ``(j, f)``, each interpolated linearly between
    samples ``j`` and ``j + 1``; the axis is not renormalised, its norm comes with it (1.0 at
    a sample, ``f == 0``: the plan's axes are unit). Plain floats, for every tick."""
    pj, aj = p[j], axis[j]
    if f == 0.0:
        return (pj[0], pj[1], pj[2]), (aj[0], aj[1], aj[2]), 1.0
    pn, an = p[j + 1], axis[j + 1]
    ax = aj[0] + f * (an[0] - aj[0])
    ay = aj[1] + f * (an[1] - aj[1])
    az = aj[2] + f * (an[2] - aj[2])
    return (
        (pj[0] + f * (pn[0] - pj[0]), pj[1] + f * (pn[1] - pj[1]), pj[2] + f * (pn[2] - pj[2])),
        (ax, ay, az),
        math.sqrt(ax * ax + ay * ay + az * az),
    )


def offset_on_plan(
    p: Sequence[Sequence[float]],
    axis: Sequence[Sequence[float]],
    point: Sequence[float],
    j: int,
    f: float,
) -> float:
    """Offset of ``point`` along the plan's tool axis at ``(j, f)``, m."""
    (bx, by, bz), (ax, ay, az), norm = plan_point_and_axis(p, axis, j, f)
    return ((point[0] - bx) * ax + (point[1] - by) * ay + (point[2] - bz) * az) / norm


def first_order_lag(rows: list[list[float]], alpha: float) -> list[list[float]]:
    """``q_k = α q_{k-1} + (1-α) p_k`` over rows of 3 floats, started at rest on ``p_0``.

    What ``scipy.signal.lfilter([1 - α], [1, -α], p - p₀) + p₀`` computes (the tests check it),
    as a plain loop: scipy.signal would add ~75 MB to the worker process for this one filter,
    and a minute of plan (30,000 rows) takes ~20 ms this way, on the preparation thread.
    """
    if not rows:
        return []
    b = 1.0 - alpha
    x, y, z = rows[0]
    out = []
    for px, py, pz in rows:
        x = alpha * x + b * px
        y = alpha * y + b * py
        z = alpha * z + b * pz
        out.append([x, y, z])
    return out


def _corner_cutting(
    p: FloatArray,
    axis: FloatArray,
    dt: float,
    lag_s: float,
    p_list: list[list[float]] | None = None,
    a_list: list[list[float]] | None = None,
) -> FloatArray:
    """Depth error (m, (m,)) a first-order servo lag makes along the plan, per sample.

    The plan run through the lag, ``q_k = α q_{k-1} + (1-α) p_k``, trails the plan and cuts
    inside its turns; its offset along the plan's axis where it really is
    (:func:`locate_on_plan`, as for the tool itself) is the error to pre-compensate.
    """
    n = p.shape[0]
    if lag_s <= 0.0:
        return np.zeros(n)
    alpha = math.exp(-dt / lag_s)
    # The sequencer passes the lists it made of the same rows: one conversion, not two.
    p_list = rows_as_lists(p) if p_list is None else p_list
    a_list = rows_as_lists(axis) if a_list is None else a_list
    q_list = first_order_lag(p_list, alpha)
    out = np.empty(n)
    j = 0
    for k in range(n):
        j, f = locate_on_plan(p_list, a_list, q_list[k], j, k)
        out[k] = offset_on_plan(p_list, a_list, q_list[k], j, f)
    return out
