"""What changes the worker's mode: the commands, the faults and the ends of jobs and jogs.

:class:`ModeControl` is the half of :class:`app.worker.runner.Worker` that moves between idle,
job, jog and freedrive; the loop itself (pacing, reading, sending, recording) is the other
half, in :mod:`app.worker.runner`. Every event goes out through an :class:`Outbox`, which
never blocks: a full queue drops snapshots (counted) and holds the other events back until
there is room, so a JobFinished or a Fault is never lost to a slow reader.
"""

from __future__ import annotations

import gc
import logging
import math
import queue
import re
from collections import deque
from collections.abc import Callable
from typing import Any, cast

import numpy as np

from app.worker.commands import (
    Abort,
    Acknowledged,
    BackOffTool,
    Command,
    CommandRefused,
    Event,
    Fault,
    Freedrive,
    JobFinished,
    JobOutcome,
    Jog,
    JogRefresh,
    JogStop,
    Mode,
    ModeChanged,
    PoseRecorded,
    RecordPose,
    ResetFault,
    Shutdown,
    SimFault,
    Snapshot,
    StartJob,
    Stop,
    ZeroSensor,
)
from app.worker.limits import SafetyLimits
from app.worker.modes import BackOff, JobPreparation, JobRun, JogRun
from app.worker.safety import MOVING_SAFETY_STATES, SafetyMonitor
from app.worker.sim_faults import answer_sim_fault
from app.worker.telemetry import TelemetryChannel, TelemetrySink
from core.poses import matrix_from_rotvec
from drivers.base import (
    DriverError,
    FloatArray,
    ForceSample,
    ForceSensor,
    Robot,
    RobotState,
    SimulatedSurface,
)

__all__ = ["SHUTDOWN_STOP_BUDGET_S", "ModeControl", "Outbox", "RobotCallError"]

log = logging.getLogger("polishcell.worker")
_NUMBER = re.compile(r"[-+]?\d[\d.e+-]*")
#: On a Shutdown the running job ramps down and retracts (or a back-off finishes) for at most
#: this long, s; then the robot is stopped where it is and the worker leaves.
SHUTDOWN_STOP_BUDGET_S = 5.0
#: The longest back-off an operator may ask for, m: it does not look at the force either.
MAX_ASKED_BACKOFF_M = 0.05


class RobotCallError(Exception):
    """A robot call raised; ``gone``: a DriverError, the robot cannot be used any more."""

    def __init__(self, what: str, cause: Exception) -> None:
        super().__init__(f"robot {what} failed: {type(cause).__name__}: {cause}")
        self.gone = isinstance(cause, DriverError)


class Outbox:
    """Events out without blocking (see the module docstring)."""

    def __init__(self, events: queue.Queue[Event]) -> None:
        self.events = events
        self._pending: deque[Event] = deque()
        self.snapshots_dropped = 0

    def emit(self, event: Event) -> None:
        if isinstance(event, Snapshot):
            try:
                self.events.put_nowait(event)
            except queue.Full:
                self.snapshots_dropped += 1
            return
        self._pending.append(event)
        self.flush()

    def flush(self) -> None:
        pending = self._pending
        while pending:
            try:
                self.events.put_nowait(pending[0])
            except queue.Full:
                return
            pending.popleft()


class ModeControl:
    """Mode changes for the :class:`~app.worker.runner.Worker` (which sets these up)."""

    robot: Robot
    sensor: ForceSensor
    limits: SafetyLimits
    period_s: float
    monitor: SafetyMonitor
    outbox: Outbox
    mode: Mode
    job: JobRun | None
    jog: JogRun | None
    backoff: BackOff | None
    exit_reason: str | None
    last_fault: str | None
    _preparing: JobPreparation | None
    _prepare_in_thread: bool
    _sink: TelemetrySink | None
    _channel: TelemetryChannel | None
    _flushing: list[tuple[int, TelemetryChannel]]
    _last_phase: str | None
    _last_command: FloatArray | None
    _fault_latched: str | None
    _faulted_this_tick: bool
    _contact_force: Callable[[ForceSample, RobotState], float]
    _refused: bool = False
    #: A simulated job's surface is in use on the robot (cleared back at idle).
    _job_surface: bool = False
    #: The back-off running was asked for by an operator (BackOffTool), not a fault's.
    _asked_backoff: bool = False
    _frozen: bool
    _tick_sample: ForceSample | None
    _tick_state: RobotState | None
    #: A Shutdown in progress: its reason and the time by which the worker leaves.
    _shutdown: tuple[str, float] | None

    def _robot_call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as e:
            raise RobotCallError(what, e) from e

    # -- commands ----------------------------------------------------------------------------

    def _handle(self, command: Command, state: RobotState, now: float) -> None:
        self._refused = False
        request_id = getattr(command, "request_id", 0)
        try:
            self._dispatch(command, state, now)
        except RobotCallError as e:
            self._refuse(command, str(e), now)
            raise
        except Exception as e:
            log.exception("command %s failed", type(command).__name__)
            self._refuse(command, f"{type(e).__name__}: {e}", now)
        # RecordPose and SimFault answer with their own event; the others with an id get this.
        answered = isinstance(command, RecordPose | SimFault)
        if request_id and not self._refused and not answered:
            self._emit(Acknowledged(type(command).__name__, request_id, now))

    def _refuse(self, command: object, reason: str, now: float) -> None:
        self._refused = True
        request_id = getattr(command, "request_id", 0)
        self._emit(CommandRefused(type(command).__name__, reason, now, request_id))

    def _dispatch(self, command: object, state: RobotState, now: float) -> None:
        # object, not Command: what arrives from another process is whatever was sent.
        if isinstance(command, StartJob):
            self._start_job(command, now)
        elif isinstance(command, Stop):
            if self._preparing is not None:
                self._cancel_preparation("stopped", command.reason, now)
            elif self.job is not None:
                self.job.request_stop(command.reason)
            elif self.jog is not None:
                self._end_jog(command.reason, now)
            elif self.backoff is not None and self.backoff.job_id is None and self._asked_backoff:
                # An operator's back-off: a stop wins, it ends where it is.
                self._stop_robot()
                why = f"stopped: {self._backoff_cut_short(self.backoff)}"
                self.backoff = None
                self.monitor.sent(None)
                self._last_command = None
                self._set_mode("idle", why, now)
            # A fault's back-off is already the gentle end: it goes on.
        elif isinstance(command, Abort):
            self._stop_robot()
            self._cancel_preparation("stopped", "aborted", now)
            if self.job is not None:
                self._end_job("stopped", "aborted", now)
            self.jog = None
            why = "aborted"
            if self.backoff is not None:
                why = f"aborted: {self._backoff_cut_short(self.backoff)}"
                self.backoff = None
            self._set_mode("idle", why, now)
        elif isinstance(command, Jog):
            if self.mode not in ("idle", "jog"):
                self._refuse(command, f"the cell is in {self.mode}", now)
                return
            trial = JogRun(state.pose_base_tcp, self.limits, self.period_s)
            trial.update(command, now)
            above = self._force_above_cap(state)
            if above is not None and not trial.away_from_part():
                self._refuse(
                    command,
                    f"force {above:.1f} N above the absolute cap of {self.limits.force_cap_n:g} "
                    "N: only a jog straight away from the part (along minus the tool axis, "
                    "without turning) or freedrive may move the tool now",
                    now,
                )
                return
            jog = self.jog or trial
            if jog is not trial:
                jog.update(command, now)
            if self.jog is None:
                self.jog = jog
                self.monitor.reset()
                self._set_mode("jog", "jog started", now)
        elif isinstance(command, JogRefresh):
            if self.jog is not None:
                self.jog.refresh(now)
        elif isinstance(command, JogStop):
            if self.jog is not None:
                self._end_jog("jog stopped", now)
        elif isinstance(command, Freedrive):
            self._freedrive(command, now)
        elif isinstance(command, RecordPose):
            pose = state.pose_base_tcp
            if not np.isfinite(pose).all():
                self._refuse(command, "the robot's actual pose is not finite", now)
                return
            values = cast("tuple[float, float, float, float, float, float]", tuple(pose.tolist()))
            self._emit(PoseRecorded(values, now, command.path_id, command.request_id))
        elif isinstance(command, ZeroSensor):
            if self.job is not None or self.backoff is not None:
                what = "a job" if self.job is not None else "the back-off after a fault"
                self._refuse(command, f"not during {what}", now)
                return
            self.sensor.bias()
            # A wrist sensor tared with the tool on lost the payload's weight here too.
            biased = getattr(self._contact_force, "sensor_biased", None)
            if callable(biased):
                biased(state)
        elif isinstance(command, ResetFault):
            self._reset_fault(command, state, now)
        elif isinstance(command, BackOffTool):
            self._back_off_tool(command, state, now)
        elif isinstance(command, SimFault):
            answer = answer_sim_fault(self.robot, command, now)
            if isinstance(answer, str):
                self._refuse(command, answer, now)
            else:
                self._emit(answer)
        elif isinstance(command, Shutdown):
            self._begin_shutdown(command.reason, now)
        else:
            self._refuse(command, "unknown command", now)

    def _reset_fault(self, command: ResetFault, state: RobotState, now: float) -> None:
        """Clear the latched fault if every condition holds; else refuse naming each one."""
        if self.last_fault is None:
            self._refuse(command, "there is no fault to reset", now)
            return
        unmet = self._unsafe_to_leave(state, command.contact_threshold_n)
        if unmet:
            self._refuse(command, "cannot reset the fault yet: " + "; ".join(unmet), now)
            return
        # Only the latch: nothing that the fault stopped starts again.
        self.last_fault = None
        self._fault_latched = None

    def _unsafe_to_leave(self, state: RobotState, threshold_n: float) -> list[str]:
        """What must still change before a fault may be reset, in an operator's words."""
        unmet = []
        if self.mode != "idle" or self._preparing is not None:
            unmet.append(f"the cell is in {self.mode}: wait until it idles")
        if not state.connected:
            unmet.append("the robot's link is down")
        elif state.safety not in MOVING_SAFETY_STATES:
            unmet.append(
                f"the robot is in {state.safety.replace('_', ' ')}: clear it on the robot first"
            )
        force = self._contact_force_now(state)
        if force is None:
            unmet.append("the force sensor gives no reading")
        elif not (math.isfinite(threshold_n) and force <= threshold_n):
            unmet.append(
                f"the tool presses on the part with {force:.1f} N (more than the contact "
                f"threshold of {threshold_n:g} N): back it off first"
            )
        return unmet

    def _back_off_tool(self, command: BackOffTool, state: RobotState, now: float) -> None:
        """The fault back-off, asked for while idle: along minus the tool's own z axis."""
        distance = command.distance_m
        if not (math.isfinite(distance) and 0 < distance <= MAX_ASKED_BACKOFF_M):
            self._refuse(
                command,
                f"distance: must be above 0 and at most {MAX_ASKED_BACKOFF_M * 1e3:g} mm",
                now,
            )
            return
        if self.mode != "idle" or self._preparing is not None:
            self._refuse(command, f"the cell is in {self.mode}", now)
            return
        if not state.connected or state.safety not in MOVING_SAFETY_STATES:
            what = "down" if not state.connected else state.safety.replace("_", " ")
            self._refuse(command, f"the robot cannot move (its state: {what})", now)
            return
        pose = state.pose_base_tcp
        if not np.isfinite(pose).all():
            self._refuse(command, "the robot's actual pose is not finite", now)
            return
        axis = matrix_from_rotvec(pose[3:])[:, 2]
        self.backoff = BackOff(
            axis,
            distance,
            self.limits.fault_retract_speed_m_per_s,
            self.period_s,
            "backed off by the operator",
        )
        self._asked_backoff = True
        self.monitor.reset()
        self._set_mode("retract", f"the tool backs off {distance * 1e3:.1f} mm", now)

    def _contact_force_read(self, state: RobotState) -> float | None:
        """This tick's contact force as read, inf and NaN included; None without one."""
        sample = self._tick_sample
        if sample is None:
            return None
        try:
            return float(self._contact_force(sample, state))
        except Exception:
            return None

    def _contact_force_now(self, state: RobotState) -> float | None:
        force = self._contact_force_read(state)
        return force if force is not None and math.isfinite(force) else None

    def _freedrive(self, command: Freedrive, now: float) -> None:
        if command.on:
            if self.mode == "freedrive":
                return
            if self.mode != "idle":
                self._refuse(command, f"the cell is in {self.mode}", now)
                return
            self._robot_call("freedrive", self.robot.freedrive, True)
            self._set_mode("freedrive", "freedrive on", now)
        elif self.mode == "freedrive":
            self._robot_call("freedrive", self.robot.freedrive, False)
            self._set_mode("idle", "freedrive off", now)

    def _start_job(self, command: StartJob, now: float) -> None:
        """Accept a job: the cell is busy from now, the job runs once it is prepared."""
        job_id = command.job_id
        if self.mode != "idle":
            busy = f"job {self.job_id}" if self.job_id is not None else self.mode
            self._emit(JobFinished(job_id, "failed", f"the cell is busy ({busy})", now))
            return
        self._preparing = JobPreparation(
            command,
            self.period_s,
            self.limits,
            in_thread=self._prepare_in_thread,
            prepare_surface=(
                self.robot.prepare_job_surface if isinstance(self.robot, SimulatedSurface) else None
            ),
        )
        self.last_fault = None
        self._set_mode("job", f"job {job_id} accepted", now)

    def _begin_job(self, state: RobotState, now: float) -> None:
        prep = self._preparing
        assert prep is not None
        self._preparing = None
        command = prep.command
        job_id = command.job_id
        run = prep.run
        failure = prep.error
        channel = None
        if run is not None:
            try:
                run.begin(state.pose_base_tcp)
                if self._sink is not None:
                    channel = self._sink(job_id)
            except Exception as e:
                failure = f"cannot start: {type(e).__name__}: {e}"
        if run is None or failure is not None:
            self._emit(JobFinished(job_id, "failed", failure or "cannot start", now))
            self._set_mode("idle", f"job {job_id} failed", now)
            return
        if prep.surface is not None and isinstance(self.robot, SimulatedSurface):
            # Built on the preparation thread: a swap, not a build.
            self.robot.use_job_surface(prep.surface)
            self._job_surface = True
        if self._frozen:
            # The plan's per-tick lists (tens of thousands of them) were made after open's
            # freeze: out of the collector's walks too, or each full collection in the loop
            # walks them all (8 ms for a minute of plan). Refcounting still frees them.
            gc.freeze()
        self.job = run
        self._channel = channel
        self._last_phase = None
        self.monitor.reset()

    def _cancel_preparation(self, outcome: JobOutcome, reason: str, now: float) -> None:
        prep = self._preparing
        if prep is None:
            return
        self._preparing = None
        self._emit(JobFinished(prep.command.job_id, outcome, reason, now))
        self._set_mode("idle", reason, now)

    @property
    def moving(self) -> bool:
        """A job, a jog or a back-off commands the robot."""
        return self.job is not None or self.jog is not None or self.backoff is not None

    @property
    def job_id(self) -> int | None:
        """The running job's id, or the one being prepared."""
        if self.job is not None:
            return self.job.job_id
        return None if self._preparing is None else self._preparing.command.job_id

    # -- endings -----------------------------------------------------------------------------

    def _stop_robot(self) -> None:
        try:
            self.robot.stop()
        except Exception:
            log.exception("robot.stop() failed")

    def _fault(self, reason: str, now: float, *, can_move: bool = True) -> None:
        """Stop motion at once; then, where the robot can still move (``can_move``: the fault
        was not the robot's own state or a robot call), back the tool off along its axis."""
        moving = self.moving
        self._stop_robot()
        if self.mode == "freedrive":
            try:
                self.robot.freedrive(False)
            except Exception:
                log.exception("robot.freedrive(False) failed")
        job_id = self.job_id
        backoff: BackOff | None = None
        if self.backoff is not None:
            # The back-off itself broke a rule: it holds where it is.
            job_id = self.backoff.job_id
            reason = f"{self._backoff_cut_short(self.backoff)}: {reason}"
            self.backoff = None
        elif self.job is not None or self.jog is not None:
            backoff = self._plan_backoff(reason, job_id) if can_move else None
            if backoff is not None:
                reason = (
                    f"{reason}; the tool backs off {backoff.distance_m * 1e3:.1f} mm along its axis"
                )
            else:
                reason = (
                    f"{reason}; the robot cannot be moved, so the tool may still be in contact "
                    "with the part"
                )
        # Once per reason while nothing moves: a condition that lasts must not flood. The
        # same reason up to its numbers (a force that lasts reads 160.2 N, then 159.8 N).
        kind = _NUMBER.sub("#", reason)
        if moving or kind != self._fault_latched:
            self._emit(Fault(reason, now, job_id))
            log.warning("fault: %s", reason)
        self._fault_latched = kind
        self._faulted_this_tick = True
        self.last_fault = reason
        self._cancel_preparation("failed", reason, now)
        next_mode: Mode = "idle" if backoff is None else "retract"
        if self.job is not None:
            self._end_job("failed", reason, now, next_mode=next_mode)
        self.jog = None
        self.monitor.sent(None)
        self._last_command = None
        self.backoff = backoff
        self._asked_backoff = False
        self._set_mode(next_mode, f"fault: {reason}", now)

    def _plan_backoff(self, reason: str, job_id: int | None) -> BackOff | None:
        """The back-off for a fault in a job or a jog, from where the tool is this tick.

        A job's tool goes back to where it found contact, then the recipe's ``retract_m``
        beyond (at least ``fault_retract_m`` in all), along the planned tool axis; a jog's
        tool back to where the jog started (it was free there), then ``fault_retract_m``,
        along the tool's z. Where it is comes from the robot's actual pose, never the force.
        """
        lim = self.limits
        try:
            state = self._tick_state
            if state is None or not np.isfinite(state.pose_base_tcp).all():
                return None
            p_act = state.pose_base_tcp[:3]
            job, jog = self.job, self.jog
            if job is not None:
                k = job.index
                axis = job.axis[k]
                # NaN before the guarded move found contact: then only the retract distance.
                contact = job.p_ref[k] + job.seq.contact_offset_m * axis
                beyond = float((p_act - contact) @ axis)
                retract = job.recipe.retract_m
            elif jog is not None:
                axis = jog.tool_axis
                beyond = float((p_act - jog.start[:3]) @ axis)
                retract = 0.0
            else:
                return None
            extra = beyond if beyond > 0 else 0.0  # also when NaN
            distance = (
                max(retract + extra, lim.fault_retract_m) if job else extra + lim.fault_retract_m
            )
            return BackOff(
                axis, distance, lim.fault_retract_speed_m_per_s, self.period_s, reason, job_id
            )
        except Exception:
            log.exception("planning the back-off failed")
            return None

    @staticmethod
    def _backoff_cut_short(backoff: BackOff) -> str:
        return (
            f"the back-off stopped after {backoff.travelled_m * 1e3:.1f} of "
            f"{backoff.distance_m * 1e3:.1f} mm, the tool may still be in contact with the part"
        )

    def _end_backoff(self, now: float) -> None:
        backoff = self.backoff
        assert backoff is not None
        self.backoff = None
        self._stop_robot()
        self.monitor.sent(None)
        self._last_command = None
        self._set_mode(
            "idle", f"backed off {backoff.travelled_m * 1e3:.1f} mm along the tool axis", now
        )

    def _force_above_cap(self, state: RobotState) -> float | None:
        """This tick's contact force if it is above the absolute cap, else None (an infinite
        reading is above it)."""
        force = self._contact_force_read(state)
        return force if force is not None and abs(force) > self.limits.force_cap_n else None

    # -- shutdown ----------------------------------------------------------------------------

    def _begin_shutdown(self, reason: str, now: float) -> None:
        """A running job ramps down and retracts, a back-off finishes, within
        :data:`SHUTDOWN_STOP_BUDGET_S`; a jog or freedrive ends now. Then the loop leaves."""
        self._cancel_preparation("stopped", reason, now)
        if self.jog is not None:
            self._end_jog(reason, now)
        if self.mode == "freedrive":
            self._robot_call("freedrive", self.robot.freedrive, False)
            self._set_mode("idle", reason, now)
        if self._shutdown is None:
            self._shutdown = (reason, now + SHUTDOWN_STOP_BUDGET_S)
        if self.job is not None:
            self.job.request_stop(reason)
        self._check_shutdown(now)

    def _check_shutdown(self, now: float) -> None:
        """Leave once nothing moves any more, or once the budget is spent."""
        if self._shutdown is None:
            return
        reason, deadline = self._shutdown
        if self.job is None and self.backoff is None:
            self.exit_reason = reason
            return
        if now < deadline - 1e-9:
            return
        self._stop_robot()
        late = (
            f"{reason}; the ramp-down and retract did not finish within "
            f"{SHUTDOWN_STOP_BUDGET_S:g} s: stopped where it was, the tool may still be in "
            "contact with the part"
        )
        log.error("shutdown: %s", late)
        if self.job is not None:
            self._end_job("stopped", late, now)
        self.backoff = None
        self._set_mode("idle", late, now)
        self.exit_reason = reason

    def _end_job(
        self, outcome: JobOutcome, reason: str, now: float, *, next_mode: Mode = "idle"
    ) -> None:
        job = self.job
        assert job is not None
        self.job = None
        channel, self._channel = self._channel, None
        rows = dropped = 0
        if channel is not None:
            channel.finish()
            rows, dropped = channel.accepted, channel.dropped
            self._flushing.append((job.job_id, channel))
        self._emit(JobFinished(job.job_id, outcome, reason, now, rows, dropped, job.progress))
        self.monitor.reset()
        self._last_command = None
        self._set_mode(next_mode, f"job {job.job_id} {outcome}", now)

    def _end_jog(self, reason: str, now: float) -> None:
        self._stop_robot()
        self.jog = None
        self.monitor.sent(None)
        self._last_command = None
        self._set_mode("idle", reason, now)

    def _set_mode(self, mode: Mode, reason: str, now: float) -> None:
        if mode != self.mode:
            self.mode = mode
            if mode == "idle" and self._job_surface:
                self._clear_job_surface()
            self._emit(ModeChanged(mode, reason, now))

    def _clear_job_surface(self) -> None:
        """A simulated job's part goes with its job: once the job and any back-off after it
        are over, whichever way it ended, or a later job would find the idle tool pressed
        into the last one's surface. Not at the job's end itself: during a back-off the tool
        is still leaving the part."""
        self._job_surface = False
        if isinstance(self.robot, SimulatedSurface):
            try:
                self.robot.clear_surface()
            except Exception:
                log.exception("clearing the simulated job surface failed")

    def _emit(self, event: Event) -> None:
        self.outbox.emit(event)
