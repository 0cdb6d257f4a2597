"""Planner benchmark: polishcell's ``plan_trajectory`` beside the same work done with scipy.

Run from the repository root::

    .venv/bin/python benchmarks/bench_plan.py [--repeats N]

Cases, all sampled at 500 Hz:

* **Table 1, 500 Hz, 30 s** — the paper's Table 1 (10 taught poses), ``duration_s = 30``,
  ``t_acc_s = t_dec_s = 2`` (hexic), default options (fit ``interpolate``, timing ``accurate``):
  15,001 samples. Reference: ``make_interp_spline(u_chord, p, k=3)`` + dense cumulative arc
  length + ``np.interp`` for ``u(s)`` + ``RotationSpline`` in arc length.
* **Table 1, composite** — the same with fit ``composite`` (for information).
* **200-point path, approximate** — a seeded 200-point sweep over a curved surface, fit
  ``approximate`` of degree 9, ``v_max = 100 mm/s``. Reference: ``make_splprep`` smoothing
  spline + dense arc length + ``RotationSpline``.

Both sides use :class:`core.profile.HexicProfile` for ``s(t)`` and :func:`core.planner.time_grid`
for the sample times, so the speed profile is identical and not part of the comparison. Both
produce positions, wxyz quaternions (hemisphere-continuous), UR rotation vectors, tool axes and
the tool's angular speed at every sample.

Timing: ``time.perf_counter``, one warm-up, then the two sides alternate for ``--repeats`` runs
each (GC off while timing); median and min are reported. The ratio is
``reference median / polishcell median``: above 1 polishcell is faster.

A third table times :func:`core.planner.plan_summary` (what ``POST /paths/{id}/plan``
returns: every number and warning of the trajectory, without its poses) beside
``plan_trajectory`` on each case's accurate row, alternating the two the same way.

Accuracy (computed once, outside the timing): the cruise-phase speed error, i.e. the
finite-difference speed ``|Δp|/Δt`` of the sampled positions for ``t1 < t < t2`` against the
planned ``v_max``, as max |error| and RMS in percent, for polishcell with both timing laws
(``accurate`` and the paper's ``quintic`` u(s)) and for the scipy reference.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import numpy.typing as npt
import scipy
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import make_interp_spline, make_splprep
from scipy.spatial.transform import Rotation, RotationSpline

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from core.planner import (  # noqa: E402
    PlannerInput,
    PlannerOptions,
    Trajectory,
    TrajectorySummary,
    plan_summary,
    plan_trajectory,
    time_grid,
)
from core.poses import pq_from_ur_pose_mm  # noqa: E402
from core.profile import HexicProfile  # noqa: E402
from core.timing import TimingMethod  # noqa: E402

FloatArray = npt.NDArray[np.float64]

TABLE1_CSV = ROOT / "tests" / "fixtures" / "paper-table1.csv"
RATE_HZ = 500.0
TABLE1_DURATION_S = 30.0
TABLE1_RAMP_S = 2.0
SWEEP_POINTS = 200
SWEEP_SEED = 20250901
SWEEP_NOISE_MM = 0.05
SWEEP_V_MAX_M_PER_S = 0.100
SWEEP_RAMP_S = 1.0
SWEEP_DEGREE = 9
#: Dense grid of the reference's cumulative arc length (trapezoid on |B'(u)|).
DENSE_GRID = 20_001
GOAL_MS = 20.0
DEFAULT_REPEATS = 21


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


def load_table1_mm() -> FloatArray:
    """Paper Table 1 as UR poses (n, 6): mm and rad."""
    return np.asarray(np.loadtxt(TABLE1_CSV, skiprows=1, delimiter=","), dtype=np.float64)


def sweep_path_mm(n: int = SWEEP_POINTS, seed: int = SWEEP_SEED) -> FloatArray:
    """A deterministic taught sweep (n, 6) over the curved surface ``z = 40 mm·sin(2π x/600)``.

    600 mm along x with a gentle 25 mm bow in y (no serpentine), the tool z axis into the
    surface (minus the surface normal), the tool x axis along the path; 0.05 mm Gaussian noise
    on the positions (seeded), orientations exact.
    """
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 600.0, n)
    k = 2.0 * math.pi / 600.0
    z = 40.0 * np.sin(k * x)
    dz = 40.0 * k * np.cos(k * x)
    y = 25.0 * np.sin(math.pi * x / 600.0)
    dy = 25.0 * math.pi / 600.0 * np.cos(math.pi * x / 600.0)
    pos = np.column_stack([-900.0 + x, 150.0 + y, 250.0 + z])
    normal = np.column_stack([-dz, np.zeros(n), np.ones(n)])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tangent = np.column_stack([np.ones(n), dy, dz])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)  # ⟂ normal: z depends on x only
    z_tool = -normal
    y_tool = np.cross(z_tool, tangent)
    R = np.stack([tangent, y_tool, z_tool], axis=-1)  # columns: tool axes in the base frame
    rotvec = Rotation.from_matrix(R).as_rotvec()
    pos += rng.normal(0.0, SWEEP_NOISE_MM, size=pos.shape)
    return np.asarray(np.hstack([pos, rotvec]), dtype=np.float64)


@dataclass(frozen=True)
class Motion:
    """How to move: exactly one of ``duration_s`` and ``v_max_m_per_s``."""

    t_acc_s: float
    t_dec_s: float
    duration_s: float | None = None
    v_max_m_per_s: float | None = None
    rate_hz: float = RATE_HZ

    def profile(self, length_m: float) -> HexicProfile:
        if self.duration_s is not None:
            t3 = self.duration_s
            return HexicProfile.from_times(length_m, self.t_acc_s, t3 - self.t_dec_s, t3)
        assert self.v_max_m_per_s is not None
        return HexicProfile.from_speed(length_m, self.v_max_m_per_s, self.t_acc_s, self.t_dec_s)


# --------------------------------------------------------------------------------------------
# The two implementations
# --------------------------------------------------------------------------------------------


def polishcell_plan(poses_mm: FloatArray, motion: Motion, options: PlannerOptions) -> Trajectory:
    """polishcell from UR poses to samples."""
    return plan_trajectory(planner_input(poses_mm, motion, options))


def polishcell_summary(
    poses_mm: FloatArray, motion: Motion, options: PlannerOptions
) -> TrajectorySummary:
    """polishcell's summary of the same plan, without its poses (what the API's plan returns)."""
    return plan_summary(planner_input(poses_mm, motion, options))


def planner_input(poses_mm: FloatArray, motion: Motion, options: PlannerOptions) -> PlannerInput:
    p, q = pq_from_ur_pose_mm(poses_mm)
    return PlannerInput(
        p_base_m=p,
        q_base_tcp=q,
        v_max_m_per_s=motion.v_max_m_per_s,
        duration_s=motion.duration_s,
        t_acc_s=motion.t_acc_s,
        t_dec_s=motion.t_dec_s,
        rate_hz=motion.rate_hz,
        options=options,
    )


@dataclass(frozen=True)
class ReferenceTrajectory:
    t_s: FloatArray
    p_base_m: FloatArray
    q_base_tcp: FloatArray
    rotvec_base_tcp: FloatArray
    tool_axis_base: FloatArray
    omega_rad_per_s: FloatArray
    s_m: FloatArray
    v_m_per_s: FloatArray
    u: FloatArray
    profile: HexicProfile

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])


def reference_plan(
    poses_mm: FloatArray, motion: Motion, smoothing_m2: float | None = None
) -> ReferenceTrajectory:
    """The same work from scipy's building blocks.

    Position: ``make_interp_spline(u_chord, p, k=3)`` (``smoothing_m2 is None``) or the
    smoothing spline ``make_splprep(p.T, u=u_chord, k=3, s=smoothing_m2)``. Arc length:
    ``|B'(u)|`` on a dense grid of DENSE_GRID points, ``cumulative_trapezoid``; ``u(s)`` by
    ``np.interp``. Orientation: ``RotationSpline`` with knot times = arc length at the taught
    points, evaluated at every sample (rotation and angular rate).
    """
    p = poses_mm[:, :3] / 1000.0
    rotations = Rotation.from_rotvec(poses_mm[:, 3:])
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1)
    u_data = np.concatenate([[0.0], np.cumsum(chords)])
    u_data /= u_data[-1]

    u_grid = np.linspace(0.0, 1.0, DENSE_GRID)
    if smoothing_m2 is None:
        curve = make_interp_spline(u_data, p, k=3)
        speed = np.linalg.norm(curve.derivative()(u_grid), axis=1)
    else:
        curve, _ = make_splprep(p.T, u=u_data, k=3, s=smoothing_m2)
        speed = np.linalg.norm(curve.derivative()(u_grid), axis=0)
    s_grid = cumulative_trapezoid(speed, u_grid, initial=0.0)
    length = float(s_grid[-1])
    knots_s = np.interp(u_data, u_grid, s_grid)

    profile = motion.profile(length)
    t = time_grid(profile.duration_s, motion.rate_hz)
    prof = profile.evaluate(t)
    u = np.interp(prof.s_m, s_grid, u_grid)
    pos = curve(u)
    if smoothing_m2 is not None:
        pos = pos.T

    spline = RotationSpline(knots_s, rotations)
    rot = spline(prof.s_m)
    omega = np.linalg.norm(spline(prof.s_m, 1), axis=1) * np.abs(prof.v_m_per_s)
    quat = rot.as_quat(scalar_first=True)
    dots = np.einsum("ij,ij->i", quat[1:], quat[:-1])
    sign = np.concatenate([[1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))])
    quat *= sign[:, None]
    return ReferenceTrajectory(
        t_s=t,
        p_base_m=np.ascontiguousarray(pos),
        q_base_tcp=quat,
        rotvec_base_tcp=rot.as_rotvec(),
        tool_axis_base=rot.as_matrix()[:, :, 2],
        omega_rad_per_s=omega,
        s_m=prof.s_m,
        v_m_per_s=prof.v_m_per_s,
        u=u,
        profile=profile,
    )


# --------------------------------------------------------------------------------------------
# Measurement
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Timing:
    median_s: float
    min_s: float


def time_pair(
    a: Callable[[], object], b: Callable[[], object], repeats: int
) -> tuple[Timing, Timing]:
    """Warm both up once, then alternate them (order swapped every round) with GC off."""
    a()
    b()
    ta: list[float] = []
    tb: list[float] = []
    gc_was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for i in range(repeats):
            order = ((a, ta), (b, tb)) if i % 2 == 0 else ((b, tb), (a, ta))
            for fn, out in order:
                t0 = time.perf_counter()
                fn()
                out.append(time.perf_counter() - t0)
    finally:
        if gc_was_enabled:
            gc.enable()
    return (
        Timing(statistics.median(ta), min(ta)),
        Timing(statistics.median(tb), min(tb)),
    )


@dataclass(frozen=True)
class SpeedError:
    n_cruise: int
    max_pct: float
    rms_pct: float


def cruise_speed_error(t_s: FloatArray, p_m: FloatArray, profile: HexicProfile) -> SpeedError:
    """``|Δp|/Δt`` between consecutive samples with both inside ``(t1, t2)``, against v_max."""
    v_fd = np.linalg.norm(np.diff(p_m, axis=0), axis=1) / np.diff(t_s)
    cruise = (t_s[:-1] > profile.t1_s) & (t_s[1:] < profile.t2_s)
    err = (v_fd[cruise] - profile.v_max_m_per_s) / profile.v_max_m_per_s * 100.0
    return SpeedError(
        int(cruise.sum()), float(np.max(np.abs(err))), float(np.sqrt(np.mean(err**2)))
    )


@dataclass(frozen=True)
class Case:
    name: str
    poses_mm: FloatArray
    motion: Motion
    options: PlannerOptions
    smoothing_m2: float | None
    reference_label: str
    goal_ms: float | None = None


def cases() -> list[Case]:
    table1 = load_table1_mm()
    sweep = sweep_path_mm()
    table1_motion = Motion(
        t_acc_s=TABLE1_RAMP_S, t_dec_s=TABLE1_RAMP_S, duration_s=TABLE1_DURATION_S
    )
    sweep_motion = Motion(
        t_acc_s=SWEEP_RAMP_S, t_dec_s=SWEEP_RAMP_S, v_max_m_per_s=SWEEP_V_MAX_M_PER_S
    )
    # Smoothing bound for make_splprep: expected Σ|noise|² over all points and 3 axes.
    smoothing = SWEEP_POINTS * 3 * (SWEEP_NOISE_MM / 1000.0) ** 2
    interp_ref = "make_interp_spline k=3 + trapz arc length + RotationSpline"
    splprep_ref = "make_splprep k=3 (s = 3nσ²) + trapz arc length + RotationSpline"
    return [
        Case(
            "Table 1, 500 Hz, 30 s",
            table1,
            table1_motion,
            PlannerOptions(),
            None,
            interp_ref,
            GOAL_MS,
        ),
        Case(
            "Table 1 composite, 500 Hz, 30 s",
            table1,
            table1_motion,
            PlannerOptions(fit="composite"),
            None,
            interp_ref,
        ),
        Case(
            "200-point path, approximate",
            sweep,
            sweep_motion,
            PlannerOptions(fit="approximate", degree=SWEEP_DEGREE),
            smoothing,
            splprep_ref,
        ),
    ]


def with_timing(options: PlannerOptions, timing: TimingMethod) -> PlannerOptions:
    return PlannerOptions(
        fit=options.fit,
        degree=options.degree,
        parametrization=options.parametrization,
        timing=timing,
        spin=options.spin,
    )


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def ms(x: float) -> str:
    return f"{x * 1e3:.2f}"


def header(repeats: int) -> list[str]:
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        affinity = os.cpu_count() or 0
    coretype = os.environ.get("OPENBLAS_CORETYPE")
    coretype_text = f"`{coretype}`" if coretype else "unset"
    return [
        "# polishcell planner benchmark",
        "",
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}",
        f"- Machine: {platform.machine()} {platform.system()} {platform.release()}, "
        f"CPU count {os.cpu_count()} (usable {affinity})",
        f"- OPENBLAS_CORETYPE: {coretype_text} (it may be set on this machine; it pins "
        "OpenBLAS's kernel choice and so can shift BLAS-bound timings)",
        f"- Rate {RATE_HZ:g} Hz; timing: time.perf_counter, 1 warm-up, then {repeats} runs of "
        "each side, alternating, GC off; median (min) in ms",
        "- Speed profile s(t): core.profile.HexicProfile and core.planner.time_grid on both "
        "sides (identical, not part of the comparison)",
        f"- Reference arc length: |B'(u)| on {DENSE_GRID:,} points, cumulative_trapezoid, "
        "np.interp for u(s)",
        "- Both sides output positions, wxyz quaternions (hemisphere-continuous), rotation "
        "vectors, tool axes and angular speed per sample; polishcell timings include "
        "pq_from_ur_pose_mm, input validation and its plan warnings",
        "",
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument(
        "--repeats",
        type=int,
        default=DEFAULT_REPEATS,
        help=f"timed runs of each side per row (default {DEFAULT_REPEATS}; use at least 15)",
    )
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")

    t_start = time.perf_counter()
    lines = header(args.repeats)

    perf_rows: list[str] = []
    acc_rows: list[str] = []
    summary: list[str] = []
    summary_rows: list[str] = []
    all_not_slower = True
    for case in cases():
        ref_fn = partial(reference_plan, case.poses_mm, case.motion, case.smoothing_m2)
        ref = ref_fn()
        ref_err = cruise_speed_error(ref.t_s, ref.p_base_m, ref.profile)
        laws: tuple[TimingMethod, ...] = ("accurate", "quintic")
        for law in laws:
            opts = with_timing(case.options, law)
            pc_fn = partial(polishcell_plan, case.poses_mm, case.motion, opts)
            traj = pc_fn()
            pc_timing, r_timing = time_pair(pc_fn, ref_fn, args.repeats)
            ratio = r_timing.median_s / pc_timing.median_s
            ratio_min = r_timing.min_s / pc_timing.min_s
            not_slower = ratio >= 1.0
            # The reference inverts a dense arc-length table, which is the accurate law's work;
            # the paper's quintic law is timed for information, not held to the reference.
            like_for_like = law == "accurate"
            if like_for_like:
                all_not_slower &= not_slower
            goal_text = "—"
            if case.goal_ms is not None and law == "accurate":
                met = pc_timing.median_s * 1e3 < case.goal_ms
                goal_text = f"{'PASS' if met else 'FAIL'} (< {case.goal_ms:g} ms)"
                summary.append(
                    f"- **{case.name}** (fit {opts.fit}, timing {law}): polishcell "
                    f"{ms(pc_timing.median_s)} ms median vs scipy reference "
                    f"{ms(r_timing.median_s)} ms → measured ratio reference/polishcell = "
                    f"**{ratio:.2f}** ({'polishcell faster' if not_slower else 'polishcell slower'}"
                    f"); 20 ms goal: **{'PASS' if met else 'FAIL'}**, not slower than reference: "
                    f"**{'PASS' if not_slower else 'FAIL'}**"
                )
            perf_rows.append(
                f"| {case.name} | {opts.fit}"
                f"{f' deg {opts.degree}' if opts.degree else ''} / {law} "
                f"| {traj.n_samples:,} / {ref.n_samples:,} "
                f"| {ms(pc_timing.median_s)} ({ms(pc_timing.min_s)}) "
                f"| {ms(r_timing.median_s)} ({ms(r_timing.min_s)}) "
                f"| {ratio:.2f} | {ratio_min:.2f} | {goal_text} "
                f"| {('PASS' if not_slower else 'FAIL') if like_for_like else 'n/a (info)'} |"
            )
            if like_for_like:
                sum_fn = partial(polishcell_summary, case.poses_mm, case.motion, opts)
                s_timing, f_timing = time_pair(sum_fn, pc_fn, args.repeats)
                summary_rows.append(
                    f"| {case.name} | {ms(s_timing.median_s)} ({ms(s_timing.min_s)}) "
                    f"| {ms(f_timing.median_s)} ({ms(f_timing.min_s)}) "
                    f"| {f_timing.median_s / s_timing.median_s:.2f} |"
                )
            err = cruise_speed_error(traj.t_s, traj.p_base_m, traj.profile)
            codes = sorted({w.code for w in traj.warnings})
            acc_rows.append(
                f"| {case.name} | polishcell {law} | {traj.length_m:.4f} "
                f"| {traj.profile.v_max_m_per_s * 1e3:.3f} | {err.n_cruise:,} "
                f"| {err.max_pct:.3g} | {err.rms_pct:.3g} | {', '.join(codes) or '—'} |"
            )
        acc_rows.append(
            f"| {case.name} | scipy reference | {ref.profile.length_m:.4f} "
            f"| {ref.profile.v_max_m_per_s * 1e3:.3f} | {ref_err.n_cruise:,} "
            f"| {ref_err.max_pct:.3g} | {ref_err.rms_pct:.3g} | — |"
        )

    lines += [
        "## Planning time",
        "",
        "| Case | polishcell fit / timing law | samples (polishcell / ref) "
        "| polishcell median (min) ms | scipy ref median (min) ms | ratio ref/polishcell (median) "
        "| ratio (min) | goal | not slower than ref (median) |",
        "|---|---|---|---|---|---|---|---|---|",
        *perf_rows,
        "",
        "References: "
        + "; ".join(
            f"{c.name}: {c.reference_label}"
            for c in cases()
            if c.name != "Table 1 composite, 500 Hz, 30 s"
        )
        + " (the composite row uses the Table 1 reference). Ratio > 1: polishcell is faster. "
        "Each row's reference is re-timed alongside it. The reference inverts a dense "
        "arc-length table like the accurate law; quintic rows are for information.",
        "",
        "## The summary without poses (`plan_summary`, what `POST /paths/{id}/plan` returns)",
        "",
        "| Case (timing accurate) | plan_summary median (min) ms "
        "| plan_trajectory median (min) ms | ratio (median) |",
        "|---|---|---|---|",
        *summary_rows,
        "",
        "The same numbers and warnings (tests/unit/test_planner.py checks them equal); the "
        "summary leaves out the positions, orientations, rotation vectors and tool axes.",
        "",
        "## Cruise-phase speed error (finite-difference |Δp|/Δt vs planned v_max, t1 < t < t2)",
        "",
        "| Case | method / timing law | path length m | v_max mm/s | cruise steps "
        "| max abs error % | RMS error % | plan warnings |",
        "|---|---|---|---|---|---|---|---|",
        *acc_rows,
        "",
        "Path lengths differ between the methods because the curves differ (one Bézier of "
        "degree n-1 or a least-squares Bézier vs scipy's cubic splines); each method's error "
        "is against its own planned v_max.",
        "",
        "## Summary",
        "",
        *summary,
        f"- Not slower than the scipy reference on every like-for-like (accurate) row: "
        f"**{'PASS' if all_not_slower else 'FAIL'}**",
        f"- Total benchmark time {time.perf_counter() - t_start:.1f} s",
    ]
    print("\n".join(lines))


if __name__ == "__main__":
    main()
