"""The simulated cell's own cost per control cycle, with and without fault drills.

What runs: :class:`drivers.sim.devices.SimCell` (UR-like servo, 0.5 N sensor noise, the tool
pressed 2 mm into the plane) ticked as the worker ticks it (``start_cycle``, ``state``,
``servo``, ``wait_cycle``) on a virtual clock, ``--cycles`` times per case, best of
``--repeat``. The cases: no drill; a drill armed for later (the cell checks its time each
cycle); a frozen reading, a 50 Hz sensor and a surface shift in effect. Prints a markdown table
of CPU µs per cycle (process time, so that a shared machine descheduling the script does not
count; its caches and frequency still do): the differences between rows are what it measures.
It also runs on code from before the drills (every row is then "no drill").

On the shared two-vCPU machine (load average ~12), 5000 cycles, best of 3: 155–167 µs in every
row; the code before the drills, 176–189 µs. The drills cost less than the run-to-run noise.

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
CASES: list[tuple[str, tuple[str, float | None, float | None] | None]] = [
    ("no drill", None),
    ("a drill armed for in an hour", ("link_lost", None, 600.0)),
    ("sensor_frozen in effect", ("sensor_frozen", None, None)),
    ("sensor_rate 50 Hz in effect", ("sensor_rate", 50.0, None)),
    ("surface_shift 1 mm in effect", ("surface_shift", 0.001, None)),
]


def per_cycle_us(drill: tuple[str, float | None, float | None] | None, cycles: int) -> float:
    t = [0.0]
    cell = SimCell(SimCellConfig(initial_pose=PRESSED), clock=lambda: t[0])
    cell.connect()
    cell.sensor.connect()
    cell.sensor.start()
    inject = getattr(cell, "inject", None)  # so the script also runs on code without drills
    if drill is not None and inject is not None:
        inject(*drill)
    pose = np.array(PRESSED)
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
