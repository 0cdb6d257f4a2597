"""Shared pieces of the worker tests: virtual time, a short planned path, a simulated cell, a
worker on them, a robot that records what it is sent, and a migrated database with jobs."""

from __future__ import annotations

import math
import queue
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import Engine, text

from app import schema
from app.db import make_engine
from app.worker.commands import Command, Event, JobPlan, Snapshot, StartJob
from app.worker.limits import SafetyLimits
from app.worker.loop import VirtualClock
from app.worker.runner import Worker
from app.worker.telemetry import TelemetrySink
from core.job import JobRecipe
from core.planner import PlannerInput, Trajectory, plan_trajectory
from core.poses import quat_from_rotvec
from drivers.base import FloatArray
from drivers.sim.devices import SimCell, SimCellConfig, WristSensorConfig

RATE_HZ = 500.0
DOWN_ROTVEC = (0.0, math.pi, 0.0)
#: Where the path starts: on the plane z = 0, tool pointing down.
START = (0.40, -0.10, 0.0)
#: The arm rests 3 mm above the path's first point.
REST_POSE = (START[0], START[1], 0.003, *DOWN_ROTVEC)


def plan_path(
    points: int = 2,
    spacing_m: float = 0.05,
    speed_m_per_s: float = 0.02,
    start: tuple[float, float, float] = START,
) -> Trajectory:
    p = np.array([[start[0] + i * spacing_m, start[1], start[2]] for i in range(points)])
    q = np.tile(quat_from_rotvec(DOWN_ROTVEC), (points, 1))
    return plan_trajectory(
        PlannerInput(p, q, v_max_m_per_s=speed_m_per_s, t_acc_s=0.5, t_dec_s=0.5, rate_hz=RATE_HZ)
    )


@pytest.fixture(scope="session")
def trajectory() -> Trajectory:
    """Two points 50 mm apart at 20 mm/s, 500 Hz: about 3 s of polishing."""
    return plan_path()


#: A quick, stable recipe: short standoff and ramps keep the virtual-time runs short.
RECIPE = JobRecipe(force_n=10.0, standoff_m=0.002, ramp_s=0.5, ramp_down_s=0.3, retract_m=0.005)


def teach_error(traj: Trajectory, mm: float = 0.5) -> FloatArray:
    """The true surface drifts away from the taught path by ``mm`` over its length."""
    return np.linspace(0.0, mm * 1e-3, traj.n_samples)


def start_job(
    traj: Trajectory,
    job_id: int = 1,
    recipe: JobRecipe = RECIPE,
    controller: str = "polishcell",
    gains: dict[str, float] | None = None,
    depth: FloatArray | None = None,
    **kw: Any,
) -> StartJob:
    return StartJob(
        job_id=job_id,
        plan=JobPlan.from_trajectory(traj),
        recipe=recipe,
        controller=controller,
        gains=gains or {},
        surface_depth_m=teach_error(traj) if depth is None else depth,
        **kw,
    )


class RecordingRobot:
    """Passes every call to the robot it wraps and records servo commands and stops."""

    def __init__(self, inner: Any, clock: Callable[[], float]) -> None:
        self._inner = inner
        self._clock = clock
        self.servoed: list[tuple[float, FloatArray]] = []
        self.stops: list[float] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def __enter__(self) -> RecordingRobot:
        self._inner.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.close()

    def servo(self, pose: FloatArray) -> None:
        self.servoed.append((self._clock(), np.array(pose, dtype=float)))
        self._inner.servo(pose)

    def stop(self) -> None:
        self.stops.append(self._clock())
        self._inner.stop()


@dataclass
class Rig:
    """A worker on a simulated cell in virtual time, ticked by the test."""

    vt: VirtualClock
    cell: SimCell
    robot: RecordingRobot
    worker: Worker
    commands: queue.Queue[Command]
    events: queue.Queue[Event]
    seen: list[Event] = field(default_factory=list)

    def send(self, command: Command) -> None:
        self.commands.put(command)

    def drain(self) -> list[Event]:
        while True:
            try:
                self.seen.append(self.events.get_nowait())
            except queue.Empty:
                return self.seen

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            assert self.worker.tick(), self.worker.exit_reason
        self.drain()

    def tick_until(self, predicate: Callable[[], bool], max_s: float = 30.0) -> None:
        """Tick until ``predicate()`` holds; fails after ``max_s`` of virtual time."""
        end = self.vt.now_s + max_s
        while not predicate():
            assert self.vt.now_s < end, f"not reached within {max_s} s of virtual time"
            assert self.worker.tick(), self.worker.exit_reason
            self.drain()

    def events_of(self, kind: type) -> list[Any]:
        self.drain()
        return [e for e in self.seen if isinstance(e, kind)]

    def phase(self) -> str | None:
        job = self.worker.job
        return None if job is None else job.phase

    def non_snapshot_events(self) -> list[Event]:
        return [e for e in self.drain() if not isinstance(e, Snapshot)]


def make_rig(
    limits: SafetyLimits | None = None,
    sink: TelemetrySink | None = None,
    noise_n: float = 0.5,
    seed: int = 0,
    rest_pose: tuple[float, ...] = REST_POSE,
    prepare_in_thread: bool = False,
) -> Rig:
    vt = VirtualClock(start_s=100.0)
    cell = SimCell(
        SimCellConfig(
            initial_pose=rest_pose,  # type: ignore[arg-type]
            sensor=WristSensorConfig(noise_n=noise_n),
            seed=seed,
        ),
        clock=vt.clock,
        sleep=vt.sleep,
    )
    robot = RecordingRobot(cell, vt.clock)
    commands: queue.Queue[Command] = queue.Queue()
    events: queue.Queue[Event] = queue.Queue()
    worker = Worker(
        robot,  # type: ignore[arg-type]
        cell.sensor,
        limits or SafetyLimits(),
        RATE_HZ,
        commands,
        events,
        sink,
        clock=vt.clock,
        sleep=vt.sleep,
        spin_s=0.0,
        switch_interval_s=None,
        prepare_in_thread=prepare_in_thread,
    )
    return Rig(vt, cell, robot, worker, commands, events)


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = make_rig()
    r.worker.open()
    r.tick(3)  # the sensor has samples before anything moves
    yield r
    r.worker.close()


# --- a database with jobs ------------------------------------------------------------------------


def insert_jobs(engine: Engine, ids: tuple[int, ...] = (1, 2, 3)) -> None:
    """The rows a job needs (a path, a recipe version) and jobs with these ids."""
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO paths (id, name, created_at, updated_at, version)"
                " VALUES (1, 'p', '2026-01-01', '2026-01-01', 1)"
            )
        )
        conn.execute(
            text(
                "INSERT INTO recipes (id, name, description, created_at)"
                " VALUES (1, 'r', '', '2026-01-01')"
            )
        )
        conn.execute(
            text(
                "INSERT INTO recipe_versions (id, recipe_id, version, force_n, t_acc_s, t_dec_s,"
                " abrasive_grit, air_pressure_bar, tool_speed_rpm, controller,"
                " controller_gains, ke_nominal_n_per_m, approach_speed_mm_per_s,"
                " contact_threshold_n, force_ramp_s, retract_mm, passes, locked, notes,"
                " created_at) VALUES (1, 1, 1, 10, 1, 1, 240, 3, 8000, 'polishcell', '{}',"
                " 5000, 10, 1.5, 1, 20, 1, TRUE, '', '2026-01-01')"
            )
        )
        for job_id in ids:
            conn.execute(
                text(
                    "INSERT INTO jobs (id, path_id, path_version, waypoints, plan_options, cell,"
                    " recipe_version_id, state, created_at)"
                    " VALUES (:id, 1, 1, '[]', '{}', 'sim', 1, 'running', '2026-01-01')"
                ),
                {"id": job_id},
            )


def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'data' / 'polishcell.sqlite3'}"


@pytest.fixture
def db(tmp_path: Path) -> Iterator[Engine]:
    """A migrated SQLite file with jobs 1–3."""
    engine = make_engine(sqlite_url(tmp_path))
    schema.upgrade(engine)
    insert_jobs(engine)
    yield engine
    engine.dispose()
