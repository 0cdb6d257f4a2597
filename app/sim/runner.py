"""One job through the worker's own loop on the simulated cell, in virtual time.

:func:`run_offline` is what ``polishcell simulate``, ``compare`` and the scenarios run. It
builds the cell file's devices (:func:`app.config.cell.build_devices`: the same
:class:`~drivers.sim.devices.SimCell` a served job runs on) and the worker on them
(:func:`app.worker.process.worker_for_cell`: the same limits, rate, contact-force hook and
sensor rate as ``polishcell serve``'s worker), sends it the job's
:class:`~app.worker.commands.StartJob` and ticks it until the job has ended. Every tick is the
worker's :meth:`~app.worker.runner.Worker.tick`: the sequencer, the safety monitor and the
telemetry row, exactly as served. What differs is time, and nothing else:

- a :class:`~app.worker.loop.VirtualClock` is the worker's and the cell's clock: the pacer's
  sleep advances it by the rest of the period at once, so a tick costs only its own work;
- the job is prepared within the tick (a loop that never sleeps would starve a helper thread);
- the interpreter's switch interval and the collector are left alone (no other thread to
  share the GIL with, and the run is not the process's only work).

A fault ends the job ``failed`` with the worker's reason (the force cap, a lost contact, the
workspace box, ...), as it would end a served one; a job still running after
``max_duration_s`` is aborted and reported ``timeout``.

The telemetry is the service's (:data:`app.worker.telemetry.TELEMETRY_COLUMNS`, SI) plus what
only a simulation knows (:data:`SIM_COLUMNS`): the spring's true force and the penetration
behind the sample the tick read. The figures are those a served job stores:
:func:`app.worker.telemetry.metrics_from_telemetry` of these columns (the measured force).
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from app.worker.commands import (
    Abort,
    Command,
    Event,
    JobFinished,
    StartJob,
    TelemetryFlushed,
)
from app.worker.loop import VirtualClock
from app.worker.telemetry import (
    TELEMETRY_COLUMNS,
    TelemetryChannel,
    TelemetryReport,
    metrics_from_telemetry,
)
from core.control import ForceController
from drivers.base import FloatArray
from drivers.sim.devices import SimCell

if TYPE_CHECKING:
    from app.config.cell import CellSpec

__all__ = [
    "COLUMNS",
    "RUN_MARGIN_S",
    "SIM_COLUMNS",
    "OfflineJob",
    "OfflineRun",
    "SimResult",
    "rest_above_start",
    "run_offline",
    "sim_result",
    "true_force_metrics",
]

#: A job may run this much longer than its plan before it is aborted as a timeout, s.
RUN_MARGIN_S = 30.0
#: Snapshots a simulated second in an offline run (the worker's own: 30, for the live view).
OFFLINE_SNAPSHOT_HZ = 1.0
#: Idle ticks before the job is sent: the sensor has a first sample when the job starts, as
#: on a served cell that has been running for a while.
IDLE_TICKS = 3
#: Ticks the loop may take to wind down after an abort (a timeout), at most.
WIND_DOWN_TICKS = 100
#: What only a simulation knows, after the service's columns: the spring's true force along the
#: tool axis (N) and the penetration into the surface (m, negative: clear of it) behind the
#: sample of the tick.
SIM_COLUMNS: tuple[str, ...] = ("force_true_n", "penetration_m")
COLUMNS: tuple[str, ...] = (*TELEMETRY_COLUMNS, *SIM_COLUMNS)


@dataclass(frozen=True, eq=False)
class OfflineJob:
    """One job on a simulated cell.

    Attributes
    ----------
    cell : CellSpec
        A cell file with a ``sim`` robot and a ``sim`` sensor (its ``[sim]`` is the part's
        spring and the servo; its ``[limits]`` apply as on a served cell).
    command : StartJob
        The job, as the service would send it (``surface_depth_m``: the true part along the
        plan; None: the plan is the part).
    seed : int
        The simulated sensor's noise.
    surface_shift_m : callable or None
        ``t_s -> m``: the part moves this far towards the tool along its axis, ``t_s`` after
        the job was sent (a disturbance; :attr:`drivers.sim.devices.SimCell.surface_shift_m`).
    wrap_controller : callable or None
        Given the controller the worker built for the job, returns the one it runs instead (a
        desired-force disturbance around it, :class:`app.sim.scenario.DisturbedController`).
    max_duration_s : float or None
        Abort (outcome ``timeout``) after this much virtual time; default: the plan plus
        :data:`RUN_MARGIN_S`.
    """

    cell: CellSpec
    command: StartJob
    seed: int = 0
    surface_shift_m: Callable[[float], float] | None = None
    wrap_controller: Callable[[ForceController], ForceController] | None = None
    max_duration_s: float | None = None


@dataclass(frozen=True, eq=False)
class OfflineRun:
    """What a job did: its telemetry, how it ended and its figures.

    Attributes
    ----------
    columns : dict
        One array per name of :data:`COLUMNS`, a row per tick of the job; ``t_s`` counts from
        the job's first tick.
    outcome : str
        ``done``, ``stopped``, ``failed`` or ``timeout``.
    reason : str
        The worker's reason for the end (``finished``; a fault's reason).
    metrics : dict
        :func:`~app.worker.telemetry.metrics_from_telemetry` of the columns: a served job's
        figures.
    ticks : int
        Worker ticks run in all (the idle ones before the job included).
    wall_s : float
        The run's wall-clock time, s.
    """

    columns: dict[str, FloatArray]
    outcome: str
    reason: str
    metrics: dict[str, float]
    ticks: int
    wall_s: float
    contact_threshold_n: float

    @property
    def duration_s(self) -> float:
        t = self.columns["t_s"]
        return float(t[-1]) if t.size else 0.0


class _SimChannel:
    """A :class:`~app.worker.telemetry.TelemetryChannel` that keeps the rows in memory and
    adds the cell's true force and penetration to each.

    The worker puts a tick's row before the cell's ``wait_cycle`` senses the next sample, so
    the cell's ``force_true_n`` and ``penetration_m`` at :meth:`put` are those behind the
    sample the tick read. Rows go into float64 blocks (280 bytes a tick, not a tuple of
    Python floats' 1.2 kB: a ten-minute job is 84 MB). Bounded: rows beyond ``max_rows`` are
    dropped and counted.
    """

    BLOCK_ROWS = 65536

    def __init__(self, cell: SimCell, max_rows: int) -> None:
        self._cell = cell
        self._max_rows = max_rows
        self._blocks: list[FloatArray] = []
        self._rows = 0
        self._dropped = 0
        self._finished = False
        self._width = len(COLUMNS)
        self._n_service = len(TELEMETRY_COLUMNS)

    @property
    def accepted(self) -> int:
        return self._rows

    @property
    def dropped(self) -> int:
        return self._dropped

    @property
    def done(self) -> bool:
        return self._finished

    def put(self, row: Sequence[float]) -> bool:
        n = self._rows
        if self._finished or n >= self._max_rows:
            self._dropped += 1
            return False
        block, i = divmod(n, self.BLOCK_ROWS)
        if block == len(self._blocks):
            rows = min(self.BLOCK_ROWS, self._max_rows - n)
            self._blocks.append(np.empty((rows, self._width)))
        out = self._blocks[block][i]
        out[: self._n_service] = row
        out[self._n_service] = self._cell.force_true_n
        out[self._n_service + 1] = self._cell.penetration_m
        self._rows = n + 1
        return True

    def finish(self) -> None:
        self._finished = True

    def close(self, timeout_s: float | None = None) -> TelemetryReport:
        self._finished = True
        return TelemetryReport(0, self._rows, len(self._blocks), self._dropped)

    def columns(self) -> dict[str, FloatArray]:
        if self._blocks:
            data = np.concatenate(self._blocks)[: self._rows]
        else:
            data = np.empty((0, self._width))
        out = {name: data[:, i].copy() for i, name in enumerate(COLUMNS)}
        if out["t_s"].size:
            out["t_s"] -= out["t_s"][0]
        return out


_T = TypeVar("_T")


class _OneThreadQueue(queue.Queue[_T]):
    """A queue for the offline run, where the worker and this runner share one thread: no
    locks taken (a Queue's get_nowait and put_nowait cost a few µs each, twice a tick)."""

    def put_nowait(self, item: _T) -> None:
        self.queue.append(item)

    def put(self, item: _T, block: bool = True, timeout: float | None = None) -> None:
        self.queue.append(item)

    def get_nowait(self) -> _T:
        if not self.queue:
            raise queue.Empty
        item: _T = self.queue.popleft()
        return item


def rest_above_start(cell: CellSpec, command: StartJob, lift_m: float) -> CellSpec:
    """The cell with its arm resting ``lift_m`` back along the plan's first tool axis from its
    first sample, already turned to it: where an offline job starts (a scenario's
    ``robot.start = "approach"``: the recipe's standoff plus ``approach_mm``)."""
    from dataclasses import replace

    from app.config.cell import SimSpec

    plan = command.plan
    p0 = np.asarray(plan.p_base_m[0]) - lift_m * np.asarray(plan.tool_axis_base[0])
    r0 = np.asarray(plan.rotvec_base_tcp[0])
    pose = (float(p0[0]), float(p0[1]), float(p0[2]), float(r0[0]), float(r0[1]), float(r0[2]))
    return replace(cell, sim=replace(cell.sim or SimSpec(), initial_pose=pose))


def run_offline(job: OfflineJob) -> OfflineRun:
    """Run the job to its end on the worker's loop in virtual time; see the module docstring.

    Raises
    ------
    ValueError
        The cell is not simulated (``robot.kind`` and ``sensor.kind`` must be ``sim``), or its
        devices refuse their configuration.
    """
    from app.config.cell import build_devices
    from app.worker.process import worker_for_cell

    cell = job.cell
    if cell.robot.kind != "sim" or cell.sensor.kind != "sim":
        raise ValueError(
            f"cell: {cell.name!r} is not a simulated cell (robot {cell.robot.kind!r}, "
            f"sensor {cell.sensor.kind!r}); offline runs need robot and sensor kind 'sim'"
        )
    wall0 = time.perf_counter()
    vt = VirtualClock()
    robot, sensor = build_devices(
        cell, realtime=False, clock=vt.clock, sleep=vt.sleep, seed=job.seed
    )
    assert isinstance(robot, SimCell)
    period_s = 1.0 / cell.robot.rate_hz
    plan_s = float(job.command.plan.t_s[-1] - job.command.plan.t_s[0])
    limit_s = plan_s + RUN_MARGIN_S if job.max_duration_s is None else job.max_duration_s
    max_ticks = math.ceil(limit_s / period_s) + 1
    channel = _SimChannel(robot, max_ticks + WIND_DOWN_TICKS + 1)
    commands: queue.Queue[Command] = _OneThreadQueue()
    events: queue.Queue[Event] = _OneThreadQueue()

    def sink(_job_id: int) -> TelemetryChannel:
        return channel

    worker = worker_for_cell(
        cell,
        commands,
        events,
        sink,
        None,
        devices=(robot, sensor),
        clock=vt.clock,
        sleep=vt.sleep,
        spin_s=0.0,
        switch_interval_s=None,
        prepare_in_thread=False,
        freeze_gc=False,
        # Nothing reads snapshots here (they feed a served cell's live view, and each one takes
        # percentiles of the last 1024 periods): one a simulated second, not thirty.
        snapshot_hz=OFFLINE_SNAPSHOT_HZ,
    )
    finished: list[JobFinished] = []

    def tick() -> None:
        if not worker.tick():
            raise RuntimeError(f"the worker left its loop: {worker.exit_reason}")
        while True:
            try:
                event = events.get_nowait()
            except queue.Empty:
                return
            if isinstance(event, JobFinished):
                finished.append(event)
            elif isinstance(event, TelemetryFlushed):
                pass

    worker.open()
    try:
        for _ in range(IDLE_TICKS):
            tick()
        t_sent = vt.now_s
        commands.put(job.command)
        wrapped = job.wrap_controller is None
        shift = job.surface_shift_m
        ticks = 0
        while not finished and ticks < max_ticks:
            if shift is not None:
                robot.surface_shift_m = shift(vt.now_s - t_sent)
            tick()
            ticks += 1
            run = worker.job
            if not wrapped and run is not None:
                # The worker's own controller, wrapped before the sequencer first asks it
                # (it takes over at the ramp, ticks after the job began).
                assert job.wrap_controller is not None
                run.controller = run.seq.ctrl = job.wrap_controller(run.controller)
                wrapped = True
        timed_out = not finished
        if timed_out:
            commands.put(Abort())
            for _ in range(WIND_DOWN_TICKS):
                if finished:
                    break
                tick()
    finally:
        worker.close()
    end = finished[0] if finished else None
    if timed_out:
        outcome = "timeout"
        reason = f"still running after {limit_s:g} s"
    else:
        assert end is not None
        outcome, reason = end.state, end.reason
    cols = channel.columns()
    metrics = metrics_from_telemetry(
        cols,
        contact_threshold_n=job.command.recipe.contact_threshold_n,
        nominal_period_s=period_s,
    )
    return OfflineRun(
        columns=cols,
        outcome=outcome,
        reason=reason,
        metrics=metrics,
        ticks=worker.ticks,
        wall_s=time.perf_counter() - wall0,
        contact_threshold_n=job.command.recipe.contact_threshold_n,
    )


def true_force_metrics(run: OfflineRun) -> dict[str, float]:
    """The figures with the spring's true force in place of the sensor's reading: what the
    part felt, without the sensor's noise (only a simulation knows it)."""
    cols = dict(run.columns)
    cols["force_measured_n"] = cols["force_true_n"]
    period = run.columns["loop_period_s"]
    nominal = float(np.nanmedian(period)) if np.isfinite(period).any() else None
    return metrics_from_telemetry(
        cols, contact_threshold_n=run.contact_threshold_n, nominal_period_s=nominal
    )


@dataclass(frozen=True, eq=False)
class SimResult:
    """A run as series for files, plots and tests (m ticks), derived from its telemetry.

    Positions along the force axis (``x_*``) are projections on the tick's planned tool axis
    in the base frame (depth, positive into the surface), metres; ``x_cmd_m`` is NaN on a tick
    that sent nothing. ``metrics`` are a served job's figures (the measured force),
    ``true_metrics`` the same with the true force. ``fault`` is the reason of a job that did
    not end ``done`` (empty otherwise).
    """

    run: OfflineRun
    t_s: FloatArray
    phase: list[str]
    force_desired_n: FloatArray
    force_measured_n: FloatArray
    force_true_n: FloatArray
    penetration_m: FloatArray
    x_ref_m: FloatArray
    x_cmd_m: FloatArray
    x_act_m: FloatArray
    p_act_m: FloatArray
    p_ref_m: FloatArray
    rotvec_act: FloatArray
    tool_axis: FloatArray
    v_plan_m_per_s: FloatArray
    outcome: str
    fault: str
    metrics: dict[str, float]
    true_metrics: dict[str, float]

    @property
    def columns(self) -> dict[str, FloatArray]:
        return self.run.columns


def _xyz(cols: dict[str, FloatArray], prefix: str, names: tuple[str, str, str]) -> FloatArray:
    return np.column_stack([cols[f"{prefix}{n}"] for n in names])


def sim_result(run: OfflineRun) -> SimResult:
    """The series of :class:`SimResult` from a run's telemetry columns."""
    from app.worker.telemetry import phase_names

    c = run.columns
    p_ref = _xyz(c, "plan_", ("x_m", "y_m", "z_m"))
    axis = _xyz(c, "axis_", ("x", "y", "z"))
    p_act = _xyz(c, "act_", ("x_m", "y_m", "z_m"))
    p_cmd = _xyz(c, "cmd_", ("x_m", "y_m", "z_m"))
    return SimResult(
        run=run,
        t_s=c["t_s"],
        phase=phase_names(c["phase"]),
        force_desired_n=c["force_desired_n"],
        force_measured_n=c["force_measured_n"],
        force_true_n=c["force_true_n"],
        penetration_m=c["penetration_m"],
        x_ref_m=np.einsum("ij,ij->i", p_ref, axis),
        x_cmd_m=np.einsum("ij,ij->i", p_cmd, axis),
        x_act_m=np.einsum("ij,ij->i", p_act, axis),
        p_act_m=p_act,
        p_ref_m=p_ref,
        rotvec_act=_xyz(c, "act_", ("rx_rad", "ry_rad", "rz_rad")),
        tool_axis=axis,
        v_plan_m_per_s=c["v_plan_m_per_s"],
        outcome=run.outcome,
        fault="" if run.outcome == "done" else run.reason,
        metrics=run.metrics,
        true_metrics=true_force_metrics(run),
    )
