"""The cell as the service sees it: its worker, its jobs in motion, and what it reports live.

:class:`CellRuntime` lives in the main process, one per served cell. It owns the
:class:`~app.worker.supervisor.WorkerSupervisor` and turns the worker's events into stored
facts:

- ``PhaseChanged`` → the job's ``phase``;
- ``JobFinished`` → :func:`app.services.jobs.transition` to done, stopped or failed, with the
  worker's reason;
- ``TelemetryFlushed`` → the job's ``metrics`` (docs/reports.md, "Metrics", from the
  committed telemetry);
- the worker's death (``kill -9``, a crash, a lost robot) → the job it was running is failed
  with the reason, its metrics computed from the chunks that were committed; a new worker
  starts idle.

On start-up a job still marked ``running`` for this cell was running when the service went
down: it becomes ``interrupted`` before a worker exists, so nothing can resume it.

Operations (start, jog, freedrive, record, zero) check the actor's role, refuse with the
services' errors (409 when the cell is busy or the job is in the wrong state, 503 when the
worker is not running), write their audit row and, for a start, commit the ``running``
transition *before* the worker hears of the job: the worker's ``JobFinished`` may come back
within milliseconds and must find the job running.

Stops and aborts (:meth:`CellRuntime.stop_now`, :meth:`CellRuntime.stop_job_now`) come first:
they are written to the worker's stop word before any database work, decide "is job N the one
running here" from what this runtime gave the worker and heard back (no query), and leave
their audit row to :class:`app.services.stop_path.StopRecorder`. Only the error answers of a
job stop (404, 409) read the database, on the stop path's own threads
(:class:`app.services.stop_path.StopReads`).

Jog refreshes are not audited: they change nothing (the jog they keep alive was audited when it
started), and a held button sends ten a second.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, select, update
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from app.config.cell import CellSpec
from app.db import WRITE_OPTION, session_scope
from app.live import LiveHub
from app.models import Job, RecipeVersion, User, Waypoint
from app.services import cell_limits
from app.services import jobs as job_svc
from app.services import paths as path_svc
from app.services.common import (
    ConflictError,
    InvalidInputError,
    NotFoundError,
    UnavailableError,
    audit,
    require,
)
from app.services.recipes import controller_kwargs, data_of, job_recipe, runnable
from app.services.sim_part import sim_part_along_plan
from app.services.stop_path import StopReads, StopRecord, StopRecorder, worker_answer
from app.worker.commands import (
    Acknowledged,
    BackOffTool,
    CommandRefused,
    Event,
    Fault,
    Freedrive,
    JobFinished,
    JobPlan,
    Jog,
    JogRefresh,
    JogStop,
    ModeChanged,
    PhaseChanged,
    PoseRecorded,
    RecordPose,
    ResetFault,
    SimFault,
    SimFaultAction,
    SimFaultsReported,
    Snapshot,
    StartJob,
    TelemetryFlushed,
    WorkerExited,
    ZeroSensor,
)
from app.worker.process import WorkerSpec
from app.worker.stop_word import StopKind
from app.worker.supervisor import WorkerSupervisor, WorkerUnavailableError
from app.worker.telemetry import metrics_from_telemetry, read_telemetry
from core.job import JobRecipe
from core.metrics import metrics_to_jsonable
from core.poses import MM_PER_M
from core.validation import Issue
from drivers.base import FaultName
from drivers.sim.faults import FAULTS, after_error, value_error

__all__ = [
    "CONTROL_ROLES",
    "DRILL_ROLES",
    "STOP_ROLES",
    "CellRuntime",
    "PostedStop",
    "interrupt_running_jobs",
]

log = logging.getLogger("polishcell.cell")

#: Who may move the cell by hand (jog, freedrive), record poses and zero the sensor.
CONTROL_ROLES = ("operator", "admin")
#: Who may press stop: anyone signed in. Stopping is always safe, and the person who sees
#: the problem may not be the one who started the job.
STOP_ROLES = ("operator", "engineer", "admin", "mes")
#: Who may run fault drills on the simulated cell.
DRILL_ROLES = ("engineer", "admin")
#: How long an HTTP request waits for the worker to answer a command.
ANSWER_TIMEOUT_S = 2.0
OBJECT_TYPE = "cell"
#: The worker's answers to the last stops, kept for ``GET /cell``'s readers and the benchmark.
RECENT_STOPS = 64
#: Above this force along the tool axis, N, an idle tool stands on the part: the next job's
#: free-space approach would fail on it, and a fault may not be reset. The contact threshold
#: of the recipes the simulated cell runs; a recipe's own threshold applies during its job.
STANDING_CONTACT_N = 2.0


def _mm_rad(pose: Any) -> list[float] | None:
    """A pose in m and rad as a JSON list in mm and rad (None if absent or not finite)."""
    if pose is None:
        return None
    values = [float(v) for v in pose]
    if not all(math.isfinite(v) for v in values):
        return None
    return [v * MM_PER_M for v in values[:3]] + values[3:]


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def snapshot_message(s: Snapshot) -> dict[str, Any]:
    """A snapshot as the websocket and ``GET /cell`` speak it (mm, rad, N, s)."""
    loop = s.loop
    return {
        "type": "snapshot",
        "t_s": s.t,
        "mode": s.mode,
        "phase": s.phase,
        "job_id": s.job_id,
        "progress": _finite(s.progress),
        "force_desired_n": _finite(s.force_desired_n),
        "force_measured_n": _finite(s.force_measured_n),
        "pose_cmd_mm_rad": _mm_rad(s.pose_cmd),
        "pose_act_mm_rad": _mm_rad(s.pose_act),
        "safety": s.safety,
        "fault": s.fault,
        "loop": {
            "periods": int(loop.count),
            "p50_ms": _ms(loop.p50_s),
            "p99_ms": _ms(loop.p99_s),
            "max_ms": _ms(loop.max_s),
            "overruns": int(loop.overruns),
        },
        "telemetry_dropped": s.telemetry_dropped,
        "snapshots_dropped": s.snapshots_dropped,
        "realtime": s.realtime,
    }


def _ms(seconds: float) -> float | None:
    return None if not math.isfinite(seconds) else seconds * 1000.0


def event_message(event: Event) -> dict[str, Any] | None:
    """The websocket form of an event other than a snapshot (None: not for clients)."""
    if isinstance(event, PhaseChanged):
        return {"type": "phase", "job_id": event.job_id, "phase": event.phase, "t_s": event.t}
    if isinstance(event, JobFinished):
        return {
            "type": "job_finished",
            "job_id": event.job_id,
            "state": event.state,
            "reason": event.reason,
            "t_s": event.t,
            "progress": _finite(event.progress),
        }
    if isinstance(event, Fault):
        return {"type": "fault", "reason": event.reason, "job_id": event.job_id, "t_s": event.t}
    if isinstance(event, ModeChanged):
        return {"type": "mode", "mode": event.mode, "reason": event.reason, "t_s": event.t}
    if isinstance(event, CommandRefused):
        return {"type": "refused", "command": event.command, "reason": event.reason}
    if isinstance(event, WorkerExited):
        return {"type": "worker", "state": "exiting", "reason": event.reason}
    if isinstance(event, TelemetryFlushed):
        return {"type": "metrics", "job_id": event.job_id}
    return None


@dataclass(frozen=True)
class PostedStop:
    """A stop the gate wrote to the worker's stop word before its route ran."""

    kind: StopKind
    job_id: int
    seq: int
    answer: Future[Event]
    posted_after_ms: float


def _posted_by(early: PostedStop | None, seq: int) -> str:
    """Who wrote a stop's word, for its audit row: the stop gate or the route."""
    return "gate" if early is not None and early.seq == seq else "route"


def _stop_reason(kind: StopKind, actor: User) -> str:
    return "aborted" if kind == "abort" else f"stopped by {actor.username}"


def interrupt_running_jobs(engine: Engine, cell: str) -> list[int]:
    """Mark every job still ``running`` on ``cell`` as ``interrupted``; their ids.

    Called before the cell's worker starts: such a job was running when the service went
    down, its motion is over, and it must never resume.
    """
    done: list[int] = []
    with session_scope(engine.execution_options(**{WRITE_OPTION: True})) as session:
        found = session.scalars(
            select(Job).where(Job.cell == cell, Job.state == "running").order_by(Job.id)
        ).all()
        for job in found:
            reason = (
                "interrupted: the service stopped while the job ran "
                f"(phase {job.phase or 'unknown'}); it does not resume"
            )
            before = {"state": job.state, "reason": job.reason}
            job_svc.transition(session, None, job, "interrupted", reason)
            audit(session, None, "job.interrupt", "job", job.id, before, {"state": job.state})
            done.append(job.id)
    for job_id in done:
        log.warning("job %d was running when the service stopped: interrupted", job_id)
    return done


def _drill_errors(
    cell: CellSpec, fault: FaultName, value: float | None, after_s: float | None
) -> list[tuple[tuple[str | int, ...], str]]:
    """What is wrong with a drill for this cell, ``[(field, message)]`` (value in API units)."""
    spec = FAULTS[fault]
    wrong = value_error(fault, value, spec.api_per_si, spec.shown_unit or "")
    sim_sensor = cell.sensor.sim
    rate = (sim_sensor.rate_hz if sim_sensor else None) or cell.robot.rate_hz
    if wrong is None and fault == "sensor_rate" and value is not None and not value < rate:
        wrong = Issue("value", f"{value:g} Hz is not below the sensor's {rate:g} Hz", value)
    errors: list[tuple[tuple[str | int, ...], str]] = []
    if wrong is not None:
        errors.append((("value",), wrong))
    late = after_error(after_s)
    if late is not None:
        errors.append((("after_s",), late))
    return errors


@dataclass(frozen=True)
class JogRequest:
    """A jog as the API sends it: mm/s and rad/s in ``frame``."""

    linear_mm_per_s: tuple[float, float, float]
    angular_rad_per_s: tuple[float, float, float]
    frame: str = "base"


class CellRuntime:
    """One served cell: its worker and the bookkeeping around it (module docstring).

    Parameters
    ----------
    engine : Engine
        The service's database.
    cell : CellSpec
    worker_spec : WorkerSpec
    data_dir : Path
        Where workpiece meshes are stored (a simulated cell's surface comes from them).
    run_worker : bool
        False: no worker process (tests of other routes; ``GET /cell`` then says ``off``).
    supervisor_factory : callable
        Builds the supervisor (tests pass one with a stand-in worker).
    """

    def __init__(
        self,
        engine: Engine,
        cell: CellSpec,
        worker_spec: WorkerSpec,
        data_dir: Path,
        *,
        run_worker: bool = True,
        supervisor_factory: Callable[..., WorkerSupervisor] = WorkerSupervisor,
    ) -> None:
        self.engine = engine
        self._write_engine = engine.execution_options(**{WRITE_OPTION: True})
        self.cell = cell
        self.name = cell.name
        self.data_dir = data_dir
        self.run_worker = run_worker
        self.live = LiveHub()
        self.supervisor = supervisor_factory(worker_spec, self._on_event, self._on_exit)
        self._start_lock = threading.Lock()
        self._snapshot: Snapshot | None = None
        self._snapshot_at = 0.0
        self._worker_state = "off" if not run_worker else "starting"
        # The job this runtime gave the worker and has not heard the end of: what a job stop
        # is checked against, without the database.
        self._job_here: int | None = None
        self._stop_reads: StopReads | None = None
        self._stop_reads_lock = threading.Lock()
        self.stop_recorder = StopRecorder(self._write_engine, 1.0 / cell.robot.rate_hz)
        self.recent_stops: deque[dict[str, Any]] = deque(maxlen=RECENT_STOPS)
        # When the service heard of the latest fault (the worker's clock is not the wall's),
        # and the worker's time of the last reset: snapshots before it still carry the fault.
        self._fault_since: datetime | None = None
        self._fault_job: int | None = None
        self._reset_t = -math.inf

    # -- lifetime ----------------------------------------------------------------------------

    def start(self) -> None:
        """Interrupt what was running before; then start the worker."""
        try:
            interrupt_running_jobs(self.engine, self.name)
            self._fit_limits_to_caps()
        except DBAPIError as e:
            # An unmigrated database (``/readyz`` says so): no jobs to interrupt, no limits.
            log.warning("could not look for interrupted jobs or fit the limits: %s", e.orig)
        if self.run_worker:
            self.supervisor.start()

    def _fit_limits_to_caps(self) -> None:
        lowered = cell_limits.fit_to_caps(self.engine, cell_limits.CellCaps.of(self.cell))
        for name, (was, cap) in lowered.items():
            log.warning(
                "cell limit %s was %g, above the cell file's cap: lowered to %g", name, was, cap
            )

    def close(self) -> None:
        if self.run_worker:
            self.supervisor.close()
            self._worker_state = "stopped"
        self.stop_recorder.close()
        with self._stop_reads_lock:
            reads, self._stop_reads = self._stop_reads, None
        if reads is not None:
            reads.close()

    @property
    def stop_reads(self) -> StopReads:
        """The stop path's own reads (made on first use: most apps never need them)."""
        with self._stop_reads_lock:
            if self._stop_reads is None:
                self._stop_reads = StopReads(self.engine)
            return self._stop_reads

    # -- state -------------------------------------------------------------------------------

    @property
    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def status(self) -> dict[str, Any]:
        """``GET /cell``: the cell, its worker, and the latest snapshot (None before one)."""
        snap = self._snapshot
        sup = self.supervisor
        return {
            "name": self.name,
            "description": self.cell.description,
            "robot": self.cell.robot.kind,
            "sensor": self.cell.sensor.kind,
            "rate_hz": self.cell.robot.rate_hz,
            "worker": {
                "state": self._worker_state,
                "pid": sup.pid if self.run_worker else None,
                "starts": sup.starts,
                "last_exit": sup.last_exit,
            },
            "connected": snap is not None and self._worker_state == "running",
            "fault": self._fault_public(snap),
            "contact_threshold_n": STANDING_CONTACT_N,
            "live": None if snap is None else snapshot_message(snap),
            "live_age_s": None if snap is None else max(time.monotonic() - self._snapshot_at, 0),
        }

    def _fault_public(self, snap: Snapshot | None) -> dict[str, Any] | None:
        """The latched fault: its reason, since when (as the service heard it), its job."""
        if snap is None or snap.fault is None or snap.t <= self._reset_t:
            return None
        return {"reason": snap.fault, "since": self._fault_since, "job_id": self._fault_job}

    def _require_idle(self, what: str) -> Snapshot:
        snap = self._snapshot
        if not self.run_worker or self._worker_state != "running" or snap is None:
            raise UnavailableError(
                f"cannot {what}: the cell's worker is {self._worker_state} "
                f"({self.supervisor.last_exit or 'no report yet'})"
            )
        return snap

    # -- jobs --------------------------------------------------------------------------------

    def start_job(self, session: Session, actor: User, job_id: int) -> Job:
        """``ready`` → ``running`` and the worker starts it (module docstring).

        Commits ``session``. 409: the job is not ready, is for another cell, or the cell is
        busy (another job, a jog, freedrive); 503: no worker; 422: the plan or the recipe
        refuses now.
        """
        require(actor, job_svc.WRITE_ROLES)
        job = job_svc.get_job(session, actor, job_id)
        if job.cell != self.name:
            raise ConflictError(
                f"job {job.id} is for cell {job.cell!r}; this service runs cell {self.name!r}"
            )
        if job.state != "ready":
            hint = ": release it first" if job.state == "draft" else ""
            raise ConflictError(f"job {job.id} is {job.state}: only a ready job can start{hint}")
        snap = self._require_idle("start a job")
        version = session.get(RecipeVersion, job.recipe_version_id)
        assert version is not None  # a foreign key
        checked = runnable(session, version)
        if checked.errors:
            raise ConflictError(
                f"job {job.id} cannot start: recipe version {version.id} may not run: "
                + "; ".join(dict.fromkeys(msg for _loc, msg in checked.errors))
            )
        command = self._start_command(session, actor, job, version, checked.job_recipe)
        with self._start_lock:
            running = session.scalar(
                select(Job.id).where(Job.cell == self.name, Job.state == "running").limit(1)
            )
            if running is not None:
                raise ConflictError(
                    f"cell {self.name!r} is running job {running}: one job at a time"
                )
            snap = self._snapshot or snap
            if snap.mode != "idle":
                busy = f"job {snap.job_id}" if snap.job_id is not None else snap.mode
                raise ConflictError(f"cell {self.name!r} is busy ({busy})")
            before = {"state": job.state, "reason": job.reason}
            job_svc.transition(session, actor, job, "running")
            audit(session, actor, "job.start", "job", job.id, before, {"state": job.state})
            # Before the commit: from then on a stop of this job must find it here.
            self._job_here = job.id
            try:
                session.commit()
            except BaseException:
                self._job_here = None
                raise
            try:
                self.supervisor.send(command)
            except WorkerUnavailableError as e:
                self._job_here = None
                job_svc.transition(session, None, job, "failed", f"could not reach the worker: {e}")
                session.commit()
                raise UnavailableError(str(e)) from None
        log.info("job %d started by %s", job.id, actor.username)
        return job

    def _start_command(
        self,
        session: Session,
        actor: User,
        job: Job,
        version: RecipeVersion,
        recipe: JobRecipe | None = None,
    ) -> StartJob:
        """The worker's command for ``job``. ``recipe`` is the version's JobRecipe as
        :func:`app.services.recipes.runnable` checked it; without one (a command written for
        the worker by hand) it is built unchecked and the worker's own check refuses it."""
        data = data_of(version)
        options = dict(job.plan_options)
        # The plan is sampled at the loop's period: the cell's rate, whatever the job was
        # validated at (a CB3 runs at 125 Hz, an e-Series at 500).
        options["rate_hz"] = self.cell.robot.rate_hz
        try:
            traj = path_svc.plan_poses(
                np.asarray(job.waypoints, dtype=np.float64),
                v_max_mm_per_s=version.v_max_mm_per_s,
                duration_s=version.duration_s,
                t_acc_s=version.t_acc_s,
                t_dec_s=version.t_dec_s,
                **options,
            )
        except InvalidInputError as e:
            raise ConflictError(f"job {job.id} cannot start: its path does not plan: {e}") from None
        part = None
        if self.cell.sim is not None:
            part = sim_part_along_plan(session, actor, job, traj, self.data_dir)
        return StartJob(
            job_id=job.id,
            plan=JobPlan.from_trajectory(traj),
            recipe=job_recipe(data) if recipe is None else recipe,
            controller=version.controller,
            gains=controller_kwargs(data),
            servo_lag_s=self.cell.robot.servo_lag_s,
            surface_depth_m=None if part is None else part.depth_m,
            surface_bounds_m=None if part is None else part.bounds_m,
        )

    def _running_job(self, session: Session, actor: User, job_id: int) -> Job:
        job = job_svc.get_job(session, actor, job_id)
        if job.cell != self.name:
            raise ConflictError(f"job {job.id} is for cell {job.cell!r}, not {self.name!r}")
        if job.state != "running":
            raise ConflictError(f"job {job.id} is {job.state}: only a running job can stop")
        return job

    # -- stops: before anything else ----------------------------------------------------------

    def _post_stop(
        self, kind: StopKind, job_id: int, reason: str, arrival_ns: int
    ) -> tuple[int, Future[Event], float]:
        """Write the stop word; its seq, the worker's answer to come, and how long after the
        request's arrival it was written (ms: the service's own part of the delay)."""
        try:
            seq, answer = self.supervisor.post_stop(kind, job_id, reason, arrival_ns)
        except WorkerUnavailableError as e:
            raise UnavailableError(str(e)) from None
        posted_after_ms = round((time.monotonic_ns() - arrival_ns) / 1e6, 3)
        answer.add_done_callback(
            lambda done: self._stop_answered(seq, kind, job_id, arrival_ns, done)
        )
        return seq, answer, posted_after_ms

    def post_stop_early(
        self, actor: User, kind: StopKind, job_id: int, arrival_ns: int
    ) -> PostedStop | None:
        """The stop gate's write (:mod:`app.api.stop_gate`): the stop word, before routing.

        The gate has checked the credential, its CSRF token, the role and the scope; this
        checks only what needs no query: ``job_id`` (0: whatever moves) is the job this runtime
        gave the worker. None when it is not, or no worker runs: the route then answers as
        it would have (404, 409, 503) and writes nothing twice.
        """
        if job_id and job_id != self._job_here:
            return None
        try:
            seq, answer, posted = self._post_stop(
                kind, job_id, _stop_reason(kind, actor), arrival_ns
            )
        except UnavailableError:
            return None
        return PostedStop(kind, job_id, seq, answer, posted)

    def _posted(
        self, early: PostedStop | None, kind: StopKind, job_id: int, actor: User, arrival_ns: int
    ) -> tuple[int, Future[Event], float]:
        """The gate's write of this very stop, else a write now."""
        if early is not None and (early.kind, early.job_id) == (kind, job_id):
            return early.seq, early.answer, early.posted_after_ms
        return self._post_stop(kind, job_id, _stop_reason(kind, actor), arrival_ns)

    def _stop_answered(
        self, seq: int, kind: str, job_id: int, arrival_ns: int, done: Future[Event]
    ) -> None:
        """The worker's answer to a stop, to the live feed (on the pump thread)."""
        event = None if done.cancelled() or done.exception() is not None else done.result()
        message = {
            "type": "stop",
            "seq": seq,
            "kind": kind,
            "job_id": job_id or None,
            "arrival_s": arrival_ns / 1e9,
            "t_s": event.t if isinstance(event, Acknowledged | CommandRefused) else None,
            **worker_answer(event, arrival_ns, 1.0 / self.cell.robot.rate_hz),
        }
        self.recent_stops.append(message)
        self.live.publish(message)

    def stop_now(
        self,
        actor: User,
        arrival_ns: int,
        touches: list[Any] | None = None,
        early: PostedStop | None = None,
    ) -> dict[str, Any]:
        """Stop whatever moves (a job ramps down and retracts, a jog stops); always allowed.

        Written to the worker's stop word first (by the stop gate already: ``early``); the
        audit row follows (no database here). ``arrival_ns``: the request's arrival,
        CLOCK_MONOTONIC. 503 if there is no worker.
        """
        return self._cell_stop("stop", actor, arrival_ns, touches, early)

    def abort_now(
        self,
        actor: User,
        arrival_ns: int,
        touches: list[Any] | None = None,
        early: PostedStop | None = None,
    ) -> dict[str, Any]:
        """Halt whatever moves now: no ramp-down, no retract (a job ends ``stopped``,
        "aborted"); always allowed, like :meth:`stop_now`. The tool stays where it is."""
        return self._cell_stop("abort", actor, arrival_ns, touches, early)

    def _cell_stop(
        self,
        kind: StopKind,
        actor: User,
        arrival_ns: int,
        touches: list[Any] | None,
        early: PostedStop | None,
    ) -> dict[str, Any]:
        require(actor, STOP_ROLES)
        seq, answer, posted = self._posted(early, kind, 0, actor, arrival_ns)
        snap = self._snapshot
        after = {
            "mode": None if snap is None else snap.mode,
            "stop_seq": seq,
            "posted_after_ms": posted,
            "posted_by": _posted_by(early, seq),
        }
        record = StopRecord(
            actor, f"cell.{kind}", OBJECT_TYPE, self.name, after, answer, arrival_ns, touches or []
        )
        self.stop_recorder.record(record)
        return self.status()

    async def stop_job_now(
        self,
        actor: User,
        job_id: int,
        *,
        abort: bool,
        arrival_ns: int,
        touches: list[Any] | None = None,
        early: PostedStop | None = None,
    ) -> dict[str, Any]:
        """Ask the worker to stop (ramp down, retract) or abort (stop now) job ``job_id``.

        The job must be the one this runtime gave the worker (no query); else the answer is
        an error, read on the stop path's own threads: 404 no such job, 409 not running here,
        503 no worker. ``early``: the stop gate wrote the word already. The job's end arrives
        with the worker's ``JobFinished``; the audit row follows. Returns what the 202 says.
        """
        require(actor, job_svc.WRITE_ROLES)
        kind: StopKind = "abort" if abort else "stop"
        gated = early is not None and (early.kind, early.job_id) == (kind, job_id)
        if not gated and job_id != self._job_here:
            await self.stop_reads.run(self._not_running_here, actor, job_id)
        seq, answer, posted = self._posted(early, kind, job_id, actor, arrival_ns)
        after = {
            "requested": kind,
            "stop_seq": seq,
            "posted_after_ms": posted,
            "posted_by": _posted_by(early, seq),
        }
        self.stop_recorder.record(
            StopRecord(
                actor, f"job.{kind}", "job", job_id, after, answer, arrival_ns, touches or []
            )
        )
        return {
            "id": job_id,
            "state": "running",
            "requested": kind,
            "stop_seq": seq,
            "arrival_s": arrival_ns / 1e9,
        }

    def _not_running_here(self, session: Session, actor: User, job_id: int) -> None:
        """Why job ``job_id`` cannot be stopped here, as the service error; returns only if it
        became the worker's job meanwhile (a start that was committing)."""
        job = self._running_job(session, actor, job_id)
        if job_id == self._job_here:
            return
        if not self.supervisor.alive:
            raise UnavailableError("the cell's worker is not running (it restarts by itself)")
        raise ConflictError(
            f"job {job.id} is not running on the cell any more: it has just ended and its "
            "state follows"
        )

    # -- the cell by hand --------------------------------------------------------------------

    def _send(self, command: Any) -> None:
        try:
            self.supervisor.send(command)
        except WorkerUnavailableError as e:
            raise UnavailableError(str(e)) from None

    def _ask(self, make: Callable[[int], Any]) -> Event:
        try:
            future: Future[Event] = self.supervisor.request(make)
        except WorkerUnavailableError as e:
            raise UnavailableError(str(e)) from None
        try:
            answer = future.result(ANSWER_TIMEOUT_S)
        except FutureTimeout:
            self.supervisor.forget(future)
            raise UnavailableError(
                f"the cell's worker did not answer within {ANSWER_TIMEOUT_S:g} s"
            ) from None
        except WorkerUnavailableError as e:
            raise UnavailableError(str(e)) from None
        if isinstance(answer, CommandRefused):
            raise ConflictError(f"the cell refused: {answer.reason}")
        return answer

    def jog(self, session: Session, actor: User, request: JogRequest) -> dict[str, Any]:
        """Start or change a hold-to-run jog (it expires unless refreshed)."""
        require(actor, CONTROL_ROLES)
        self._require_idle("jog")
        limits = self.cell.limits
        errors = []
        v = math.hypot(*request.linear_mm_per_s)
        w = math.hypot(*request.angular_rad_per_s)
        v_max = limits.jog_max_speed_m_per_s * MM_PER_M
        if v > v_max * (1 + 1e-9):
            errors.append(
                (
                    ("linear_mm_per_s",),
                    f"linear_mm_per_s: {v:.4g} mm/s is above the cell's jog limit of "
                    f"{v_max:g} mm/s",
                )
            )
        if w > limits.jog_max_angular_speed_rad_per_s * (1 + 1e-9):
            errors.append(
                (
                    ("angular_rad_per_s",),
                    f"angular_rad_per_s: {w:.4g} rad/s is above the cell's jog limit of "
                    f"{limits.jog_max_angular_speed_rad_per_s:g} rad/s",
                )
            )
        if not (math.isfinite(v) and math.isfinite(w)):
            errors.append((("linear_mm_per_s",), "linear_mm_per_s: must be finite"))
        if errors:
            raise InvalidInputError(errors)
        linear = tuple(float(x) / MM_PER_M for x in request.linear_mm_per_s)
        angular = tuple(float(x) for x in request.angular_rad_per_s)
        self._ask(
            lambda rid: Jog(
                linear,  # type: ignore[arg-type]
                angular,  # type: ignore[arg-type]
                request.frame,  # type: ignore[arg-type]
                request_id=rid,
            )
        )
        audit(
            session,
            actor,
            "cell.jog",
            OBJECT_TYPE,
            self.name,
            None,
            {
                "linear_mm_per_s": list(request.linear_mm_per_s),
                "angular_rad_per_s": list(request.angular_rad_per_s),
                "frame": request.frame,
            },
        )
        return self.status()

    def jog_refresh(self, actor: User) -> None:
        require(actor, CONTROL_ROLES)
        self._send(JogRefresh())

    def jog_stop(self, session: Session, actor: User) -> dict[str, Any]:
        require(actor, CONTROL_ROLES)
        self._send(JogStop())
        audit(session, actor, "cell.jog_stop", OBJECT_TYPE, self.name, None, None)
        return self.status()

    def freedrive(self, session: Session, actor: User, on: bool) -> dict[str, Any]:
        require(actor, CONTROL_ROLES)
        self._require_idle("switch freedrive")
        self._ask(lambda rid: Freedrive(on, request_id=rid))
        audit(session, actor, "cell.freedrive", OBJECT_TYPE, self.name, None, {"on": on})
        return self.status()

    def zero_sensor(self, session: Session, actor: User) -> dict[str, Any]:
        require(actor, CONTROL_ROLES)
        self._require_idle("zero the sensor")
        self._ask(lambda rid: ZeroSensor(request_id=rid))
        audit(session, actor, "cell.zero_sensor", OBJECT_TYPE, self.name, None, None)
        return self.status()

    def reset_fault(self, session: Session, actor: User) -> dict[str, Any]:
        """Acknowledge and clear the latched fault; 409 naming each condition not met (the
        cell idles, the robot can move, the tool is off the part). Nothing resumes."""
        require(actor, CONTROL_ROLES)
        snap = self._require_idle("reset the fault")
        fault = self._fault_public(snap)
        if fault is None:
            raise ConflictError("there is no fault to reset")
        answer = self._ask(lambda rid: ResetFault(STANDING_CONTACT_N, request_id=rid))
        if isinstance(answer, Acknowledged):
            self._reset_t = max(self._reset_t, answer.t)
        since = fault["since"]
        before = {"fault": fault["reason"], "since": None if since is None else since.isoformat()}
        audit(session, actor, "cell.fault_reset", OBJECT_TYPE, self.name, before, {"fault": None})
        return self.status()

    def back_off(self, session: Session, actor: User, distance_mm: float) -> dict[str, Any]:
        """The tool backs off ``distance_mm`` along minus its own axis (idle only; 409 if the
        cell is busy or the robot cannot move); a stop ends it."""
        require(actor, CONTROL_ROLES)
        self._require_idle("back the tool off")
        self._ask(lambda rid: BackOffTool(distance_mm / MM_PER_M, request_id=rid))
        snap = self._snapshot
        force = None if snap is None else _finite(snap.force_measured_n)
        after = {"distance_mm": distance_mm, "force_before_n": force}
        audit(session, actor, "cell.back_off", OBJECT_TYPE, self.name, None, after)
        return self.status()

    def record(self, session: Session, actor: User, path_id: int) -> Waypoint:
        """Append the robot's actual TCP pose to a path as a hand-guided waypoint."""
        require(actor, CONTROL_ROLES)
        path_svc.get_path(session, actor, path_id)  # 404 before the robot is asked
        self._require_idle("record a pose")
        answer = self._ask(lambda rid: RecordPose(path_id, request_id=rid))
        assert isinstance(answer, PoseRecorded)
        pose = answer.pose_base_tcp
        point = path_svc.WaypointData(
            x=pose[0] * MM_PER_M,
            y=pose[1] * MM_PER_M,
            z=pose[2] * MM_PER_M,
            rx=pose[3],
            ry=pose[4],
            rz=pose[5],
            source="hand_guided",
        )
        return path_svc.append_waypoint(session, actor, path_id, point)

    def sim_fault(
        self,
        session: Session,
        actor: User,
        action: SimFaultAction,
        fault: FaultName | None = None,
        value: float | None = None,
        after_s: float | None = None,
    ) -> SimFaultsReported:
        """Inject, clear or report the simulated cell's fault drills (``value`` in the
        fault's API unit, :attr:`drivers.sim.faults.FaultSpec.shown_unit`). 404 on a real
        cell, 422 for a bad drill (the field and the reason), 503 without a worker, 409 if
        the worker refuses; an inject or a clear is audited."""
        require(actor, DRILL_ROLES if action != "report" else job_svc.READ_ROLES)
        if self.cell.robot.kind != "sim":
            raise NotFoundError(
                f"cell {self.name!r} has a real robot ({self.cell.robot.kind}): fault drills "
                "are for the simulated cell only"
            )
        si = value
        if action == "inject":
            if fault is None:
                raise InvalidInputError([(("fault",), "fault: required to inject a drill")])
            errors = _drill_errors(self.cell, fault, value, after_s)
            if errors:
                raise InvalidInputError(errors)
            si = None if value is None else value / FAULTS[fault].api_per_si
        self._require_idle("run a fault drill")
        answer = self._ask(lambda rid: SimFault(action, fault, si, after_s, request_id=rid))
        if not isinstance(answer, SimFaultsReported):
            raise UnavailableError("the cell's worker did not report its fault drills")
        if action != "report":
            after: dict[str, Any] | None = None
            if action == "inject":
                after = {"fault": fault, "value": value, "after_s": after_s}
            audit(session, actor, f"cell.sim_fault.{action}", OBJECT_TYPE, self.name, None, after)
        return answer

    # -- events (the supervisor's pump thread) ------------------------------------------------

    def _on_event(self, event: Event) -> None:
        if isinstance(event, Snapshot):
            self._snapshot = event
            self._snapshot_at = time.monotonic()
            if self._worker_state != "running":
                self._worker_state = "running"
                self.live.publish({"type": "worker", "state": "running"})
            self.live.publish(snapshot_message(event))
            return
        if isinstance(event, Acknowledged):
            return
        if isinstance(event, Fault):
            self._fault_since = datetime.now(UTC)
            self._fault_job = event.job_id
        # The database work goes to the bookkeeping thread, in order and retried while the
        # database is busy (app/services/stop_path.py): this pump must keep hearing the worker.
        later = self.stop_recorder.later
        if isinstance(event, PhaseChanged):
            later(f"job {event.job_id} phase {event.phase}", lambda: self._store_phase(event))
        elif isinstance(event, JobFinished):
            if event.job_id == self._job_here:
                self._job_here = None
            later(f"job {event.job_id} {event.state}", lambda: self._store_finished(event))
        elif isinstance(event, TelemetryFlushed):
            later(f"job {event.job_id} metrics", lambda: self._store_metrics(event.job_id, event))
        elif isinstance(event, WorkerExited):
            self._worker_state = "stopping"
        message = event_message(event)
        if message is not None:
            self.live.publish(message)

    def _store_phase(self, event: PhaseChanged) -> None:
        with session_scope(self._write_engine) as session:
            session.execute(
                update(Job)
                .where(Job.id == event.job_id, Job.state == "running")
                .values(phase=event.phase)
                .execution_options(synchronize_session=False)
            )

    def _store_finished(self, event: JobFinished) -> None:
        with session_scope(self._write_engine) as session:
            job = session.get(Job, event.job_id)
            if job is None or job.state != "running":
                log.warning(
                    "job %s finished (%s) but is stored as %s: left as it is",
                    event.job_id,
                    event.state,
                    None if job is None else job.state,
                )
                return
            before = {"state": job.state, "reason": job.reason}
            job_svc.transition(session, None, job, event.state, event.reason)
            telemetry: dict[str, Any] = {
                "rows": event.telemetry_rows,
                "dropped": event.telemetry_dropped,
            }
            if math.isfinite(event.progress):
                # How far the polish got: the job page's "40 % of the path", not its phase's.
                telemetry["polished_fraction"] = event.progress
            job.metrics = {"telemetry": telemetry}
            audit(session, None, f"job.{event.state}", "job", job.id, before, {"state": job.state})
        log.info("job %d %s: %s", event.job_id, event.state, event.reason)

    def _store_metrics(self, job_id: int, flushed: TelemetryFlushed | None) -> None:
        """The job's metrics from its committed telemetry (and the writer's counts)."""
        with session_scope(self._write_engine) as session:
            job = session.get(Job, job_id)
            if job is None:
                return
            version = session.get(RecipeVersion, job.recipe_version_id)
            threshold = 0.5 if version is None else float(version.contact_threshold_n)
            committed = 0
            try:
                cols = read_telemetry(self.engine, job_id)
                committed = len(cols["t_s"])
                metrics = metrics_from_telemetry(
                    cols,
                    contact_threshold_n=threshold,
                    nominal_period_s=1.0 / self.cell.robot.rate_hz,
                )
                values: dict[str, Any] = dict(metrics_to_jsonable(metrics))
            except Exception as e:
                log.exception("metrics of job %d failed", job_id)
                values = {"error": f"{type(e).__name__}: {e}"}
            telemetry = dict((job.metrics or {}).get("telemetry", {}))
            telemetry["committed_rows"] = committed
            if flushed is not None:
                telemetry.update(
                    rows=flushed.rows,
                    chunks=flushed.chunks,
                    dropped=flushed.dropped,
                    errors=list(flushed.errors),
                )
            values["telemetry"] = telemetry
            job.metrics = values

    def _on_exit(self, exitcode: int | None, reason: str) -> None:
        """The worker is gone: fail the job it ran (module docstring)."""
        self._worker_state = "restarting" if self.run_worker else "off"
        self._snapshot = None
        self._job_here = None
        # After the job ends and metrics already queued (in order, retried: stop_path.py).
        self.stop_recorder.later(
            f"the jobs of the worker that stopped ({reason})", lambda: self._fail_running(reason)
        )

    def _fail_running(self, reason: str) -> None:
        failed: list[int] = []
        with session_scope(self._write_engine) as session:
            for job in session.scalars(
                select(Job).where(Job.cell == self.name, Job.state == "running")
            ).all():
                text = f"the worker stopped during the job ({job.phase or 'starting'}): {reason}"
                before = {"state": job.state, "reason": job.reason}
                job_svc.transition(session, None, job, "failed", text)
                audit(session, None, "job.failed", "job", job.id, before, {"state": job.state})
                failed.append(job.id)
        for job_id in failed:
            log.error("job %d failed: the worker stopped (%s)", job_id, reason)
            self.live.publish(
                {
                    "type": "job_finished",
                    "job_id": job_id,
                    "state": "failed",
                    "reason": reason,
                    "t_s": None,
                }
            )
            self.stop_recorder.later(
                f"job {job_id} metrics", functools.partial(self._store_metrics, job_id, None)
            )
        self.live.publish({"type": "worker", "state": "down", "reason": reason})
