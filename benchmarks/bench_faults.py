"""What each fault does to the part: the worker on the simulated cell, in virtual time.

A 10 N job (polishcell's controller, a 50 mm stroke at 20 mm/s, K_e = 5000 N/m, 0.5 N sensor
noise, the default ``SafetyLimits``) polishes for 0.3 s, then one fault is injected. The rig is
the worker tests' (``tests/worker/conftest.py:make_rig``) and the drills are the simulated
cell's own (``SimCell.inject``, what ``POST /cell/sim/faults`` arms on a served cell), except
the under-reading sensor, which the cell has no drill for (the tests' ``TamperedSensor``):

* force spike: the part jumps 4 mm towards the tool (+20 N; ``surface_shift``)
* frozen sensor: its last reading, bit for bit, with fresh times (``sensor_frozen``)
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
rules, then after them; "end" is 0.5 s after the worker is idle again; the frozen sensor then
read a fixed 9 N, now the cell's drill freezes the last reading: the same 48 ms, 9.9 N peak):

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

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.worker.commands import Fault, JobFinished, Jog
from tests.worker.conftest import RECIPE, Rig, make_rig, plan_path, start_job
from tests.worker.test_worker_safety import TamperedSensor

AFTER_S = 0.5
#: The noise of the cell's sensor, N per axis, and its seed.
NOISE_N, SEED = 0.5, 1


def run(name: str, inject: Callable[[Rig, TamperedSensor], None]) -> list[str]:
    """One drill on the worker tests' rig (tests/worker/conftest.py: the default
    ``SafetyLimits``, a ``SimCell`` resting 3 mm above the path's start, virtual time): polish
    for 0.3 s, inject, tick until the worker is idle again and ``AFTER_S`` more."""
    rig = make_rig(noise_n=NOISE_N, seed=SEED)
    # Only the under-reading sensor needs this: SimCell.inject has no such drill.
    sensor = TamperedSensor(rig.cell.sensor, rig.vt.clock)
    rig.worker.sensor = sensor
    cell, vt = rig.cell, rig.vt
    rig.worker.open()
    rig.tick(3)
    if name != "jog into the part":
        traj = plan_path()
        rig.send(start_job(traj, recipe=RECIPE, depth=np.zeros(traj.n_samples)))
        rig.tick_until(lambda: rig.phase() == "polish")
        rig.tick(150)
    t0 = vt.now_s
    inject(rig, sensor)
    force, depth = [], []

    def tick() -> None:
        rig.tick()
        force.append(cell.force_true_n)
        depth.append(cell.penetration_m)

    while not rig.events_of(Fault) and vt.now_s - t0 < 10.0:
        tick()
    faults = rig.events_of(Fault)
    fault = faults[0] if faults else None
    z_fault = cell.state().pose_base_tcp[2]
    # Until the back-off (if any) has finished, then AFTER_S more.
    end_s = vt.now_s + 30.0
    while rig.worker.mode != "idle" and vt.now_s < end_s:
        tick()
    t_idle = vt.now_s
    while vt.now_s - t_idle < AFTER_S:
        tick()
    z_end, force_end, gap_end = (
        cell.state().pose_base_tcp[2],
        cell.force_true_n,
        -cell.penetration_m,
    )
    rig.worker.close()
    done = rig.events_of(JobFinished)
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
    # The cell's own drills (SimCell.inject, as POST /cell/sim/faults arms them on a served
    # cell); only the under-reading sensor is tampered with here.
    def spike(rig: Rig, s: TamperedSensor) -> None:
        rig.cell.inject("surface_shift", 0.004)

    def frozen(rig: Rig, s: TamperedSensor) -> None:
        rig.cell.inject("sensor_frozen")

    def slow(rig: Rig, s: TamperedSensor) -> None:
        rig.cell.inject("sensor_rate", 22.0)

    def under(rig: Rig, s: TamperedSensor) -> None:
        s.scale = 1.0 / 3.0

    def pstop(rig: Rig, s: TamperedSensor) -> None:
        rig.cell.inject("protective_stop")

    def jog(rig: Rig, s: TamperedSensor) -> None:
        rig.send(Jog(linear_m_per_s=(0.0, 0.0, -0.25)))

    rows = [
        run("force spike (+4 mm)", spike),
        run("frozen sensor (its last reading)", frozen),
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
