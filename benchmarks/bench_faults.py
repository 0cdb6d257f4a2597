"""What each fault does to the part: the worker on the simulated cell, in virtual time.

A 10 N job (polishcell's controller, a 50 mm stroke at 20 mm/s, K_e = 5000 N/m, 0.5 N sensor
noise, the default ``SafetyLimits``) polishes for 0.3 s, then one fault is injected:

* force spike: the part jumps 4 mm towards the tool (+20 N)
* frozen sensor: the same 9 N reading, bit for bit, with fresh times
* slow sensor: 22 Hz instead of 500 (each sample fresh enough for the stale rule)
* under-reading sensor: a third of the force
* protective stop: the robot's own stop (the worker cannot move it)
* jog into the part: a 250 mm/s jog down onto the part, from 3 mm above it (no job)

Prints a markdown table: how long after the onset the worker faulted, the first words of the
reason, the largest true force and depth after the onset, and at the end (0.5 s after the
worker is idle again) the true force, the gap between the tool and the part, and how far the
tool backed off.
Deterministic (seeded noise, virtual time): the same numbers on every machine.

    .venv/bin/python benchmarks/bench_faults.py

Measured (the same script run on the code before the back-off and the frozen, rate and push
rules, then after them; "end" is 0.5 s after the worker is idle again):

| fault | before: faulted, true force at the end | after: faulted, true force at the end, gap |
|---|---|---|
| force spike (+4 mm) | 2 ms, 29.9 N | 2 ms, 0.0 N, 0.6 mm |
| frozen sensor (9 N) | never (job done, 67.2 N peak), 44.5 N | 48 ms, 0.0 N, 4.6 mm |
| slow sensor (22 Hz) | never (job done), 0.0 N | 106 ms, 0.0 N, 4.6 mm |
| sensor reads 1/3 | never (job done, 35.5 N peak), 8.3 N | 448 ms, 0.0 N, 4.6 mm |
| protective stop | at once, 9.9 N | at once, 9.9 N (cannot move: says so) |
| jog into the part | 168 ms, 151.2 N | 168 ms, 0.0 N, 8.0 mm |
"""

from __future__ import annotations

import math
import queue
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.worker.commands import Command, Event, Fault, JobFinished, JobPlan, Jog, StartJob
from app.worker.limits import SafetyLimits
from app.worker.loop import VirtualClock
from app.worker.runner import Worker
from core.job import JobRecipe
from core.planner import PlannerInput, plan_trajectory
from core.poses import quat_from_rotvec
from drivers.base import ForceSample
from drivers.sim.devices import SimCell, SimCellConfig, WristSensorConfig

RATE_HZ = 500.0
DOWN = (0.0, math.pi, 0.0)
REST = (0.40, -0.10, 0.003, *DOWN)
RECIPE = JobRecipe(force_n=10.0, standoff_m=0.002, ramp_s=0.5, ramp_down_s=0.3, retract_m=0.005)
AFTER_S = 0.5


class Sensor:
    """The simulated sensor with a real one's faults: frozen, slow, under-reading."""

    def __init__(self, inner: Any, clock: Callable[[], float]) -> None:
        self._inner, self._clock = inner, clock
        self.frozen: np.ndarray | None = None
        self.every, self.scale = 1, 1.0
        self._reads, self._seq = 0, 0
        self._held: ForceSample | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def __enter__(self) -> Sensor:
        self._inner.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.close()

    def latest(self) -> ForceSample | None:
        sample: ForceSample | None = self._inner.latest()
        if sample is None:
            return None
        self._reads += 1
        if self.frozen is not None:
            self._seq += 1
            return ForceSample(self.frozen.copy(), self._seq, self._clock(), 0)
        if self.every > 1:
            if self._held is None or self._reads % self.every == 0:
                self._held = sample
            return self._held
        return replace(sample, wrench_n=sample.wrench_n * self.scale)


def plan() -> JobPlan:
    p = np.array([[0.40, -0.10, 0.0], [0.45, -0.10, 0.0]])
    q = np.tile(quat_from_rotvec(DOWN), (2, 1))
    traj = plan_trajectory(
        PlannerInput(p, q, v_max_m_per_s=0.02, t_acc_s=0.5, t_dec_s=0.5, rate_hz=RATE_HZ)
    )
    return JobPlan.from_trajectory(traj)


def run(name: str, inject: Callable[[SimCell, Sensor, queue.Queue[Command]], None]) -> list[str]:
    vt = VirtualClock(start_s=100.0)
    cell = SimCell(
        SimCellConfig(initial_pose=REST, sensor=WristSensorConfig(noise_n=0.5), seed=1),
        clock=vt.clock,
        sleep=vt.sleep,
    )
    sensor = Sensor(cell.sensor, vt.clock)
    commands: queue.Queue[Command] = queue.Queue()
    events: queue.Queue[Event] = queue.Queue()
    worker = Worker(
        cell,
        sensor,  # type: ignore[arg-type]
        SafetyLimits(),
        RATE_HZ,
        commands,
        events,
        clock=vt.clock,
        sleep=vt.sleep,
        spin_s=0.0,
        switch_interval_s=None,
        prepare_in_thread=False,
        freeze_gc=False,
    )
    seen: list[Event] = []

    def tick() -> None:
        worker.tick()
        while not events.empty():
            seen.append(events.get_nowait())

    worker.open()
    for _ in range(3):
        tick()
    if name != "jog into the part":
        m = plan()
        commands.put(StartJob(1, m, RECIPE, surface_depth_m=np.zeros(m.n_samples)))
        while worker.job is None or worker.job.phase != "polish":
            tick()
        for _ in range(150):
            tick()
    t0 = vt.now_s
    inject(cell, sensor, commands)
    force, depth = [], []
    while not any(isinstance(e, Fault) for e in seen) and vt.now_s - t0 < 10.0:
        tick()
        force.append(cell.force_true_n)
        depth.append(cell.penetration_m)
    fault = next((e for e in seen if isinstance(e, Fault)), None)
    z_fault = cell.state().pose_base_tcp[2]
    # Until the back-off (if any) has finished, then AFTER_S more.
    end_s = vt.now_s + 30.0
    while worker.mode != "idle" and vt.now_s < end_s:
        tick()
        force.append(cell.force_true_n)
        depth.append(cell.penetration_m)
    t_idle = vt.now_s
    while vt.now_s - t_idle < AFTER_S:
        tick()
        force.append(cell.force_true_n)
        depth.append(cell.penetration_m)
    z_end, force_end, gap_end = (
        cell.state().pose_base_tcp[2],
        cell.force_true_n,
        -cell.penetration_m,
    )
    worker.close()
    done = [e for e in seen if isinstance(e, JobFinished)]
    if fault is None:
        outcome = f"no fault; job {done[0].state if done else 'running'}"
        detect = "—"
    else:
        outcome = fault.reason.split(";")[0][:70]
        detect = f"{(fault.t - t0) * 1e3:.0f}"
    backed = (z_end - z_fault) * 1e3
    return [
        name,
        detect,
        outcome,
        f"{max(force):.1f}",
        f"{max(depth) * 1e3:.1f}",
        f"{force_end:.1f}",
        f"{gap_end * 1e3:.1f}",
        f"{backed:.1f}",
        "yes" if fault is not None and "backs off" in fault.reason else "no",
    ]


def main() -> int:
    def spike(cell: SimCell, s: Sensor, c: queue.Queue[Command]) -> None:
        cell.surface_shift_m = 0.004

    def frozen(cell: SimCell, s: Sensor, c: queue.Queue[Command]) -> None:
        s.frozen = np.array([0.05, -0.02, -9.0, 0.0, 0.0, 0.0])

    def slow(cell: SimCell, s: Sensor, c: queue.Queue[Command]) -> None:
        s.every = 23

    def under(cell: SimCell, s: Sensor, c: queue.Queue[Command]) -> None:
        s.scale = 1.0 / 3.0

    def pstop(cell: SimCell, s: Sensor, c: queue.Queue[Command]) -> None:
        cell.arm.safety = "protective_stop"

    def jog(cell: SimCell, s: Sensor, c: queue.Queue[Command]) -> None:
        c.put(Jog(linear_m_per_s=(0.0, 0.0, -0.25)))

    rows = [
        run("force spike (+4 mm)", spike),
        run("frozen sensor (9 N)", frozen),
        run("slow sensor (22 Hz)", slow),
        run("sensor reads 1/3", under),
        run("protective stop", pstop),
        run("jog into the part", jog),
    ]
    head = [
        "fault",
        "faulted after (ms)",
        "reason",
        "max true force (N)",
        "max depth (mm)",
        "true force at the end (N)",
        "gap to the part (mm)",
        "backed off (mm)",
        "back-off",
    ]
    print(f"# bench_faults — {RECIPE.force_n:g} N job, 5000 N/m, default SafetyLimits\n")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
