"""Simulation speed: controller step time, and a 10 s job at 500 Hz on a 100,000-triangle mesh.

The job is the offline run ``polishcell simulate`` makes (:func:`app.sim.runner.run_offline`:
the worker's loop on the built-in ``sim`` cell's devices in virtual time, its safety limits
applied), on a 100k-triangle mesh. Prints markdown tables. Targets: controller step ≤ 5 µs
(median); the mesh job ≥ 69× real time (issue 15: the retired offline model's speed). Medians
of repeated runs, in one process; the machine is shared, so compare ratios within a run rather
than numbers across runs, and prefer the CPU-time columns to the wall-clock ones.

Measured on the shared 2-core machine (``--repeats 3``, load average 5–6), the worker's loop on
the job: before the float fast paths of the simulated devices and the safety monitor (commit
c5400a9) 1,235 ticks per CPU second (810 µs a tick, 2.5× real time on CPU time; 1.7× on the
wall clock); after them 6,370 ticks per CPU second (157 µs a tick, 12.7×; 8.2× on the wall
clock, 7.7× end to end with planning and the mesh). Then the worker's own tick on floats (the
sequencer, its location on the plan, the tick's bookkeeping, the telemetry row; back to back,
load average 13): 5,882 → 6,964 ticks per CPU second, 170 → 144 µs a tick, 11.8× → 13.9× on
CPU time (3.7× → 4.4× on the wall clock); interleaved runs of the job alone, 189 → 152 µs a
tick at best. Same figures, bit for bit, at every step. The 69× target is not met: the
simulated cell is now 44 % of the tick, the safety monitor 16 %, the sequencer and controller
14 % (docs/simulation.md, "Speed").

    .venv/bin/python benchmarks/bench_sim.py [--repeats N]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.config.cell import SimSpec, load_cell_config
from app.sim.runner import OfflineJob, rest_above_start, run_offline
from app.worker.commands import JobPlan, StartJob
from core import control as ctl
from core.contact import SineSurface, SurfaceAlongPath
from core.job import JobRecipe
from core.planner import PlannerInput, PlannerOptions, plan_trajectory
from core.poses import quat_from_two_vectors

#: The offline model this replaced ran this job at 69× real time (issue 15).
TARGET_SPEED = 69.0

RATE_HZ = 500.0
STEP_CALLS = 20_000
GRID = 224  # 2·223² = 99,458 triangles


def controller_step_us(name: str, repeats: int) -> float:
    """Median time of one ``step`` call in µs, over ``repeats`` batches of STEP_CALLS."""
    c = ctl.CONTROLLERS[name]()
    c.reset(1.0 / RATE_HZ, 0.0)
    rng = np.random.default_rng(0)
    forces = (10.0 + rng.normal(0.0, 0.5, STEP_CALLS)).tolist()
    inp = ctl.AxisInput(force_desired_n=10.0, actual_offset_m=0.002)
    times = []
    for _ in range(repeats):
        c.reset(1.0 / RATE_HZ, 0.002)
        t0 = time.perf_counter()
        for f in forces:
            inp.force_measured_n = f
            c.step(inp)
        times.append((time.perf_counter() - t0) / STEP_CALLS * 1e6)
    return statistics.median(times)


def sine_mesh(surface: SineSurface) -> tuple[np.ndarray, np.ndarray]:
    """A height-field mesh of ``surface`` over 0.8 m × 0.4 m, GRID × GRID vertices."""
    xs = np.linspace(-0.1, 0.7, GRID)
    ys = np.linspace(-0.2, 0.2, GRID)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    z = surface.height(gx.ravel(), gy.ravel())
    vertices = np.c_[gx.ravel(), gy.ravel(), z]
    i, j = np.meshgrid(np.arange(GRID - 1), np.arange(GRID - 1), indexing="ij")
    v00 = (i * GRID + j).ravel()
    v10, v01, v11 = v00 + GRID, v00 + 1, v00 + GRID + 1
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return vertices, faces


def taught_points(surface: SineSurface, n: int = 31) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points along x on the surface, tool axis into it along the normal.

    Dense enough (20 mm apart) that the planned curve stays within a few µm of the surface:
    with 9 points over two wavelengths it would cut through it by ±4 mm.
    """
    x = np.linspace(0.0, 0.6, n)
    y = np.zeros(n)
    p = np.c_[x, y, surface.height(x, y)]
    q = quat_from_two_vectors(np.tile([0.0, 0.0, 1.0], (n, 1)), -surface.normal(x, y))
    return p, q


def mesh_job(vertices: np.ndarray, faces: np.ndarray, surface: SineSurface) -> dict[str, float]:
    """Plan, precompute the mesh along the path, run the job: seconds per stage."""
    t0 = time.perf_counter()
    p, q = taught_points(surface)
    traj = plan_trajectory(
        PlannerInput(
            p,
            q,
            duration_s=10.0,
            t_acc_s=1.0,
            t_dec_s=1.0,
            rate_hz=RATE_HZ,
            options=PlannerOptions(fit="composite"),
        )
    )
    t1 = time.perf_counter()
    along = SurfaceAlongPath.from_mesh(
        vertices, faces, traj.t_s, traj.p_base_m, traj.tool_axis_base
    )
    t2 = time.perf_counter()
    cpu2 = time.process_time()
    recipe = JobRecipe(force_n=10.0)
    cell = load_cell_config("sim")
    command = StartJob(
        job_id=1,
        plan=JobPlan.from_trajectory(traj),
        recipe=recipe,
        controller="polishcell",
        servo_lag_s=(cell.sim or SimSpec()).lag_s,
        surface_depth_m=along.depth_m,
    )
    # As a scenario starts it: 10 mm above the standoff point, turned to the plan.
    cell = rest_above_start(cell, command, recipe.standoff_m + 0.01)
    run = run_offline(OfflineJob(cell, command, seed=1))
    t3 = time.perf_counter()
    cpu3 = time.process_time()
    assert run.outcome == "done", run.reason
    return {
        "plan": t1 - t0,
        "mesh": t2 - t1,
        "job": t3 - t2,
        "job_cpu": cpu3 - cpu2,
        "total": t3 - t0,
        "ticks": float(run.columns["t_s"].shape[0]),
        "sim_s": run.duration_s,
        "rms": run.metrics["force_rms_error_n"],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)

    print("# polishcell simulation benchmark\n")
    print(f"- Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(f"- medians of {args.repeats} runs\n")

    print("## Controller step\n")
    print("| controller | step µs (median) | target ≤ 5 µs |")
    print("|---|---|---|")
    for name in sorted(ctl.CONTROLLERS):
        us = controller_step_us(name, args.repeats)
        print(f"| {name} | {us:.2f} | {'PASS' if us <= 5.0 else 'FAIL'} |")

    surface = SineSurface(z0_m=0.0, amplitude_m=0.03, wavelength_m=0.3)
    vertices, faces = sine_mesh(surface)
    mesh_job(vertices, faces, surface)  # warm-up: trimesh builds its ray index lazily
    runs = [mesh_job(vertices, faces, surface) for _ in range(args.repeats)]
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    print(f"\n## 10 s job at 500 Hz on a {faces.shape[0]:,}-triangle mesh\n")
    print("| stage (job_cpu: the job's CPU time, apart from the machine's load) | s (median) |")
    print("|---|---|")
    for stage in ("plan", "mesh", "job", "job_cpu", "total"):
        print(f"| {stage} | {med[stage]:.3f} |")
    speed = med["sim_s"] / med["total"]
    loop_speed = med["sim_s"] / med["job"]
    verdict = "PASS" if speed >= TARGET_SPEED else "FAIL"
    print("\n| the worker's loop | per wall-clock second | per CPU second |")
    print("|---|---|---|")
    print(f"| ticks | {med['ticks'] / med['job']:,.0f} | {med['ticks'] / med['job_cpu']:,.0f} |")
    print(
        f"| × real time | {loop_speed:.1f} | {med['sim_s'] / med['job_cpu']:.1f} |"
        f"\n| µs a tick | {med['job'] / med['ticks'] * 1e6:.0f} | "
        f"{med['job_cpu'] / med['ticks'] * 1e6:.0f} |"
    )
    print(
        f"\n{med['ticks']:.0f} ticks ({med['sim_s']:.1f} s simulated incl. approach and retract), "
        f"{speed:.1f}× real time end to end ({loop_speed:.1f}× for the worker's loop alone, "
        f"{med['job'] / med['ticks'] * 1e6:.0f} µs a tick, "
        f"{med['sim_s'] / med['job_cpu']:.1f}× on the CPU time the loop got); "
        f"target ≥ {TARGET_SPEED:g}×: "
        f"**{verdict}**; force error, RMS {med['rms']:.3f} N (measured, as a served job's)."
    )


if __name__ == "__main__":
    main()
