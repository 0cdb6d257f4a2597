"""Trajectory planner: taught poses + profile + rate → samples of pose, speed and tool axis."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core import poses
from core.planner import (
    PlannerInput,
    PlannerOptions,
    PlanningError,
    PlanWarning,
    Trajectory,
    TrajectorySummary,
    plan_motion,
    plan_summary,
    plan_trajectory,
    sample_window,
    time_grid,
)
from tests.conftest import PAPER_TABLES, load_table

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)

V_MAX = 0.05
RATE = 500.0
FITS = ("composite", "interpolate")


def taught(name: str) -> tuple[np.ndarray, np.ndarray]:
    return poses.pq_from_ur_pose_mm(load_table(name))


def paper_input(name: str, fit: str = "composite", **kw: object) -> PlannerInput:
    p, q = taught(name)
    opts = kw.pop("options", None) or PlannerOptions(fit=fit)  # type: ignore[arg-type]
    args: dict[str, object] = {
        "v_max_m_per_s": V_MAX,
        "t_acc_s": 1.0,
        "t_dec_s": 1.0,
        "rate_hz": RATE,
    }
    args.update(kw)
    return PlannerInput(p, q, options=opts, **args)  # type: ignore[arg-type]


@cache
def paper_traj(name: str, fit: str = "composite", spin: str = "fixed") -> Trajectory:
    opts = PlannerOptions(fit=fit, spin=spin)  # type: ignore[arg-type]
    return plan_trajectory(paper_input(name, options=opts))


def knot_times(traj: Trajectory) -> np.ndarray:
    return traj.profile.time_at_length(traj.path.knots_s_m)


def abs_dot(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    return np.abs(np.einsum("ij,ij->i", q0, q1))


def body_rate(q0: np.ndarray, q1: np.ndarray, dt: float | np.ndarray) -> np.ndarray:
    """Body-frame angular velocity (m, 3) taking q0 to q1 in dt."""
    rel = poses.quat_multiply(poses.quat_conjugate(q0), q1)
    rel = np.where(rel[:, :1] < 0, -rel, rel)
    return 2.0 * poses.quat_log(rel) / np.reshape(dt, (-1, 1))


def codes(traj: Trajectory) -> list[str]:
    return [w.code for w in traj.warnings]


def warnings_of(traj: Trajectory, code: str) -> list[PlanWarning]:
    return [w for w in traj.warnings if w.code == code]


both_fits = pytest.mark.parametrize("fit", FITS)
tables = pytest.mark.parametrize("name", PAPER_TABLES)


# --- speed -----------------------------------------------------------------------------------


@tables
@both_fits
def test_cruise_speed_is_v_max(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    prof = traj.profile
    t = traj.t_s
    assert prof.t1_s == pytest.approx(1.0) and prof.t2_s > prof.t1_s + 1.0  # a real cruise

    # Chord speed |Δp|/Δt over steps wholly inside the cruise.
    cruise_step = (t[:-1] > prof.t1_s) & (t[1:] < prof.t2_s)
    assert cruise_step.sum() > 500
    chord = np.linalg.norm(np.diff(traj.p_base_m, axis=0), axis=1) / np.diff(t)
    np.testing.assert_allclose(chord[cruise_step], V_MAX, rtol=5e-3)

    # Analytic speed |B'(u)|·du/dt (exact through the 3.5 mm turn of the Table 1 interpolant,
    # where a 0.1 mm chord reads short).
    k = np.flatnonzero((t > prof.t1_s) & (t < prof.t2_s))
    k = k[(k > 0) & (k < t.size - 1)]
    du_dt = (traj.u[k + 1] - traj.u[k - 1]) / (t[k + 1] - t[k - 1])
    speed = traj.path.fit.curve.speed(traj.u[k]) * du_dt
    np.testing.assert_allclose(speed, V_MAX, rtol=5e-3)
    np.testing.assert_allclose(traj.v_m_per_s[k], V_MAX, rtol=1e-12)


def test_quintic_timing_misses_the_speed_on_the_table1_interpolant() -> None:
    """The speed check above is able to fail: the paper's quintic u(s) is visibly off."""
    traj = plan_trajectory(
        paper_input("paper-table1", options=PlannerOptions(fit="interpolate", timing="quintic"))
    )
    prof = traj.profile
    t = traj.t_s
    cruise_step = (t[:-1] > prof.t1_s) & (t[1:] < prof.t2_s)
    chord = np.linalg.norm(np.diff(traj.p_base_m, axis=0), axis=1) / np.diff(t)
    assert np.abs(chord[cruise_step] / V_MAX - 1).max() > 5e-3


# --- poses at the taught points ---------------------------------------------------------------


@tables
@both_fits
def test_taught_poses_are_reached(name: str, fit: str) -> None:
    p, q = taught(name)
    traj = paper_traj(name, fit)
    tk = knot_times(traj)
    assert tk[0] == 0.0 and tk[-1] == pytest.approx(traj.duration_s, abs=1e-9)
    assert np.all(np.diff(tk) > 0)
    via_resample = traj.resample(tk)
    via_plan = plan_trajectory(paper_input(name, fit), t_s=tk)
    for at in (via_resample, via_plan):
        assert at.n_samples == p.shape[0]
        np.testing.assert_allclose(at.t_s, tk, rtol=0, atol=0)
        np.testing.assert_allclose(at.p_base_m, p, rtol=0, atol=1e-9)
        assert (abs_dot(at.q_base_tcp, q) > 1 - 1e-12).all()
        np.testing.assert_allclose(at.s_m, traj.path.knots_s_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(at.u, traj.path.fit.u_data, rtol=0, atol=1e-9)


@tables
@both_fits
def test_ends_on_the_last_taught_pose(name: str, fit: str) -> None:
    p, q = taught(name)
    traj = paper_traj(name, fit)
    assert traj.t_s[-1] >= traj.duration_s
    np.testing.assert_allclose(traj.p_base_m[0], p[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.p_base_m[-1], p[-1], rtol=0, atol=1e-12)
    assert abs_dot(traj.q_base_tcp[[0, -1]], q[[0, -1]]).min() > 1 - 1e-12
    assert traj.v_m_per_s[-1] == 0.0 and traj.v_m_per_s[0] == 0.0
    assert traj.u[0] == 0.0 and traj.u[-1] == 1.0


# --- orientation continuity ------------------------------------------------------------------


@tables
@both_fits
def test_neighbouring_quaternions_stay_in_one_hemisphere(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    q = traj.q_base_tcp
    dots = np.einsum("ij,ij->i", q[:-1], q[1:])
    assert (dots > 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-12)


def test_table1_sign_flip_is_taken_the_short_way() -> None:
    raw = load_table("paper-table1")
    assert np.dot(raw[2, 3:], raw[3, 3:]) < -8  # the rotation vectors flip P2 → P3
    traj = paper_traj("paper-table1", "composite")
    tk = knot_times(traj)
    span = (traj.t_s >= tk[2]) & (traj.t_s <= tk[3])
    q = traj.q_base_tcp[span]
    turned = poses.quat_angle_between(q[:-1], q[1:]).sum()
    _, qt = taught("paper-table1")
    assert turned < 1.5 * float(poses.quat_angle_between(qt[2], qt[3]))


@tables
@both_fits
def test_angular_velocity_is_continuous_at_the_knots(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    tk = knot_times(traj)[1:-1]
    eps, h = 2e-4, 2e-6  # 10 µm and 0.1 µm of path at cruise

    def omega(t: np.ndarray) -> np.ndarray:
        lo = traj.resample(t - h).q_base_tcp
        hi = traj.resample(t + h).q_base_tcp
        return body_rate(lo, hi, 2 * h)

    # One-sided limits by linear extrapolation from two points on each side: O(eps²).
    left = 2 * omega(tk - eps) - omega(tk - 2 * eps)
    right = 2 * omega(tk + eps) - omega(tk + 2 * eps)
    scale = 1 + np.abs(left).max(axis=1, keepdims=True)
    assert np.all(np.abs(left - right) <= 1e-4 * scale), np.abs(left - right).max()
    # The angular velocity is not trivially zero there.
    assert np.linalg.norm(left, axis=1).max() > 0.05


@tables
@both_fits
def test_omega_matches_finite_differences(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    q = traj.q_base_tcp
    fd = np.linalg.norm(body_rate(q[:-1], q[1:], np.diff(traj.t_s)), axis=1)
    mid = 0.5 * (traj.omega_rad_per_s[:-1] + traj.omega_rad_per_s[1:])
    peak = fd.max()
    assert peak > 0.1
    assert traj.peak_angular_speed_rad_per_s == pytest.approx(peak, rel=0.03)
    assert np.all(np.abs(mid - fd) <= 0.03 * np.maximum(fd, 0.1 * peak))
    assert (traj.omega_rad_per_s >= 0).all()


@tables
def test_omega_matches_finite_differences_with_quintic_timing(name: str) -> None:
    """omega is the tool's angular speed whatever the timing law (here a monotone quintic)."""
    traj = plan_trajectory(
        paper_input(name, options=PlannerOptions(fit="composite", timing="quintic"))
    )
    assert "timing_not_monotone" not in codes(traj)
    q = traj.q_base_tcp
    fd = np.linalg.norm(body_rate(q[:-1], q[1:], np.diff(traj.t_s)), axis=1)
    mid = 0.5 * (traj.omega_rad_per_s[:-1] + traj.omega_rad_per_s[1:])
    peak = fd.max()
    err = np.abs(mid - fd) / np.maximum(fd, 0.1 * peak)
    assert err.max() <= 0.03, (err.max(), traj.t_s[int(np.argmax(err))])


# --- rotation vectors and tool axis ----------------------------------------------------------


@tables
@both_fits
def test_rotvec_and_tool_axis_describe_q(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    q = traj.q_base_tcp
    r = traj.rotvec_base_tcp
    assert (np.linalg.norm(r, axis=1) <= math.pi + 1e-12).all()
    assert (abs_dot(poses.quat_from_rotvec(r), q) > 1 - 1e-12).all()
    R = poses.matrix_from_quat(q)
    np.testing.assert_allclose(traj.tool_axis_base, R[:, :, 2], rtol=0, atol=1e-12)
    # And against an independent implementation.
    R_scipy = Rotation.from_quat(np.roll(q, -1, axis=1)).as_matrix()
    np.testing.assert_allclose(R, R_scipy, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_rotvec(r).as_matrix(), R_scipy, rtol=0, atol=1e-9)


def test_table1_rotation_vectors_cross_pi() -> None:
    """Table 1 passes through θ ≈ π: the UR rotation vector jumps sign while q stays smooth."""
    traj = paper_traj("paper-table1", "composite")
    r = traj.rotvec_base_tcp
    assert np.linalg.norm(r, axis=1).max() > math.pi - 0.2
    assert np.einsum("ij,ij->i", r[:-1], r[1:]).min() < 0


# --- the profile quantities ------------------------------------------------------------------


@tables
@both_fits
def test_arc_length_speed_acceleration_and_u(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    s, v, a, u, t = traj.s_m, traj.v_m_per_s, traj.a_m_per_s2, traj.u, traj.t_s
    assert s[0] == 0.0
    assert s[-1] == traj.length_m
    assert np.all(np.diff(s) >= 0) and np.all(np.diff(u) >= 0)
    assert u.min() >= 0.0 and u.max() <= 1.0
    assert (v >= 0).all() and v.max() == pytest.approx(V_MAX, rel=1e-12)
    dt = np.diff(t)
    # v = ds/dt and a = dv/dt at the midpoints, to O(dt²).
    np.testing.assert_allclose(np.diff(s) / dt, 0.5 * (v[1:] + v[:-1]), rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.diff(v) / dt, 0.5 * (a[1:] + a[:-1]), rtol=0, atol=1e-5)
    assert np.abs(a).max() == pytest.approx(1.875 * V_MAX / 1.0, rel=1e-4)
    # The arc length of the sampled positions is s.
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(traj.p_base_m, axis=0), axis=1).sum(), traj.length_m, rtol=1e-5
    )


@pytest.mark.parametrize("rate", [500.0, 125.0, 1000.0, 333.0])
def test_time_grid_steps_exactly_one_over_rate(rate: float) -> None:
    traj = plan_trajectory(paper_input("paper-table2", rate_hz=rate))
    t = traj.t_s
    k = np.arange(t.size)
    np.testing.assert_array_equal(t, k / rate)
    np.testing.assert_allclose(np.diff(t), 1 / rate, rtol=1e-9, atol=0)
    assert t[0] == 0.0 and t[-1] >= traj.duration_s > t[-2]
    np.testing.assert_array_equal(time_grid(traj.duration_s, rate), t)


def test_time_grid_exact_multiple_has_no_extra_sample() -> None:
    t = time_grid(2.0, 500.0)
    assert t.size == 1001 and t[-1] == 2.0
    t = time_grid(2.0005, 500.0)
    assert t.size == 1002 and t[-1] >= 2.0005


def test_any_time_grid_works() -> None:
    inp = paper_input("paper-table1", "interpolate")
    traj = plan_trajectory(inp)
    p, q = taught("paper-table1")
    t3 = traj.duration_s
    rng = np.random.default_rng(7)
    grid = np.sort(rng.uniform(0, t3, 257))
    for sub in (traj.resample(grid), plan_trajectory(inp, t_s=grid)):
        assert sub.n_samples == grid.size
        np.testing.assert_array_equal(sub.t_s, grid)
        ref = traj.resample(grid)
        np.testing.assert_allclose(sub.p_base_m, ref.p_base_m, rtol=0, atol=1e-15)
        # Same as evaluating each time on its own.
        one = np.array([plan_trajectory(inp, t_s=x).p_base_m[0] for x in grid[::32]])
        np.testing.assert_allclose(sub.p_base_m[::32], one, rtol=0, atol=1e-15)
    # A single time, as a scalar.
    single = traj.resample(0.5 * t3)
    assert single.n_samples == 1 and single.p_base_m.shape == (1, 3)
    assert single.q_base_tcp.shape == (1, 4) and single.tool_axis_base.shape == (1, 3)
    assert single.v_m_per_s[0] == pytest.approx(V_MAX)
    # On the rate grid the samples agree with the planned ones.
    k = np.array([0, 17, 4000, traj.n_samples - 1])
    again = traj.resample(traj.t_s[k])
    np.testing.assert_array_equal(again.p_base_m, traj.p_base_m[k])
    np.testing.assert_array_equal(again.q_base_tcp, traj.q_base_tcp[k])
    # Before 0 and after t3: at rest on the end poses.
    out = traj.resample([-5.0, -1e-3, t3 + 1e-3, t3 + 100.0])
    np.testing.assert_allclose(out.p_base_m[:2], p[[0, 0]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.p_base_m[2:], p[[-1, -1]], rtol=0, atol=1e-12)
    assert (abs_dot(out.q_base_tcp, q[[0, 0, -1, -1]]) > 1 - 1e-12).all()
    np.testing.assert_array_equal(out.s_m, [0.0, 0.0, traj.length_m, traj.length_m])
    np.testing.assert_array_equal(out.v_m_per_s, 0.0)
    np.testing.assert_array_equal(out.a_m_per_s2, 0.0)
    np.testing.assert_array_equal(out.u, [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_array_equal(out.omega_rad_per_s, 0.0)


def test_non_finite_time_grid_is_refused() -> None:
    traj = paper_traj("paper-table2")
    with pytest.raises(ValueError, match="t_s"):
        traj.resample([0.0, math.nan])


# --- spin ------------------------------------------------------------------------------------


@tables
@both_fits
def test_free_spin_keeps_tool_axes_and_rotates_least(name: str, fit: str) -> None:
    _, q = taught(name)
    free = paper_traj(name, fit, "free")
    fixed = paper_traj(name, fit, "fixed")
    at = free.resample(knot_times(free))
    np.testing.assert_allclose(at.tool_axis_base, poses.tool_axis_from_quat(q), rtol=0, atol=1e-9)
    np.testing.assert_allclose(free.p_base_m, fixed.p_base_m, rtol=0, atol=0)

    def total_turn(traj: Trajectory) -> float:
        qq = traj.q_base_tcp
        return float(poses.quat_angle_between(qq[:-1], qq[1:]).sum())

    assert total_turn(free) <= total_turn(fixed) * (1 + 1e-9)
    qf = free.q_base_tcp
    assert (np.einsum("ij,ij->i", qf[:-1], qf[1:]) > 0).all()


def test_free_spin_drops_the_spin_of_the_table3_jump() -> None:
    """P4 of Table 3 is ~172° off its neighbours, nearly all of it spin about the tool axis."""
    free = paper_traj("paper-table3", "composite", "free")
    fixed = paper_traj("paper-table3", "composite", "fixed")
    assert free.peak_angular_speed_rad_per_s < 0.5 * fixed.peak_angular_speed_rad_per_s
    assert "orientation_jump" in codes(fixed)


# --- warnings --------------------------------------------------------------------------------


def check_value(w: PlanWarning) -> None:
    assert isinstance(w.value, float)
    assert math.isfinite(w.value) and w.value > 0, w
    assert w.message


@both_fits
def test_table3_orientation_jump_names_points_4_and_5(fit: str) -> None:
    # Counted from 1 (as the teach page and the 3D view do): the paper's P3 and P4, which it
    # counts from P0.
    traj = paper_traj("paper-table3", fit)
    jumps = warnings_of(traj, "orientation_jump")
    assert jumps, codes(traj)
    assert "points 4 and 5" in jumps[0].message
    assert jumps[0].value == pytest.approx(math.radians(172.3), abs=1e-3)
    assert all(math.pi / 2 < w.value <= math.pi for w in jumps)
    for w in jumps:
        check_value(w)
    # Only the printed P4 is off: no other pair is flagged.
    assert all("points 4 and 5" in w.message or "points 5 and 6" in w.message for w in jumps)


def test_no_orientation_jump_once_table3_is_corrected() -> None:
    raw = load_table("paper-table3")
    raw[4, 3] = -raw[4, 3]  # the minus the paper probably lost
    p, q = poses.pq_from_ur_pose_mm(raw)
    traj = plan_trajectory(
        PlannerInput(p, q, v_max_m_per_s=V_MAX, options=PlannerOptions(fit="composite"))
    )
    assert "orientation_jump" not in codes(traj)
    assert "angular_speed" not in codes(traj)


def test_table1_interpolant_warns_about_excursion_and_curvature() -> None:
    traj = paper_traj("paper-table1", "interpolate")
    (exc,) = warnings_of(traj, "curve_excursion")
    (tight,) = warnings_of(traj, "tight_curvature")
    check_value(exc)
    check_value(tight)
    assert exc.value > 10e-3  # metres, above the default threshold
    assert tight.value < 10e-3
    assert tight.value == pytest.approx(3.5e-3, abs=0.1e-3)
    # The composite fit of the same table has no tight turn.
    assert "tight_curvature" not in codes(paper_traj("paper-table1", "composite"))


def test_quintic_timing_on_table1_is_not_monotone() -> None:
    traj = plan_trajectory(
        paper_input("paper-table1", options=PlannerOptions(fit="interpolate", timing="quintic"))
    )
    assert "timing_not_monotone" in codes(traj)
    assert "timing_not_monotone" not in codes(paper_traj("paper-table1", "interpolate"))


def test_timing_not_monotone_value_is_positive() -> None:
    traj = plan_trajectory(
        paper_input("paper-table1", options=PlannerOptions(fit="interpolate", timing="quintic"))
    )
    (w,) = warnings_of(traj, "timing_not_monotone")
    check_value(w)


def test_fast_plan_warns_about_angular_speed() -> None:
    traj = plan_trajectory(paper_input("paper-table3", v_max_m_per_s=0.5, t_acc_s=0.1, t_dec_s=0.1))
    (w,) = warnings_of(traj, "angular_speed")
    check_value(w)
    assert w.value == pytest.approx(traj.peak_angular_speed_rad_per_s)
    assert w.value > traj.path.options.angular_speed_warn_rad_per_s
    # Ten times the speed, ten times the angular speed.
    slow = paper_traj("paper-table3")
    assert w.value == pytest.approx(10 * slow.peak_angular_speed_rad_per_s, rel=0.02)
    # A smooth table at the paper's speed does not warn.
    assert "angular_speed" not in codes(paper_traj("paper-table2"))


def test_low_degree_approximation_warns_about_fit_deviation() -> None:
    traj = plan_trajectory(
        paper_input("paper-table1", options=PlannerOptions(fit="approximate", degree=3))
    )
    (w,) = warnings_of(traj, "fit_deviation")
    check_value(w)
    assert w.value == pytest.approx(traj.fit_max_deviation_m)
    assert 0.5e-3 < w.value < 0.5  # metres, not millimetres
    p, _ = taught("paper-table1")
    at = traj.resample(knot_times(traj))
    assert np.linalg.norm(at.p_base_m - p, axis=1).max() == pytest.approx(w.value, rel=1e-6)
    for fit in FITS:
        assert "fit_deviation" not in codes(paper_traj("paper-table1", fit))


@tables
@both_fits
def test_every_warning_value_is_finite_positive_si(name: str, fit: str) -> None:
    traj = paper_traj(name, fit)
    known = {
        "fit_deviation",
        "curve_excursion",
        "tight_curvature",
        "orientation_jump",
        "angular_speed",
        "timing_not_monotone",
    }
    for w in traj.warnings:
        assert w.code in known
        check_value(w)
        if w.code in ("curve_excursion", "tight_curvature", "fit_deviation"):
            assert w.value < 2.0  # metres: a paper table spans well under 2 m


# --- errors ----------------------------------------------------------------------------------


def refused(**kw: object) -> PlanningError:
    p, q = taught("paper-table1")
    args: dict[str, object] = {"p_base_m": p, "q_base_tcp": q, "v_max_m_per_s": V_MAX}
    args.update(kw)
    with pytest.raises(PlanningError) as info:
        plan_trajectory(PlannerInput(**args))  # type: ignore[arg-type]
    err = info.value
    assert isinstance(err, ValueError)
    assert err.errors and str(err) == "; ".join(err.errors)
    return err


def names(err: PlanningError, field: str) -> bool:
    return any(e.startswith(field) or f"{field}:" in e or f"{field}," in e for e in err.errors)


P1, Q1 = taught("paper-table1")
NAN_P = P1.copy()
NAN_P[2, 1] = math.nan
NAN_Q = Q1.copy()
NAN_Q[5, 0] = math.nan
DUP_P = np.insert(P1, 3, P1[3], axis=0)
DUP_Q = np.insert(Q1, 3, Q1[3], axis=0)
ABA_P = np.array([[0.0, 0.0, 0.0], [0.2, 0.05, 0.0], [0.0, 0.0, 0.0]])
ABA_Q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))

ERROR_CASES = {
    "one point": ({"p_base_m": P1[:1], "q_base_tcp": Q1[:1]}, "p_base_m"),
    "nan position": ({"p_base_m": NAN_P}, "p_base_m"),
    "nan quaternion": ({"q_base_tcp": NAN_Q}, "q_base_tcp"),
    "duplicate point": ({"p_base_m": DUP_P, "q_base_tcp": DUP_Q}, "p_base_m"),
    "v_max and duration": ({"duration_s": 40.0}, "duration_s"),
    "neither": ({"v_max_m_per_s": None}, "v_max_m_per_s"),
    "zero rate": ({"rate_hz": 0.0}, "rate_hz"),
    "negative rate": ({"rate_hz": -500.0}, "rate_hz"),
    "degree too high": (
        {"options": PlannerOptions(fit="approximate", degree=9)},
        "degree",
    ),
    "degree with interpolate": (
        {"options": PlannerOptions(fit="interpolate", degree=4)},
        "degree",
    ),
    "too short for v_max": ({"v_max_m_per_s": 2.0}, "v_max_m_per_s"),
    "duration shorter than ramps": (
        {"v_max_m_per_s": None, "duration_s": 1.5},
        "duration_s",
    ),
    "A→B→A interpolate": (
        {"p_base_m": ABA_P, "q_base_tcp": ABA_Q, "v_max_m_per_s": 0.01},
        "p_base_m",
    ),
    "A→B→A composite": (
        {
            "p_base_m": ABA_P,
            "q_base_tcp": ABA_Q,
            "v_max_m_per_s": 0.01,
            "options": PlannerOptions(fit="composite"),
        },
        "p_base_m",
    ),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_bad_input_is_refused_naming_the_field(case: str) -> None:
    kw, field = ERROR_CASES[case]
    err = refused(**kw)
    assert names(err, field), err.errors


def test_nan_position_names_the_point() -> None:
    err = refused(p_base_m=NAN_P)
    assert any("point 2" in e for e in err.errors)
    err = refused(p_base_m=DUP_P, q_base_tcp=DUP_Q)
    assert any("3" in e and "4" in e for e in err.errors)


def test_turning_back_names_the_turn() -> None:
    err = refused(p_base_m=ABA_P, q_base_tcp=ABA_Q, v_max_m_per_s=0.01)
    assert any("turns back" in e and "point 2" in e for e in err.errors)  # B, counted from 1


def test_several_problems_are_all_reported() -> None:
    err = refused(p_base_m=NAN_P, rate_hz=-1.0, duration_s=10.0)
    for field in ("p_base_m", "rate_hz", "duration_s"):
        assert names(err, field), err.errors


def test_a_good_input_near_the_error_cases_is_accepted() -> None:
    """The error cases fail for their reason, not because the base input is bad."""
    traj = plan_trajectory(PlannerInput(P1, Q1, v_max_m_per_s=V_MAX, rate_hz=50.0))
    assert traj.n_samples > 100
    traj = plan_trajectory(PlannerInput(P1, Q1, duration_s=40.0, rate_hz=50.0))
    assert traj.duration_s == pytest.approx(40.0)
    traj = plan_trajectory(
        PlannerInput(
            P1, Q1, v_max_m_per_s=V_MAX, options=PlannerOptions(fit="approximate", degree=8)
        )
    )
    assert traj.fit_max_deviation_m < 1e-9


# --- property test ---------------------------------------------------------------------------


def random_waypoints(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    steps = rng.uniform(0.05, 0.15, n - 1)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    lateral = rng.normal(scale=0.03, size=(n, 3))
    lateral -= (lateral @ direction)[:, None] * direction
    p = rng.uniform(-0.8, 0.8, 3) + along[:, None] * direction + lateral
    axes = rng.normal(size=(n - 1, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, math.radians(60.0), n - 1)
    r = [Rotation.random(random_state=seed)]
    for rv in axes * angles[:, None]:
        r.append(Rotation.from_rotvec(rv) * r[-1])
    q = np.array([np.roll(x.as_quat(), 1) for x in r])  # scipy is xyzw
    q *= np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)[:, None]  # random signs, as taught
    return p, q


def random_input(p: np.ndarray, q: np.ndarray, fit: str) -> PlannerInput:
    return PlannerInput(
        p,
        q,
        v_max_m_per_s=V_MAX,
        rate_hz=200.0,
        options=PlannerOptions(fit=fit),  # type: ignore[arg-type]
    )


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 10), fit=st.sampled_from(FITS))
def test_random_waypoints(seed: int, n: int, fit: str) -> None:
    p, q = random_waypoints(seed, n)
    inp = random_input(p, q, fit)
    try:
        traj = plan_trajectory(inp)
    except PlanningError as exc:
        # Only one refusal is right for this input: a high-degree interpolant too
        # ill-conditioned to trust.
        assume(not (fit == "interpolate" and "ill-conditioned" in str(exc)))
        raise AssertionError(f"planner refused {n} good points: {exc}") from exc
    for name in (
        "t_s",
        "p_base_m",
        "q_base_tcp",
        "rotvec_base_tcp",
        "s_m",
        "v_m_per_s",
        "a_m_per_s2",
        "u",
        "tool_axis_base",
        "omega_rad_per_s",
    ):
        assert np.isfinite(getattr(traj, name)).all(), name
    assert np.all(np.diff(traj.s_m) >= 0)
    assert traj.s_m[0] == 0.0 and traj.s_m[-1] == traj.length_m
    qq = traj.q_base_tcp
    np.testing.assert_allclose(np.linalg.norm(qq, axis=1), 1.0, rtol=0, atol=1e-12)
    assert (np.einsum("ij,ij->i", qq[:-1], qq[1:]) > 0).all()
    assert (np.linalg.norm(traj.rotvec_base_tcp, axis=1) <= math.pi + 1e-12).all()
    at = traj.resample(knot_times(traj))
    np.testing.assert_allclose(at.p_base_m, p, rtol=0, atol=1e-9)
    assert (abs_dot(at.q_base_tcp, q) > 1 - 1e-12).all()
    assert "orientation_jump" not in codes(traj)  # neighbours are within 60°


def test_straight_paths_do_not_warn_of_tight_curvature() -> None:
    """A straight segment does not bend: its radius is infinite, not zero."""
    p = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    traj = plan_trajectory(PlannerInput(p, q, v_max_m_per_s=0.05))
    assert "tight_curvature" not in {w.code for w in traj.warnings}


# --- the summary without poses ----------------------------------------------------------------


def assert_summary_is_the_trajectorys(summary: TrajectorySummary, traj: Trajectory) -> None:
    """Every number and warning a summary reports, exactly as the full trajectory's."""
    assert summary.n_samples == traj.n_samples
    assert summary.duration_s == traj.duration_s
    assert summary.length_m == traj.length_m
    assert summary.fit_max_deviation_m == traj.fit_max_deviation_m
    assert summary.peak_angular_speed_rad_per_s == traj.peak_angular_speed_rad_per_s
    assert summary.peak_speed_m_per_s == float(np.max(traj.v_m_per_s))
    assert summary.warnings == traj.warnings
    np.testing.assert_array_equal(summary.path.knots_s_m, traj.path.knots_s_m)


@tables
@pytest.mark.parametrize("fit", ("composite", "interpolate", "approximate"))
@pytest.mark.parametrize("timing", ("accurate", "quintic"))
def test_summary_reports_what_the_trajectory_does(name: str, fit: str, timing: str) -> None:
    opts = PlannerOptions(fit=fit, timing=timing)  # type: ignore[arg-type]
    inp = paper_input(name, options=opts, v_max_m_per_s=None, duration_s=6.0)
    assert_summary_is_the_trajectorys(plan_summary(inp), plan_trajectory(inp))


def test_summary_carries_the_angular_speed_warning() -> None:
    """The one warning made from the samples, not the geometry, is in the summary too."""
    inp = paper_input(
        "paper-table3",
        options=PlannerOptions(fit="composite"),
        v_max_m_per_s=0.5,
        t_acc_s=0.1,
        t_dec_s=0.1,
    )
    traj, summary = plan_trajectory(inp), plan_summary(inp)
    assert "angular_speed" in codes(traj)
    assert_summary_is_the_trajectorys(summary, traj)


def test_summary_on_a_given_grid() -> None:
    inp = paper_input("paper-table1")
    grid = np.sort(np.random.default_rng(3).uniform(0.0, 20.0, 101))
    summary, traj = plan_summary(inp, grid), plan_trajectory(inp, grid)
    assert summary.n_samples == 101
    assert_summary_is_the_trajectorys(summary, traj)


def test_summary_refuses_what_the_trajectory_refuses() -> None:
    inp = paper_input("paper-table1", v_max_m_per_s=-1.0)
    with pytest.raises(PlanningError) as full:
        plan_trajectory(inp)
    with pytest.raises(PlanningError) as summary:
        plan_summary(inp)
    assert summary.value.errors == full.value.errors


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 10), fit=st.sampled_from(FITS))
def test_summary_of_random_waypoints(seed: int, n: int, fit: str) -> None:
    inp = random_input(*random_waypoints(seed, n), fit)
    try:
        traj = plan_trajectory(inp)
    except PlanningError as exc:
        with pytest.raises(PlanningError) as again:
            plan_summary(inp)
        assert again.value.errors == exc.errors
        return
    assert_summary_is_the_trajectorys(plan_summary(inp), traj)


# --------------------------------------------------------------------------------------------
# Windows of the time grid, and the cap on samples


def _windows(inp: PlannerInput, size: int) -> list[Trajectory]:
    motion = plan_motion(inp)
    return [
        sample_window(motion, start, min(start + size, motion.n_samples))
        for start in range(0, motion.n_samples, size)
    ]


@pytest.mark.parametrize(
    ("fit", "timing", "size"),
    [
        ("composite", "accurate", 7),
        ("composite", "quintic", 500),
        ("interpolate", "accurate", 999),
        # Degree 8 for Table 1's 9 points: the power basis, evaluated per sample.
        ("interpolate", "quintic", 64),
    ],
)
def test_windows_of_the_grid_are_the_whole_trajectory_bit_for_bit(
    fit: str, timing: str, size: int
) -> None:
    options = PlannerOptions(fit=fit, timing=timing)  # type: ignore[arg-type]
    inp = paper_input("paper-table1", options=options, rate_hz=125.0)
    whole = plan_trajectory(inp)
    parts = _windows(inp, size)
    assert sum(w.n_samples for w in parts) == whole.n_samples
    assert len(parts) > 3  # several window boundaries crossed
    for name in ("t_s", "p_base_m", "q_base_tcp", "rotvec_base_tcp", "s_m", "v_m_per_s"):
        joined = np.concatenate([getattr(w, name) for w in parts])
        # Bits, not values: the CSV of the windows must be the CSV of the whole.
        assert joined.tobytes() == getattr(whole, name).tobytes(), name


def test_a_high_degree_bezier_in_power_of_two_windows_is_the_whole_trajectory() -> None:
    """Degree 16 (> 12) is evaluated as a Bernstein matrix product (BLAS); in windows of a
    power of two its rows are blocked as in the whole grid's product."""
    u = np.linspace(0.0, 1.0, 17)
    mm = np.column_stack(
        [-900 + 500 * u, 150 + 25 * np.sin(np.pi * u), 250 + 40 * np.sin(2 * np.pi * u)]
    )
    rot = np.column_stack([0 * u, np.pi - 0.1 * np.cos(2 * np.pi * u), 0.3 * u])
    p, q = poses.pq_from_ur_pose_mm(np.column_stack([mm, rot]))
    inp = PlannerInput(p, q, v_max_m_per_s=V_MAX, rate_hz=1000.0)
    whole = plan_trajectory(inp)
    joined = np.concatenate([w.p_base_m for w in _windows(inp, 1024)])
    assert joined.tobytes() == whole.p_base_m.tobytes()


def test_a_window_outside_the_grid_is_refused() -> None:
    motion = plan_motion(paper_input("paper-table1", rate_hz=10.0))
    assert sample_window(motion, 0, 0).n_samples == 0
    with pytest.raises(ValueError, match="outside"):
        sample_window(motion, 0, motion.n_samples + 1)
    with pytest.raises(ValueError, match="outside"):
        sample_window(motion, 5, 4)


def test_too_many_samples_for_a_duration_are_refused_before_the_path_is_built(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import core.planner as planner

    def no_geometry(*_a: object, **_k: object) -> None:
        raise AssertionError("the path was built")

    monkeypatch.setattr(planner, "plan_path", no_geometry)
    inp = paper_input(
        "paper-table1", v_max_m_per_s=None, duration_s=490.0, rate_hz=10_000.0, max_samples=10**6
    )
    for plan in (plan_motion, plan_trajectory, plan_summary):
        with pytest.raises(PlanningError) as info:
            plan(inp)  # type: ignore[operator]
        (message,) = info.value.errors
        assert message.startswith("rate_hz, duration_s: 490.0 s at 10000 Hz is 4,900,001")
        assert "more than the limit of 1,000,000" in message


def test_too_many_samples_for_a_speed_name_the_speed() -> None:
    # Table 1's interpolant is 1,682 mm: at 50 mm/s about 34.6 s, 17,320 samples at 500 Hz.
    inp = paper_input("paper-table1", fit="interpolate", max_samples=17_000)
    with pytest.raises(PlanningError) as info:
        plan_motion(inp)
    (message,) = info.value.errors
    assert message.startswith("rate_hz, v_max_m_per_s: 34.6 s at 500 Hz is 17,3")
    assert "more than the limit of 17,000" in message
    # At the cap exactly it plans, and the count is the whole grid's.
    n = plan_trajectory(paper_input("paper-table1", fit="interpolate")).n_samples
    assert plan_motion(paper_input("paper-table1", fit="interpolate", max_samples=n)).n_samples == n


@pytest.mark.parametrize("cap", [0, -1, 5_000_001, 1.5, True])
def test_the_cap_itself_must_be_a_count_within_the_planners_limit(cap: object) -> None:
    errors = paper_input("paper-table1", max_samples=cap).validate()
    assert [e for e in errors if e.startswith("max_samples: must be a whole number")]
