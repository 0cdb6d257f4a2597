"""What the worker commands in each mode: a job (:class:`JobRun`), a jog (:class:`JogRun`) and
the back-off after a fault (:class:`BackOff`).

Both turn one tick's readings into the pose to send, and neither raises inside a tick: a
controller or sequencer fault is a value (:attr:`JobRun.fault`), as in :mod:`core.control`.
Construction checks everything that can be checked before motion and raises ValueError with
the reasons: a job that cannot start fails before it moves.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

import numpy as np

from app.worker.commands import JobPlan, Jog, StartJob
from app.worker.limits import SafetyLimits
from app.worker.loop import normal_priority
from app.worker.telemetry import PHASE_CODES
from core.control import build_controller
from core.job import (
    PHASE_APPROACH,
    PHASE_DONE,
    PHASE_FAILED,
    PHASE_POLISH,
    JobSequencer,
    rows_as_lists,
)
from core.poses import (
    matrix_from_quat,
    quat_angle_between,
    quat_from_rotvec,
    quat_multiply,
    quat_slerp,
    rotvec_from_quat,
)
from drivers.base import FloatArray

__all__ = ["BackOff", "JobPreparation", "JobRun", "JogRun", "cap_norm"]

log = logging.getLogger("polishcell.worker")

#: A back-off holds its last pose this long before it ends (the servo trails its command by
#: its delay and lag: 24 + 10 ms on a UR), s.
BACKOFF_SETTLE_S = 0.1
#: Relative tolerance on the plan's sample spacing against the loop period.
_PERIOD_RTOL = 1e-6
_NAN6 = (math.nan,) * 6
_PHASE_CODES_F = {name: float(code) for name, code in PHASE_CODES.items()}


def cap_norm(v: FloatArray, limit: float) -> FloatArray:
    """``v`` scaled down to norm ``limit`` if it is longer (direction kept)."""
    n = float(np.linalg.norm(v))
    if n > limit:
        scaled: FloatArray = v * (limit / n)
        return scaled
    return v


def _plan_errors(
    plan: JobPlan, period_s: float, limits: SafetyLimits, retract_m: float
) -> list[str]:
    errors = plan.errors()
    if errors:
        return errors
    steps = np.diff(plan.t_s)
    if np.max(np.abs(steps - period_s)) > _PERIOD_RTOL * period_s:
        return [
            f"plan.t_s: sampled every {float(np.median(steps)) * 1e3:.4f} ms, the loop runs "
            f"every {period_s * 1e3:.4f} ms (plan at the cell's rate)"
        ]
    lo = np.asarray(limits.workspace_min_m)
    hi = np.asarray(limits.workspace_max_m)
    axis = plan.tool_axis_base
    reach = np.vstack([plan.p_base_m, plan.p_base_m[-1] - retract_m * axis[-1]])
    outside = ((reach < lo) | (reach > hi)).any(axis=1)
    if outside.any():
        k = int(np.argmax(outside))
        return [
            f"plan.p_base_m[{k}]: {np.round(reach[k] * 1e3, 1).tolist()} mm lies outside the "
            "workspace box"
        ]
    return []


class JobRun:
    """One job: turn the tool to the plan's first orientation, then the sequencer's phases.

    The turn happens in place, before the approach, at the jog's angular speed limit: the
    sequencer moves positions only, and a tool turned while it travels could sweep into the
    part. Orientation afterwards is the planned one at the current sample.

    Built in two steps: the constructor does the heavy part (checks, the controller, the
    sequencer's pass over the whole plan: a third of a second for a minute at 500 Hz) and may
    run outside the loop; :meth:`begin` takes the actual pose on the tick the job starts.
    """

    def __init__(self, cmd: StartJob, period_s: float, limits: SafetyLimits) -> None:
        recipe = cmd.recipe
        # The one check of the recipe in the worker (the command came down a pipe): its
        # errors join the plan's, and the sequencer is told it need not check again.
        errors = [f"recipe.{m}" for m in recipe.validate()]
        errors += _plan_errors(cmd.plan, period_s, limits, recipe.retract_m)
        if not (math.isfinite(cmd.servo_lag_s) and cmd.servo_lag_s >= 0):
            errors.append(f"servo_lag_s: must be ≥ 0 and finite (got {cmd.servo_lag_s})")
        if cmd.force_cap_n is not None and not (
            math.isfinite(cmd.force_cap_n) and cmd.force_cap_n > 0
        ):
            errors.append(f"force_cap_n: must be positive (got {cmd.force_cap_n})")
        if errors:
            raise ValueError("; ".join(errors))
        self.controller = build_controller(cmd.controller, dict(cmd.gains))
        self.job_id = cmd.job_id
        self.recipe = recipe
        plan = cmd.plan
        self.p_ref: FloatArray = np.asarray(plan.p_base_m, dtype=np.float64)
        self.rotvec: FloatArray = np.asarray(plan.rotvec_base_tcp, dtype=np.float64)
        self.v_plan: FloatArray = np.asarray(plan.v_m_per_s, dtype=np.float64)
        self.seq = JobSequencer(
            self.p_ref,
            np.asarray(plan.tool_axis_base, dtype=np.float64),
            period_s,
            recipe,
            self.controller,
            self.p_ref[0].copy(),  # replaced by the actual position in begin()
            servo_lag_s=cmd.servo_lag_s,
            recipe_checked=True,
        )
        self.axis: FloatArray = self.seq.axis
        # The plan's rows as plain floats, for the per-tick reads (the safety input, the row).
        self.p_rows: list[list[float]] = self.seq.p_rows
        self.axis_rows: list[list[float]] = self.seq.axis_rows
        self._v_plan: list[float] = self.v_plan.tolist()
        self._rotvec_rows: list[list[float]] = rows_as_lists(self.rotvec)
        cap = limits.job_force_cap_n(recipe.force_n)
        self.force_cap_n = cap if cmd.force_cap_n is None else min(cap, cmd.force_cap_n)
        self._m = int(self.p_ref.shape[0])
        self._turn_per_tick = limits.jog_max_angular_speed_rad_per_s * period_s
        self._start: FloatArray = np.full(6, np.nan)
        self._q0 = self._q1 = quat_from_rotvec(self.rotvec[0])
        self._turn_ticks = 0
        self._turned = 0
        self.pose_cmd: FloatArray = np.full(6, np.nan)
        self.phase = PHASE_APPROACH
        self.force_desired_n = 0.0
        self.index = 0
        self.offset_m = 0.0
        self.fault: str | None = None
        self.stop_reason: str | None = None

    def begin(self, pose_act: FloatArray) -> None:
        """Start from the actual pose (m, rad). ValueError if it is not finite."""
        if not np.isfinite(pose_act).all():
            raise ValueError("the robot's actual pose is not finite")
        self._start = pose_act.copy()
        self.pose_cmd = pose_act.copy()
        # The sequencer's approach starts from its command: the tool, where it is now.
        self.seq.start[:] = pose_act[:3]
        self.seq.cmd.p_cmd_m[:] = pose_act[:3]
        self._q0 = quat_from_rotvec(pose_act[3:])
        angle = float(quat_angle_between(self._q0, self._q1))
        self._turn_ticks = math.ceil(angle / self._turn_per_tick - 1e-9) if angle > 1e-9 else 0
        self._turned = 0

    @property
    def finished(self) -> bool:
        return self.phase in (PHASE_DONE, PHASE_FAILED)

    @property
    def progress(self) -> float:
        """The share of the planned samples polished: 0 until the polish starts, where the
        polish got to after it (a stop at 40 % ramps down and retracts at 0.4; only a polish
        run to its end reaches 1)."""
        return float(self.index) / (self._m - 1)

    @property
    def stiffness_n_per_m(self) -> float:
        """The controller's environment-stiffness estimate where it has one, else NaN."""
        for name in ("ke_hat", "k_hat"):
            value = getattr(self.controller, name, None)
            if isinstance(value, float):
                return value
        return math.nan

    def telemetry_row(
        self,
        now_s: float,
        phase: str,
        force_n: float,
        wrench_n: FloatArray | None,
        command: FloatArray | None,
        pose_act: FloatArray,
        period_s: float,
    ) -> tuple[float, ...]:
        """This tick as a row of :data:`app.worker.telemetry.TELEMETRY_COLUMNS` (NaN for a
        wrench or a command there was not)."""
        k = self.index
        return (
            now_s,
            _PHASE_CODES_F[phase],
            float(k),
            self.force_desired_n,
            force_n,
            *(_NAN6 if wrench_n is None else wrench_n.tolist()),
            *(_NAN6 if command is None else command.tolist()),
            *pose_act.tolist(),
            *self.p_rows[k],
            *self.axis_rows[k],
            self._v_plan[k] if self.phase == PHASE_POLISH else 0.0,
            self.offset_m,
            self.stiffness_n_per_m,
            period_s,
        )

    def request_stop(self, reason: str) -> None:
        """The gentle end (``JobSequencer.request_stop``); the first reason given is kept (an
        operator's stop, then the service's shutdown: it was the operator's)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self.seq.request_stop()
        if self.seq.finished:
            self.phase = self.seq.phase

    def step(self, force_n: float, p_act_m: FloatArray) -> FloatArray | None:
        """The pose to send this tick, or None once the job has finished or failed."""
        if self.finished:
            return None
        pose = self.pose_cmd
        if self._turned < self._turn_ticks and not self.seq.finished:
            self._turned += 1
            q = quat_slerp(self._q0, self._q1, self._turned / self._turn_ticks)
            pose[:3] = self._start[:3]
            pose[3:] = rotvec_from_quat(q)
            return pose
        cmd = self.seq.step(force_n, p_act_m)
        self.phase = cmd.phase
        self.force_desired_n = cmd.force_desired_n
        self.index = cmd.index
        self.offset_m = cmd.offset_m
        if cmd.phase == PHASE_FAILED:
            self.fault = cmd.fault or "job sequencer failed"
            return None
        if cmd.phase == PHASE_DONE:
            return None
        # Element by element from floats: a third of the time of two slice assignments.
        x, y, z = cmd.p_cmd_xyz
        rx, ry, rz = self._rotvec_rows[cmd.index]
        pose[0], pose[1], pose[2], pose[3], pose[4], pose[5] = x, y, z, rx, ry, rz
        return pose


class JogRun:
    """A hold-to-run jog: a TCP velocity integrated into a servo pose each tick."""

    def __init__(self, pose_act: FloatArray, limits: SafetyLimits, period_s: float) -> None:
        if not np.isfinite(pose_act).all():
            raise ValueError("the robot's actual pose is not finite")
        self.limits = limits
        self.dt = period_s
        self.start: FloatArray = pose_act.copy()
        self.pose_cmd: FloatArray = pose_act.copy()
        self._q = quat_from_rotvec(pose_act[3:])
        self.linear_m_per_s: FloatArray = np.zeros(3)
        self.angular_rad_per_s: FloatArray = np.zeros(3)
        self.frame = "base"
        self.refreshed_s = -math.inf

    def update(self, cmd: Jog, now_s: float) -> None:
        """Take a new velocity (capped at the jog limits) and refresh.

        Raises
        ------
        ValueError
            The velocity is not finite or the frame unknown; the jog keeps its old one.
        """
        v = np.asarray(cmd.linear_m_per_s, dtype=np.float64)
        w = np.asarray(cmd.angular_rad_per_s, dtype=np.float64)
        if (
            v.shape != (3,)
            or w.shape != (3,)
            or not (np.isfinite(v).all() and np.isfinite(w).all())
        ):
            raise ValueError("jog: linear and angular velocity must be three finite numbers each")
        if cmd.frame not in ("base", "tool"):
            raise ValueError(f"jog: frame must be 'base' or 'tool' (got {cmd.frame!r})")
        self.linear_m_per_s = cap_norm(v, self.limits.jog_max_speed_m_per_s)
        self.angular_rad_per_s = cap_norm(w, self.limits.jog_max_angular_speed_rad_per_s)
        self.frame = cmd.frame
        self.refresh(now_s)

    def refresh(self, now_s: float) -> None:
        self.refreshed_s = now_s

    def expired(self, now_s: float) -> bool:
        return now_s - self.refreshed_s >= self.limits.jog_timeout_s - 1e-9

    @property
    def tool_axis(self) -> FloatArray:
        """The tool's z axis in the base frame now (into the part when it presses)."""
        axis: FloatArray = matrix_from_quat(self._q)[:, 2]
        return axis

    @property
    def pushed_m(self) -> float:
        """How far the jog has moved the tool along its axis (into the part) since it
        started, m; negative when it moved away."""
        return float((self.pose_cmd[:3] - self.start[:3]) @ self.tool_axis)

    def away_from_part(self) -> bool:
        """The jog moves straight off the part: its linear velocity has a component along
        minus the tool axis and none along it, and it does not turn (a turn tips the pad's
        edge into the part)."""
        v = self.linear_m_per_s
        if self.frame == "tool":
            v = matrix_from_quat(self._q) @ v
        return bool(float(v @ self.tool_axis) < 0.0 and not self.angular_rad_per_s.any())

    def step(self) -> FloatArray:
        v, w = self.linear_m_per_s, self.angular_rad_per_s
        if self.frame == "tool":
            R = matrix_from_quat(self._q)
            v, w = R @ v, R @ w
        pose = self.pose_cmd
        pose[:3] += v * self.dt
        if w.any():
            turn = quat_from_rotvec(w * self.dt)
            q = quat_multiply(turn, self._q)
            self._q = q / np.linalg.norm(q)
            pose[3:] = rotvec_from_quat(self._q)
        return pose


class BackOff:
    """After a fault in motion: the tool backs off along its axis, away from the part, then
    holds.

    It starts from the actual pose on the tick after the fault (:meth:`begin`: the robot has
    been stopped, so that is where the fault left it), keeps its orientation, and moves
    ``distance_m`` along minus ``axis`` at ``speed_m_per_s``, one step a tick; then it holds
    the last pose for ``settle_s`` (the servo trails its command) before it is done. It never reads
    the force (the sensor may be what faulted), and every pose it makes lies on the segment
    from the start outwards, so it cannot move into the part; the worker's monitor checks
    each one (finite, inside the workspace box, the step speed) before it is sent.

    Parameters
    ----------
    axis : (3,) array
        The tool axis into the part, base frame (a job's planned axis, a jog's tool z).
    distance_m, speed_m_per_s, period_s : float
    settle_s : float
        How long the last pose is held before the back-off ends, s.
    reason : str
        The fault that started it (for the messages).
    job_id : int or None
        The job it failed, if any.
    """

    def __init__(
        self,
        axis: FloatArray,
        distance_m: float,
        speed_m_per_s: float,
        period_s: float,
        reason: str,
        job_id: int | None = None,
        settle_s: float = BACKOFF_SETTLE_S,
    ) -> None:
        a = np.asarray(axis, dtype=np.float64)
        norm = float(np.linalg.norm(a)) if a.shape == (3,) else math.nan
        if not (math.isfinite(norm) and norm > 1e-9):
            raise ValueError(f"back-off axis: must be three finite numbers, not zero (got {a})")
        for name, value in (("distance_m", distance_m), ("speed_m_per_s", speed_m_per_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"back-off {name}: must be positive (got {value})")
        self.axis: FloatArray = a / norm
        self.distance_m = float(distance_m)
        self.speed_m_per_s = float(speed_m_per_s)
        self.step_m = self.speed_m_per_s * period_s
        self._settle_ticks = max(round(settle_s / period_s), 0)
        self._held = 0
        self.reason = reason
        self.job_id = job_id
        self.travelled_m = 0.0
        self.start: FloatArray | None = None
        self.pose_cmd: FloatArray = np.full(6, np.nan)

    def begin(self, pose_act: FloatArray) -> None:
        """Start from the actual pose (m, rad). ValueError if it is not finite."""
        if not np.isfinite(pose_act).all():
            raise ValueError("the robot's actual pose is not finite")
        self.start = pose_act.copy()
        self.pose_cmd = pose_act.copy()

    @property
    def started(self) -> bool:
        return self.start is not None

    @property
    def arrived(self) -> bool:
        return self.travelled_m >= self.distance_m - 1e-12

    @property
    def done(self) -> bool:
        return self.arrived and self._held >= self._settle_ticks

    def step(self) -> FloatArray | None:
        """The next pose, or None once it has backed off the whole distance and settled."""
        start = self.start
        if start is None or self.done:
            return None
        if self.arrived:
            self._held += 1
            return self.pose_cmd
        self.travelled_m = min(self.travelled_m + self.step_m, self.distance_m)
        self.pose_cmd[:3] = start[:3] - self.travelled_m * self.axis
        return self.pose_cmd


class JobPreparation:
    """A job's :class:`JobRun` built on a helper thread: for a long plan that takes longer
    than the robot's watchdog allows a tick to."""

    def __init__(
        self,
        command: StartJob,
        period_s: float,
        limits: SafetyLimits,
        in_thread: bool = True,
        prepare_surface: Callable[[FloatArray, FloatArray, FloatArray, FloatArray | None], object]
        | None = None,
    ) -> None:
        self.command = command
        self.run: JobRun | None = None
        self.error: str | None = None
        #: A simulated robot's job surface (:class:`~drivers.base.SimulatedSurface`), built
        #: here too.
        self.surface: object | None = None
        self._prepare_surface = prepare_surface
        self._thread = threading.Thread(
            target=self._build, args=(period_s, limits), name=f"prepare-job-{command.job_id}"
        )
        self._thread.daemon = True
        if in_thread:
            self._thread.start()
        else:
            self._build(period_s, limits, in_thread=False)

    def _build(self, period_s: float, limits: SafetyLimits, in_thread: bool = True) -> None:
        if in_thread:  # inline, this is the loop's own thread: its policy stays
            normal_priority()
        try:
            self.run = JobRun(self.command, period_s, limits)
            depth = self.command.surface_depth_m
            if depth is not None and self._prepare_surface is not None:
                self.surface = self._prepare_surface(
                    self.run.p_ref, self.run.axis, depth, self.command.surface_bounds_m
                )
        except ValueError as e:
            self.error = f"cannot start: {e}"
        except Exception as e:
            log.exception("preparing job %s failed", self.command.job_id)
            self.error = f"cannot start: {type(e).__name__}: {e}"

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()  # also true of a thread never started

    def wait(self, timeout_s: float | None = None) -> None:
        self._thread.join(timeout_s)
