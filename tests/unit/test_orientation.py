"""SQUAD in arc length: passes through the knots, takes the short way, is C1 in arc length."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core import orientation as ori
from core import poses
from tests.conftest import load_table

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


def random_knots(seed: int, n: int, max_step_rad: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = np.concatenate([[0.0], np.cumsum(rng.uniform(0.02, 0.3, n - 1))])
    steps = Rotation.from_rotvec(rng.normal(size=(n - 1, 3)) * max_step_rad / 2)
    r = [Rotation.from_rotvec(rng.normal(size=3))]
    for st_ in steps:
        r.append(st_ * r[-1])
    q = np.array([np.roll(x.as_quat(), 1) for x in r])  # scipy is xyzw
    q *= np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)[:, None]  # random signs, as taught
    return s, q


def angular_rate(spline: ori.SquadSpline, s: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """Body-frame angular velocity per metre, (m, 3), by central differences."""
    q0 = spline.evaluate(s - h)
    q1 = spline.evaluate(s + h)
    rel = poses.quat_multiply(poses.quat_conjugate(q0), q1)
    return 2 * poses.quat_log(rel) / (2 * h)


def test_passes_through_every_knot() -> None:
    s, q = random_knots(1, 7, 0.8)
    sp = ori.SquadSpline.fit(s, q)
    got = sp.evaluate(s)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", got, q)), 1.0, atol=1e-12)


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(3, 9))
def test_c1_in_arc_length_on_uneven_spans(seed: int, n: int) -> None:
    s, q = random_knots(seed, n, 1.0)
    sp = ori.SquadSpline.fit(s, q)
    eps = 1e-5
    for k in s[1:-1]:
        # One-sided limits by linear extrapolation from two points on each side: O(eps²).
        left = 2 * angular_rate(sp, np.array([k - eps])) - angular_rate(sp, np.array([k - 2 * eps]))
        right = 2 * angular_rate(sp, np.array([k + eps])) - angular_rate(
            sp, np.array([k + 2 * eps])
        )
        scale = 1 + np.abs(left).max()
        np.testing.assert_allclose(left, right, atol=1e-4 * scale)


def test_plain_shoemake_squad_is_not_c1_on_uneven_spans() -> None:
    """Why the tangents are rescaled: Shoemake's inner points jump in rate at uneven knots."""
    s, q = random_knots(5, 5, 1.0)
    s = np.array([0.0, 0.05, 0.5, 0.55, 1.2])  # very uneven spans
    sp = ori.SquadSpline.fit(s, q)
    qq = sp.q
    a = [qq[0]]
    for i in range(1, len(qq) - 1):
        lg = poses.quat_log(poses.quat_multiply(poses.quat_conjugate(qq[i]), qq[i + 1]))
        lb = poses.quat_log(poses.quat_multiply(poses.quat_conjugate(qq[i]), qq[i - 1]))
        a.append(poses.quat_multiply(qq[i], poses.quat_exp(-(lg + lb) / 4)))
    a.append(qq[-1])
    shoemake = ori.SquadSpline(sp.knots_s_m, qq, np.array(a[:-1]), np.array(a[1:]))
    k = s[1]
    jump = angular_rate(shoemake, np.array([k + 1e-5])) - angular_rate(
        shoemake, np.array([k - 1e-5])
    )
    ours = angular_rate(sp, np.array([k + 1e-5])) - angular_rate(sp, np.array([k - 1e-5]))
    assert np.abs(jump).max() > 100 * np.abs(ours).max()


def test_equal_spans_reproduce_shoemake() -> None:
    s, q = random_knots(2, 6, 0.7)
    s = np.arange(6, dtype=float)
    sp = ori.SquadSpline.fit(s, q)
    qq = sp.q
    for i in range(1, 5):
        lg = poses.quat_log(poses.quat_multiply(poses.quat_conjugate(qq[i]), qq[i + 1]))
        lb = poses.quat_log(poses.quat_multiply(poses.quat_conjugate(qq[i]), qq[i - 1]))
        r = poses.quat_multiply(qq[i], poses.quat_exp(-(lg + lb) / 4))
        np.testing.assert_allclose(sp.a[i], r, atol=1e-12)
        np.testing.assert_allclose(sp.b[i - 1], r, atol=1e-12)


def test_paper_table1_sign_flip_takes_the_short_way() -> None:
    poses_mm = load_table("paper-table1")
    _, q = poses.pq_from_ur_pose_mm(poses_mm)
    # P2 → P3: rotation vectors of opposite sign, but the rotations are 23.7° apart.
    assert np.dot(poses_mm[2, 3:], poses_mm[3, 3:]) < -8
    s = np.linspace(0, 1, 9)
    sp = ori.SquadSpline.fit(s, q)
    dense = sp.evaluate(np.linspace(s[2], s[3], 501))
    step = poses.quat_angle_between(dense[:-1], dense[1:])
    total = step.sum()
    direct = float(poses.quat_angle_between(q[2], q[3]))
    assert np.degrees(direct) == pytest.approx(23.7, abs=0.1)
    assert total < 1.2 * direct  # short way: close to the geodesic, not ~330°
    assert (np.einsum("ij,ij->i", dense[:-1], dense[1:]) > 0).all()


def test_respin_keeps_tool_axes_and_reduces_spin() -> None:
    _, q = poses.pq_from_ur_pose_mm(load_table("paper-table1"))
    free = ori.respin_minimal(q)
    np.testing.assert_allclose(
        poses.tool_axis_from_quat(free), poses.tool_axis_from_quat(q), atol=1e-12
    )
    assert np.allclose(free[0], q[0]) or np.allclose(free[0], -q[0])
    turn_free = poses.quat_angle_between(free[:-1], free[1:])
    turn_fixed = poses.quat_angle_between(q[:-1], q[1:])
    assert (turn_free <= turn_fixed + 1e-12).all()
    assert turn_free.sum() < turn_fixed.sum()


def test_bad_knots_are_refused() -> None:
    _, q = random_knots(0, 3, 0.5)
    with pytest.raises(ValueError, match="strictly increasing"):
        ori.SquadSpline.fit([0.0, 1.0, 1.0], q)
    with pytest.raises(ValueError, match="n ≥ 2"):
        ori.SquadSpline.fit([0.0], q[:1])


@pytest.mark.parametrize("step_rad", [0.0, 1e-9, 1e-7, 1e-5])
def test_spans_below_the_lerp_angle_stay_unit_and_smooth(step_rad: float) -> None:
    """A held orientation (θ = 0) or a tiny turn takes lerp's weights in some slerps and
    slerp's in others: the result still passes the knots, stays unit and has no jump."""
    q0 = poses.quat_from_rotvec([0.3, -0.2, 2.9])
    turn = poses.quat_from_rotvec([step_rad, 0.0, 0.0])
    q = np.array([q0, q0, poses.quat_multiply(q0, turn), q0])
    s = np.array([0.0, 0.1, 0.25, 0.4])
    sp = ori.SquadSpline.fit(s, q)
    dense = np.linspace(0.0, 0.4, 4001)
    got = sp.evaluate(dense)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", sp.evaluate(s), q)), 1.0, atol=1e-12)
    jumps = poses.quat_angle_between(got[:-1], got[1:])
    assert jumps.max() <= max(4 * step_rad * (dense[1] - dense[0]) / 0.1, 1e-7)
