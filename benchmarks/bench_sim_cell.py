"""The simulated cell's own cost per control cycle, with and without fault drills.

What runs: :class:`drivers.sim.devices.SimCell` (UR-like servo, 0.5 N sensor noise, the tool
pressed 2 mm into the plane) ticked as the worker ticks it (``start_cycle``, ``state``,
``servo``, ``wait_cycle``) on a virtual clock, ``--cycles`` times per case, best of
``--repeat``. The cases: no drill; a drill armed for later (the cell checks its time each
cycle); a frozen reading, a 50 Hz sensor and a surface shift in effect; a job's surface along a
minute of plan with the tool pressed on it, and with the tool at home far from it (its
footprint test, docs/simulation.md). Prints a markdown table
of CPU µs per cycle (process time, so that a shared machine descheduling the script does not
count; its caches and frequency still do): the differences between rows are what it measures.
It also runs on code from before the drills (every row is then "no drill").

On the shared two-vCPU machine (load average ~12), 5000 cycles, best of 3: 155–167 µs in every
row; the code before the drills, 176–189 µs. The drills cost less than the run-to-run noise.
The footprint (load average ~11–15, 5000 cycles, best of 3): a job's surface 142–156 µs with
the tool pressed, 130–148 µs at home; the code before it 153 and 155 µs (and 435 N at home).
Within the same noise (the rows without a surface moved 140–216 µs in those runs).

    .venv/bin/python benchmarks/bench_sim_cell.py [--cycles 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.sim.devices import SimCell, SimCellConfig

PRESSED = (0.4, -0.1, -0.002, 0.0, math.pi, 0.0)
#: The arm's home in the default cell file: 300 mm above the plane, far from any job's part.
HOME = (-0.5, 0.3, 0.3, 0.0, math.pi, 0.0)
CASES: list[tuple[str, tuple[str, float | None, float | None] | None]] = [
    ("no drill", None),
    ("a drill armed for in an hour", ("link_lost", None, 600.0)),
    ("sensor_frozen in effect", ("sensor_frozen", None, None)),
    ("sensor_rate 50 Hz in effect", ("sensor_rate", 50.0, None)),
    ("surface_shift 1 mm in effect", ("surface_shift", 0.001, None)),
]


#: A job's surface along a minute of plan (30,000 samples at 500 Hz, 20 mm/s along x from the
#: pressed point, depth 0), the tool pressed on it or at home, far from it (the approach).
SURFACE_CASES = [
    ("a job's surface, the tool pressed on it", PRESSED),
    ("a job's surface, the tool at home far from it", HOME),
]


def _job_surface(cell: SimCell) -> None:
    m = 30_000
    p = np.c_[np.linspace(0.4, 0.4 + 0.02 * 60, m), np.full(m, -0.1), np.zeros(m)]
    axis = np.tile([0.0, 0.0, -1.0], (m, 1))
    cell.use_job_surface(cell.prepare_job_surface(p, axis, np.zeros(m)))


def per_cycle_us(
    drill: tuple[str, float | None, float | None] | None,
    cycles: int,
    pose_base_tcp: tuple[float, ...] = PRESSED,
    job_surface: bool = False,
) -> float:
    t = [0.0]
    cell = SimCell(SimCellConfig(initial_pose=pose_base_tcp), clock=lambda: t[0])  # type: ignore[arg-type]
    cell.connect()
    cell.sensor.connect()
    cell.sensor.start()
    inject = getattr(cell, "inject", None)  # so the script also runs on code without drills
    if drill is not None and inject is not None:
        inject(*drill)
    if job_surface:
        _job_surface(cell)
    pose = np.array(pose_base_tcp)
    start = time.process_time()  # CPU time: a shared machine descheduling us does not count
    for _ in range(cycles):
        t[0] += 0.002
        cell.start_cycle()
        cell.state()
        cell.servo(pose)
        cell.wait_cycle()
    return (time.process_time() - start) / cycles * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"python {platform.python_version()}, {args.cycles} cycles, best of {args.repeat}\n")
    print("| case | µs per cycle |")
    print("|---|---|")
    for name, drill in CASES:
        best = min(per_cycle_us(drill, args.cycles) for _ in range(args.repeat))
        print(f"| {name} | {best:.1f} |")
    for name, where in SURFACE_CASES:
        best = min(
            per_cycle_us(None, args.cycles, where, job_surface=True) for _ in range(args.repeat)
        )
        print(f"| {name} | {best:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
