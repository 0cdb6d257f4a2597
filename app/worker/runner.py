"""The worker: owns the robot and the force sensor and runs the control loop at the cell's rate.

One tick (:meth:`Worker.tick`)::

    robot.start_cycle()            # UR: initPeriod
    state = robot.state()
    robot.keepalive()              # UR: kickWatchdog, every tick whatever happens next
    sample = sensor.latest()
    a stop word?                   # a stop or abort from shared memory (stop_word.py)
    handle the queued commands     # non-blocking: at most MAX_COMMANDS_PER_TICK
    pose = the mode's command      # idle/freedrive: none; jog; job (JobSequencer)
    reason = monitor.check(state, sample, pose)
    reason ? robot.stop(), the job fails, Fault : robot.servo(pose)
    telemetry row, events, a snapshot at ≤ 30 Hz
    robot.wait_cycle()             # UR: waitPeriod; the simulated arm's tick
    the Pacer's absolute deadline  # unless the robot paces itself

Pacing: a robot whose ``wait_cycle`` already sleeps to the end of the cycle (ur_rtde's
``waitPeriod``) is a :class:`~drivers.base.SelfPaced` with a true ``paces_itself``; the worker
then leaves the timing to it. Otherwise :class:`app.worker.loop.Pacer`
paces the loop on absolute deadlines.

Faults: the monitor's reason, the sequencer's, or an exception from a driver. Motion stops at
once (``robot.stop()``), a running job ends ``failed`` with the reason and the time, and a
:class:`Fault` goes out. Where the robot can still move (every fault but the robot's own state
and a failed robot call) the tool then backs off along its axis, without looking at the force
(mode ``retract``, :class:`app.worker.modes.BackOff`), and holds; where it cannot, the reason
says the tool may still be in contact. Nothing resumes by itself. A
:class:`~drivers.base.DriverError` from the robot means the robot is gone: after the fault the
worker leaves its loop with that reason. Faults while idle are reported once per reason.

Shutdown (a command, or :meth:`Worker.request_shutdown` from a signal handler): a running job
ramps down and retracts as on a Stop, a back-off finishes, for at most
:data:`~app.worker.transitions.SHUTDOWN_STOP_BUDGET_S`; then the loop leaves.
"""

from __future__ import annotations

import gc
import logging
import math
import queue
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack

import numpy as np

from app.worker.commands import (
    Abort,
    Acknowledged,
    Command,
    CommandRefused,
    Event,
    JobFinished,
    JobOutcome,
    Mode,
    PhaseChanged,
    Shutdown,
    Snapshot,
    StartJob,
    Stop,
    TelemetryFlushed,
    WorkerExited,
)
from app.worker.limits import SafetyLimits
from app.worker.loop import DEFAULT_SPIN_S, Pacer, PeriodStats, try_realtime
from app.worker.modes import BackOff, JobPreparation, JobRun, JogRun
from app.worker.safety import SafetyInput, SafetyMonitor
from app.worker.stop_word import StopRequest, StopWordReader
from app.worker.telemetry import TelemetryChannel, TelemetrySink
from app.worker.transitions import ModeControl, Outbox, RobotCallError
from core.job import PHASE_DONE
from drivers.base import FloatArray, ForceSample, ForceSensor, Robot, RobotState, SelfPaced

__all__ = ["MAX_COMMANDS_PER_TICK", "Worker", "axial_force_n"]

log = logging.getLogger("polishcell.worker")

#: A flood of commands must not stretch one tick; the rest wait for the next.
MAX_COMMANDS_PER_TICK = 16
#: Percentiles in a snapshot cover the last this many periods (cheap enough at 30 Hz).
SNAPSHOT_WINDOW = 1024
#: Stops of jobs not (yet) running here, remembered in case their StartJob is still on its way.
EARLY_STOPS = 16


def axial_force_n(sample: ForceSample, state: RobotState | None = None) -> float:
    """Contact force along the tool axis, compressive positive: ``-Fz`` of a sensor aligned
    with the tool (a part pushes the tool back towards the flange), with nothing to compensate
    (``state`` is ignored). A cell file's hook: :func:`app.worker.contact.contact_force_for`."""
    return -float(sample.wrench_n[2])


class Worker(ModeControl):
    """The control loop over one robot and one force sensor; see the module docstring.

    Parameters
    ----------
    robot, sensor : Robot, ForceSensor
        Built but not necessarily connected: :meth:`open` connects both and starts the sensor,
        :meth:`close` releases them (on UR: servoStop, stopScript) whatever happened.
    limits : SafetyLimits
    rate_hz : float
        The loop rate; must be the robot's ``rate_hz``.
    commands, events : queue.Queue
        Commands in (read without blocking), events out (``put_nowait``: a full queue drops
        snapshots, counted, and holds the other events back until there is room).
    telemetry_sink : callable or None
        ``job_id -> TelemetryChannel``; None records nothing.
    clock, sleep : callables
        ``time.monotonic`` and ``time.sleep``; a :class:`~app.worker.loop.VirtualClock`'s
        run a simulated cell faster than real time (give ``spin_s=0`` then).
    spin_s : float
        The pacer's spin before each deadline.
    realtime_priority : int or None
        Try SCHED_FIFO at this priority in :meth:`open` (:attr:`realtime` says if it worked).
    contact_force : callable
        ``(ForceSample, RobotState) -> N`` along the tool axis, compressive positive, called
        once a tick with the tick's sample and robot state: where the payload is compensated
        (:func:`app.worker.contact.contact_force_for`). An exception from it is a sensor
        fault; a non-finite result is a fault while moving. If it has a ``sensor_biased``
        method, ``ZeroSensor`` calls it with the state after ``sensor.bias()``.
    snapshot_hz : float
        Snapshot rate, Hz (≤ 30).
    switch_interval_s : float or None
        ``sys.setswitchinterval`` while open: how long another Python thread (the telemetry
        writer) may hold the GIL before the loop gets it back. None leaves it alone.
    prepare_in_thread : bool
        Build a started job's sequencer on a helper thread (True: the loop keeps its rate
        and the watchdog its kicks however long the plan) or within the tick (False: for
        virtual time, where a loop that never sleeps starves the helper of the GIL).
    freeze_gc : bool
        ``gc.freeze()`` while open (see :meth:`open`); ``gc.unfreeze()`` on close.
    sensor_rate_hz : float or None
        The rate the cell's sensor delivers samples at (:attr:`app.config.cell.CellSpec.
        sensor_rate_hz`), for the monitor's rate rule; None: one sample per loop period.
    stop_word : StopWordReader or None
        Stops and aborts from shared memory (:mod:`app.worker.stop_word`), read at the start
        of every tick before the queued commands and answered with ``Acknowledged`` (or
        ``CommandRefused``) carrying the stop's seq and the tick's time.
    """

    def __init__(
        self,
        robot: Robot,
        sensor: ForceSensor,
        limits: SafetyLimits,
        rate_hz: float,
        commands: queue.Queue[Command],
        events: queue.Queue[Event],
        telemetry_sink: TelemetrySink | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = DEFAULT_SPIN_S,
        realtime_priority: int | None = None,
        contact_force: Callable[[ForceSample, RobotState], float] = axial_force_n,
        snapshot_hz: float = 30.0,
        switch_interval_s: float | None = 0.0005,
        prepare_in_thread: bool = True,
        freeze_gc: bool = True,
        sensor_rate_hz: float | None = None,
        stop_word: StopWordReader | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: must be positive (got {rate_hz})")
        if abs(rate_hz - robot.rate_hz) > 1e-9 * rate_hz:
            raise ValueError(f"rate_hz: {rate_hz:g} Hz, but the robot runs at {robot.rate_hz:g} Hz")
        if not 0 < snapshot_hz <= 30:
            raise ValueError(f"snapshot_hz: must be in (0, 30] (got {snapshot_hz})")
        self.robot = robot
        self.sensor = sensor
        self.limits = limits
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.commands = commands
        self.events = events
        self._sink = telemetry_sink
        self._clock = clock
        self._contact_force = contact_force
        self._snapshot_every_s = 1.0 / snapshot_hz
        self._switch_interval_s = switch_interval_s
        self._prepare_in_thread = prepare_in_thread
        self._freeze_gc = freeze_gc
        self._stop_word = stop_word
        self._early_stops: dict[int, str] = {}
        self._frozen = False
        self._saved_switch_interval: float | None = None
        self.monitor = SafetyMonitor(limits, self.period_s, sensor_rate_hz)
        self.pacer = Pacer(self.period_s, clock, sleep, spin_s)
        self.stats = PeriodStats(self.period_s, limits.overrun_factor)
        self.paced_by_robot = isinstance(robot, SelfPaced) and bool(robot.paces_itself)
        self.realtime = False
        self._realtime_priority = realtime_priority
        self.mode: Mode = "idle"
        self.job: JobRun | None = None
        self._preparing: JobPreparation | None = None
        self._channel: TelemetryChannel | None = None
        self._flushing: list[tuple[int, TelemetryChannel]] = []
        self.jog: JogRun | None = None
        self.backoff: BackOff | None = None
        self._tick_sample: ForceSample | None = None
        self._tick_state: RobotState | None = None
        self._shutdown: tuple[str, float] | None = None
        self._shutdown_request: str | None = None
        self.exit_reason: str | None = None
        self._stack: ExitStack | None = None
        self._t_last: float | None = None
        self._last_phase: str | None = None
        self._last_command: FloatArray | None = None
        self._fault_latched: str | None = None
        self._faulted_this_tick = False
        self.last_fault: str | None = None
        self._gaps = 0
        self.outbox = Outbox(events)
        # Only a plain queue.Queue: a subclass may hand out items its deque does not hold.
        self._command_deque = commands.queue if type(commands) is queue.Queue else None
        self._safety_input = SafetyInput(
            now_s=math.nan,
            moving=False,
            period_s=math.nan,
            robot_connected=False,
            robot_safety="",
            robot_program_running=False,
            pose_act=np.full(6, math.nan),
            sample_present=False,
            force_n=math.nan,
        )
        self._next_snapshot_s = -math.inf
        self.ticks = 0

    # -- lifetime ----------------------------------------------------------------------------

    def open(self) -> None:
        """Connect the robot, then the sensor; start streaming; take SCHED_FIFO if asked."""
        stack = ExitStack()
        try:
            stack.enter_context(self.robot)
            stack.enter_context(self.sensor)
            self.sensor.start()
            stack.callback(self.sensor.stop)
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        if self._realtime_priority is not None:
            self.realtime = try_realtime(self._realtime_priority)
            self.pacer.realtime = self.realtime
        if self._switch_interval_s is not None:
            self._saved_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(self._switch_interval_s)
        if self._freeze_gc:
            # Everything alive now (modules, the plan, the drivers) moves out of the
            # collector's reach: a full collection in the loop then walks only what the loop
            # made since, not the whole interpreter (100 ms with scipy and SQLAlchemy loaded).
            gc.freeze()
            self._frozen = True
        self.pacer.start()

    def request_shutdown(self, reason: str) -> None:
        """Ask the loop to shut down as on a :class:`Shutdown` command, from the next tick.

        Safe from a signal handler: it only sets an attribute the loop reads."""
        self._shutdown_request = reason

    def close(self) -> None:
        """End any job, flush telemetry, release the devices (every step, whatever fails)."""
        now = self._clock()
        reason = self.exit_reason or "worker closed"
        try:
            self._cancel_preparation("failed", f"worker exited: {reason}", now)
            if self.job is not None or self.backoff is not None:
                self._stop_robot()
                self.backoff = None
            if self.job is not None:
                self._end_job("failed", f"worker exited: {reason}", now)
            for job_id, channel in self._flushing:
                report = channel.close(10.0)
                self._emit(
                    TelemetryFlushed(
                        job_id, report.rows, report.chunks, report.dropped, report.errors
                    )
                )
            self._flushing = []
        finally:
            if self._stack is not None:
                stack, self._stack = self._stack, None
                stack.close()
            if self._saved_switch_interval is not None:
                sys.setswitchinterval(self._saved_switch_interval)
                self._saved_switch_interval = None
            if self._frozen:
                gc.unfreeze()
                self._frozen = False
            self._emit(WorkerExited(reason, now))

    def run(self) -> str:
        """:meth:`open`, tick until told to stop or the robot is gone, :meth:`close`; returns
        why it stopped."""
        self.open()
        try:
            while self.tick():
                pass
        except BaseException as e:
            if self.exit_reason is None:
                self.exit_reason = f"worker crashed: {type(e).__name__}: {e}"
            raise
        finally:
            self.close()
        assert self.exit_reason is not None
        return self.exit_reason

    # -- one tick ----------------------------------------------------------------------------

    def tick(self) -> bool:
        """One control cycle; False once the worker should stop (:attr:`exit_reason`)."""
        if self.exit_reason is not None:
            return False
        paced = False
        try:
            paced = self._cycle()
        except RobotCallError as failure:
            self._fault(str(failure), self._clock(), can_move=False)
            if failure.gone:
                self.exit_reason = f"robot gone: {failure}"
        if not paced and self.exit_reason is None:
            if self.paced_by_robot:
                # The robot's own wait did not happen: one period from now, not a backlog.
                self.pacer.start()
            self.pacer.wait()
        return self.exit_reason is None

    def _cycle(self) -> bool:
        # Per tick: the robot calls inlined (each raises as _robot_call would), one
        # SafetyInput reused, the plan's rows read as the lists the sequencer made.
        now = self._clock()
        t_last = self._t_last
        period = math.nan if t_last is None else now - t_last
        self._t_last = now
        if not math.isnan(period):
            self.stats.record(period)
        self.ticks += 1
        self._faulted_this_tick = False
        if self._flushing:
            self._poll_flushing()
        self.outbox.flush()
        robot = self.robot
        fn: Callable[[], object] = robot.start_cycle
        try:
            fn()
        except Exception as e:
            raise RobotCallError("start_cycle", e) from e
        read_state = robot.state
        try:
            state = read_state()
        except Exception as e:
            raise RobotCallError("state", e) from e
        self._tick_state = state
        # Kicked first: whatever this tick does next (a shutdown, a failing servo), the robot
        # side has heard from the loop.
        fn = robot.keepalive
        try:
            fn()
        except Exception as e:
            raise RobotCallError("keepalive", e) from e
        sample, sensor_fault, missing = self._read_sensor(now)
        self._tick_sample = sample
        if self._shutdown_request is not None:
            request, self._shutdown_request = self._shutdown_request, None
            self._handle(Shutdown(request), state, now)
            if self.exit_reason is not None:
                return False
        if self._stop_word is not None:
            stop = self._stop_word.poll()
            if stop is not None:
                self._apply_stop(stop, state, now)
        # A queue.Queue's own deque says it is empty without an exception raised and caught.
        pending = self._command_deque
        if pending is None or pending:
            for _ in range(MAX_COMMANDS_PER_TICK):
                try:
                    command = self.commands.get_nowait()
                except queue.Empty:
                    break
                if isinstance(command, StartJob) and command.job_id in self._early_stops:
                    # Stopped before it got here (the stop word outran the queue): it never
                    # moves.
                    why = self._early_stops.pop(command.job_id)
                    self._emit(JobFinished(command.job_id, "stopped", why, now))
                    continue
                self._handle(command, state, now)
                if self.exit_reason is not None:
                    return False
        if self._preparing is not None and self._preparing.done:
            self._begin_job(state, now)
        force = math.nan
        if sample is not None:
            try:
                force = float(self._contact_force(sample, state))
            except Exception as e:
                sensor_fault = f"force conversion failed: {type(e).__name__}: {e}"
        pose = self._step(now, state, force)
        job = self.job
        jog = self.jog
        backoff = self.backoff
        tick = self._safety_input
        tick.now_s = now
        tick.moving = job is not None or jog is not None or backoff is not None
        tick.period_s = period
        tick.robot_connected = state.connected
        tick.robot_safety = state.safety
        tick.robot_program_running = state.program_running
        tick.pose_act = state.pose_base_tcp
        if sample is None:
            tick.sample_present = False
            tick.wrench_n = None
            tick.sample_t_s = math.nan
            tick.sample_status = 0
        else:
            tick.sample_present = True
            tick.wrench_n = sample.wrench_n
            tick.sample_t_s = sample.t_s
            tick.sample_status = sample.status
        tick.force_n = force
        tick.sensor_fault = sensor_fault
        tick.missing_samples = missing
        tick.command = pose
        tick.retracting = backoff is not None
        tick.freedrive = self.mode == "freedrive"
        tick.away_from_part = jog is not None and jog.away_from_part()
        if job is not None:
            k = job.index
            tick.job_force_cap_n = job.force_cap_n
            tick.phase = job.phase
            tick.plan_position_m = job.p_rows[k]
            tick.plan_axis = job.axis_rows[k]
            tick.plan_offset_m = job.offset_m
            tick.contact_threshold_n = job.recipe.contact_threshold_n
            tick.contact_offset_m = job.seq.contact_offset_m
        else:
            tick.job_force_cap_n = None
            tick.phase = None
            tick.plan_position_m = None
            tick.plan_axis = None
            tick.plan_offset_m = 0.0
            tick.contact_threshold_n = 0.0
            tick.contact_offset_m = math.nan
        monitor = self.monitor
        reason = monitor.check(tick)
        can_move = monitor.last_rule != "robot"
        if reason is None and job is not None and job.fault is not None:
            reason = job.fault
        sent = None if reason is not None else pose
        if sent is not None:
            servo = robot.servo
            try:
                servo(sent)
            except Exception as e:
                raise RobotCallError("servo", e) from e
        monitor.sent(sent)
        # The monitor's copy of what was sent: nothing changes either in place.
        self._last_command = monitor.previous_command
        if job is not None:
            self._record(job, now, period, force, sample, sent, state, failed=reason is not None)
        if reason is not None:
            self._fault(reason, now, can_move=can_move)
        elif job is not None and job.phase == PHASE_DONE:
            self._stop_robot()
            stopped = job.stop_reason is not None
            outcome: JobOutcome = "stopped" if stopped else "done"
            self._end_job(outcome, job.stop_reason or "finished", now)
        if not self._faulted_this_tick:
            self._fault_latched = None
        if self._shutdown is not None:
            self._check_shutdown(now)
        if not now < self._next_snapshot_s:
            self._snapshot(now, force, state)
        fn = robot.wait_cycle
        try:
            fn()
        except Exception as e:
            raise RobotCallError("wait_cycle", e) from e
        return self.paced_by_robot

    def _apply_stop(self, stop: StopRequest, state: RobotState, now: float) -> None:
        """A stop word as the queued ``Stop``/``Abort`` would be handled; answered with its
        seq. A stop for a job that is not the one here (it ended meanwhile) changes nothing."""
        assert self._stop_word is not None
        name = "Abort" if stop.kind == "abort" else "Stop"
        if stop.job_id and stop.job_id != self.job_id:
            # Ended already, or its StartJob is still in the queue behind this: if it comes,
            # the job ends at once.
            self._early_stops[stop.job_id] = "aborted" if stop.kind == "abort" else stop.reason
            while len(self._early_stops) > EARLY_STOPS:
                del self._early_stops[next(iter(self._early_stops))]
            reason = f"job {stop.job_id} is not running here (if it starts, it ends at once)"
            self._emit(CommandRefused(name, reason, now, stop.seq))
        else:
            command = Abort() if stop.kind == "abort" else Stop(stop.reason)
            self._handle(command, state, now)
            if not self._refused:
                self._emit(Acknowledged(name, stop.seq, now))
        self._stop_word.applied(stop.seq)

    def _read_sensor(self, now: float) -> tuple[ForceSample | None, str | None, int]:
        sensor = self.sensor
        try:
            check = getattr(sensor, "check", None)
            if callable(check):
                check(now)
            sample = sensor.latest()
            gaps = sensor.health().gaps
        except Exception as e:
            reason = f"force sensor failed: {type(e).__name__}: {e}"
            if self.backoff is None:  # the back-off does not use the sensor
                self._fault(reason, now)
            return None, reason, 0
        missing = max(gaps - self._gaps, 0)
        self._gaps = gaps
        fault = None
        if getattr(sensor, "faulted", False):
            fault = str(getattr(sensor, "fault_reason", None) or "faulted")
        return sample, fault, missing

    def _step(self, now: float, state: RobotState, force: float) -> FloatArray | None:
        """The mode's pose for this tick; never raises (a bug becomes a fault)."""
        try:
            if self.job is not None:
                return self.job.step(force, state.pose_base_tcp[:3])
            if self.jog is not None:
                if self.jog.expired(now):
                    self._end_jog("jog expired (no refresh)", now)
                    return None
                return self.jog.step()
            backoff = self.backoff
            if backoff is not None:
                if not backoff.started:
                    backoff.begin(state.pose_base_tcp)
                pose = backoff.step()
                if pose is None:
                    self._end_backoff(now)
                return pose
        except Exception as e:
            log.exception("control step failed")
            if self.job is not None:
                self.job.fault = f"control step failed: {type(e).__name__}: {e}"
            else:
                self._fault(f"control step failed: {type(e).__name__}: {e}", now)
        return None

    def _record(
        self,
        job: JobRun,
        now: float,
        period: float,
        force: float,
        sample: ForceSample | None,
        sent: FloatArray | None,
        state: RobotState,
        failed: bool,
    ) -> None:
        phase = "failed" if failed else job.phase
        if phase != self._last_phase:
            self._last_phase = phase
            self._emit(PhaseChanged(job.job_id, phase, now))
        if self._channel is not None:
            wrench = None if sample is None else sample.wrench_n
            self._channel.put(
                job.telemetry_row(now, phase, force, wrench, sent, state.pose_base_tcp, period)
            )

    # -- out ---------------------------------------------------------------------------------

    def _poll_flushing(self) -> None:
        if not self._flushing:
            return
        still = []
        for job_id, channel in self._flushing:
            if channel.done:
                r = channel.close(0.0)
                self._emit(TelemetryFlushed(job_id, r.rows, r.chunks, r.dropped, r.errors))
            else:
                still.append((job_id, channel))
        self._flushing = still

    def _snapshot(self, now: float, force: float, state: RobotState) -> None:
        if now < self._next_snapshot_s:
            return
        self._next_snapshot_s = now + self._snapshot_every_s
        job = self.job
        channel = self._channel
        self._emit(
            Snapshot(
                t=now,
                mode=self.mode,
                phase=None if job is None else job.phase,
                job_id=self.job_id,
                progress=0.0 if job is None else job.progress,
                force_desired_n=0.0 if job is None else job.force_desired_n,
                force_measured_n=force,
                pose_cmd=None if self._last_command is None else self._last_command.copy(),
                pose_act=state.pose_base_tcp.copy(),
                safety=state.safety,
                fault=self.last_fault,
                loop=self.stats.summary(SNAPSHOT_WINDOW),
                telemetry_dropped=0 if channel is None else channel.dropped,
                snapshots_dropped=self.outbox.snapshots_dropped,
                realtime=self.realtime,
            )
        )
