"""The worker's loop in real time: a simulated job of about 10 s at 500 Hz, telemetry to SQLite.

What runs: :class:`app.worker.runner.Worker` on the simulated cell (:class:`SimCell`, UR-like
servo, 0.5 N sensor noise, K_e = 5000 N/m), paced by its own absolute-deadline
:class:`~app.worker.loop.Pacer` (sleep, then a 200 µs spin; SCHED_FIFO if the process may take
it), the telemetry writer committing 0.2 s chunks to a WAL SQLite file with
``synchronous=FULL``, and a second thread reading the events (snapshots at 30 Hz) as the main
process will. The job: three taught points 50 mm apart polished at 20 mm/s and 10 N with
polishcell's controller, from approach to retract.

Prints a markdown table: the loop period's p50/p99/max, the p99 of its error against the
nominal period, overruns (periods longer than 1.5 × nominal), the pacer's late ticks,
telemetry rows, chunks and drops, snapshots, and the process's peak RSS. The machine may be
shared: run it on a quiet one for numbers to compare.

    .venv/bin/python benchmarks/bench_worker.py [--rate-hz 500] [--no-realtime]
"""

from __future__ import annotations

import argparse
import math
import platform
import queue
import resource
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app import schema
from app.db import make_engine
from app.worker.commands import (
    Command,
    Event,
    JobFinished,
    JobPlan,
    Shutdown,
    Snapshot,
    StartJob,
    TelemetryFlushed,
)
from app.worker.limits import SafetyLimits
from app.worker.runner import Worker
from app.worker.telemetry import db_telemetry_sink, job_metrics
from core.job import JobRecipe
from core.planner import PlannerInput, plan_trajectory
from core.poses import quat_from_rotvec
from drivers.sim.devices import SimCell, SimCellConfig
from drivers.sim.robot import SimRobotConfig

DOWN = (0.0, math.pi, 0.0)
JOB_ID = 1


class Script(queue.Queue[Command]):
    """Hands out each command once its condition holds (the operator, in a benchmark)."""

    def __init__(self, script: list[tuple[Callable[[], bool], Command]]) -> None:
        super().__init__()
        self.script = script

    def get_nowait(self) -> Command:
        if self.script and self.script[0][0]():
            return self.script.pop(0)[1]
        raise queue.Empty


def database(directory: Path) -> str:
    url = f"sqlite:///{directory / 'polishcell.sqlite3'}"
    engine = make_engine(url)
    schema.upgrade(engine)
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO paths (id, name, created_at, updated_at, version)"
                " VALUES (1, 'bench', '2026-01-01', '2026-01-01', 1)"
            )
        )
        conn.execute(
            text(
                "INSERT INTO recipes (id, name, description, created_at)"
                " VALUES (1, 'bench', '', '2026-01-01')"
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
        conn.execute(
            text(
                "INSERT INTO jobs (id, path_id, path_version, waypoints, plan_options, cell,"
                " recipe_version_id, state, created_at)"
                " VALUES (1, 1, 1, '[]', '{}', 'sim', 1, 'running', '2026-01-01')"
            )
        )
    engine.dispose()
    return url


def job(rate_hz: float) -> StartJob:
    p = np.array([[0.40 + 0.05 * i, -0.10, 0.0] for i in range(3)])
    q = np.tile(quat_from_rotvec(DOWN), (3, 1))
    traj = plan_trajectory(PlannerInput(p, q, v_max_m_per_s=0.02, rate_hz=rate_hz))
    return StartJob(
        job_id=JOB_ID,
        plan=JobPlan.from_trajectory(traj),
        recipe=JobRecipe(force_n=10.0),
        controller="polishcell",
        servo_lag_s=0.010,
        surface_depth_m=np.linspace(0.0, 0.5e-3, traj.n_samples),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate-hz", type=float, default=500.0)
    parser.add_argument("--no-realtime", action="store_true", help="do not try SCHED_FIFO")
    parser.add_argument("--spin-us", type=float, default=200.0)
    parser.add_argument(
        "--switch-interval-us", type=float, default=500.0, help="sys.setswitchinterval in the loop"
    )
    args = parser.parse_args(argv)
    rate = args.rate_hz
    nominal = 1.0 / rate

    with tempfile.TemporaryDirectory() as tmp:
        url = database(Path(tmp))
        engine = make_engine(url)
        cell = SimCell(
            SimCellConfig(
                robot=SimRobotConfig(rate_hz=rate),
                initial_pose=(0.40, -0.10, 0.01, *DOWN),
            )
        )
        events: queue.Queue[Event] = queue.Queue(maxsize=1000)
        seen: list[Event] = []
        flushed = threading.Event()
        done = threading.Event()

        def read_events() -> None:
            while not done.is_set() or not events.empty():
                try:
                    e = events.get(timeout=0.05)
                except queue.Empty:
                    continue
                seen.append(e)
                if isinstance(e, TelemetryFlushed):
                    flushed.set()

        reader = threading.Thread(target=read_events, daemon=True)
        reader.start()
        worker: Worker
        worker = Worker(
            cell,
            cell.sensor,
            SafetyLimits(),
            rate,
            Script(
                [
                    (lambda: worker.ticks > 10, job(rate)),
                    (lambda: flushed.is_set(), Shutdown()),
                ]
            ),
            events,
            db_telemetry_sink(engine),
            spin_s=args.spin_us * 1e-6,
            switch_interval_s=args.switch_interval_us * 1e-6,
            realtime_priority=None if args.no_realtime else 50,
        )
        t0 = time.perf_counter()
        worker.run()
        wall = time.perf_counter() - t0
        done.set()
        reader.join(5.0)
        metrics = job_metrics(engine, JOB_ID, contact_threshold_n=1.5, nominal_period_s=nominal)
        engine.dispose()

    finished = [e for e in seen if isinstance(e, JobFinished)]
    flush = [e for e in seen if isinstance(e, TelemetryFlushed)]
    snaps = [e for e in seen if isinstance(e, Snapshot)]
    periods = worker.stats.periods()
    error = np.abs(periods - nominal)
    stats = worker.stats.summary()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    outcome = f"{finished[0].state} ({finished[0].reason})" if finished else "none"
    job_s = (finished[0].t - snaps[0].t) if finished and snaps else math.nan

    print(f"# bench_worker — {platform.python_version()} on {platform.machine()}")
    print()
    print(f"SCHED_FIFO: {'granted' if worker.realtime else 'not permitted (normal scheduler)'}")
    print(f"job: {outcome}, {job_s:.2f} s of job in {wall:.2f} s wall, {worker.ticks} ticks")
    print(
        f"job metrics: force RMS error {metrics['force_rms_error_n']:.3f} N, "
        f"overshoot {metrics['force_overshoot_pct']:.1f} %"
    )
    print()
    print("| quantity | value |")
    print("|---|---|")
    print(f"| rate | {rate:g} Hz (period {nominal * 1e6:.0f} µs) |")
    print(f"| loop period p50 | {stats.p50_s * 1e6:.1f} µs |")
    print(f"| loop period p99 | {stats.p99_s * 1e6:.1f} µs |")
    print(f"| loop period max | {stats.max_s * 1e6:.1f} µs |")
    print(f"| period error p99 | {np.percentile(error, 99) * 1e6:.1f} µs |")
    print(f"| period error max | {error.max() * 1e6:.1f} µs |")
    print(f"| overruns (> 1.5 × period) | {stats.overruns} of {stats.count} |")
    print(f"| periods > 2 × nominal | {int(np.sum(periods > 2 * nominal))} |")
    print(f"| pacer late / skipped | {worker.pacer.late} / {worker.pacer.skipped} |")
    if flush:
        f = flush[0]
        print(f"| telemetry rows / chunks | {f.rows} / {f.chunks} |")
        print(f"| telemetry drops | {f.dropped} |")
    print(f"| snapshots (drops) | {len(snaps)} ({worker.outbox.snapshots_dropped}) |")
    print(f"| peak RSS | {rss_mb:.0f} MB |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
