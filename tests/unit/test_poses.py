"""Tests for core.poses, with scipy's Rotation as the independent reference.

scipy stores quaternions scalar-last (xyzw); core is scalar-first (wxyz), hence ``_sp`` and
``_wxyz``. Random inputs come from hypothesis with derandomize=True or from seeded generators,
so every run tests the same cases.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation, Slerp

from core.poses import (
    MM_PER_M,
    check_matrix,
    check_quaternion,
    check_rotvec,
    matrix_from_quat,
    matrix_from_rotvec,
    pq_from_ur_pose_mm,
    quat_angle_between,
    quat_conjugate,
    quat_exp,
    quat_from_matrix,
    quat_from_rotvec,
    quat_from_two_vectors,
    quat_hemisphere_continuous,
    quat_inverse,
    quat_log,
    quat_multiply,
    quat_slerp,
    rotvec_from_matrix,
    rotvec_from_quat,
    rpy_from_rotvec,
    tool_axis_from_quat,
    ur_pose_mm_from_pq,
)

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
PAPER_POINT = np.array([-761.58, 273.71, 201.17, 1.6850, -1.6046, 0.6381])

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True, database=None)

EPS = np.finfo(np.float64).eps
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])

AXES = [
    np.array([1.0, 0.0, 0.0]),
    np.array([0.0, 1.0, 0.0]),
    np.array([0.0, 0.0, 1.0]),
    np.array([-1.0, 0.0, 0.0]),
    np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0),
    np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0),
    np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0),
    np.array([-0.3, 0.5, -0.8]) / np.linalg.norm([-0.3, 0.5, -0.8]),
]


def _sp(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.roll(q, -1, axis=-1))


def _wxyz(rot: Rotation) -> np.ndarray:
    return np.roll(rot.as_quat(), 1, axis=-1)


def _sign_distance(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Distance between quaternions up to sign (q and -q are the same rotation)."""
    return np.minimum(np.linalg.norm(qa - qb, axis=-1), np.linalg.norm(qa + qb, axis=-1))


def _normalised(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    return _normalised(rng.normal(size=(*shape, 4)))


def _perpendicular(n: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    return _normalised(np.cross(n, helper))


quat_components = arrays(
    np.float64, 4, elements=st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
)
unit_quats = quat_components.filter(lambda q: np.linalg.norm(q) > 0.1).map(_normalised)
rotvecs = arrays(np.float64, 3, elements=st.floats(-7.0, 7.0, allow_nan=False))
vectors = arrays(np.float64, 3, elements=st.floats(-10.0, 10.0, allow_nan=False)).filter(
    lambda v: np.linalg.norm(v) > 1e-3
)


# --- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(), (3,), (5,), (2, 3), (4, 0), (0,)])
def test_check_quaternion_rejects_bad_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=re.escape(f"shape (..., 4), got shape {shape}")):
        check_quaternion(np.ones(shape))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_check_quaternion_rejects_non_finite(bad: float) -> None:
    q = np.tile(IDENTITY, (3, 1))
    q[2, 1] = bad
    with pytest.raises(ValueError, match=r"finite.*index \(2, 1\)"):
        check_quaternion(q)
    with pytest.raises(ValueError, match="finite"):
        check_quaternion(q, unit=False)


def test_check_quaternion_rejects_zero_norm_only_when_normalising() -> None:
    with pytest.raises(ValueError, match="non-zero norm"):
        check_quaternion([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    assert_array_equal(check_quaternion(np.zeros(4), unit=False), np.zeros(4))


def test_check_quaternion_normalises_or_keeps() -> None:
    q = np.array([[2.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    assert_allclose(check_quaternion(q), [[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
    assert_array_equal(check_quaternion(q, unit=False), q)
    assert check_quaternion([1, 0, 0, 0]).dtype == np.float64


@pytest.mark.parametrize("shape", [(), (4,), (2,), (3, 2)])
def test_check_rotvec_rejects_bad_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        check_rotvec(np.zeros(shape))


def test_check_rotvec_rejects_nan_and_passes_good() -> None:
    with pytest.raises(ValueError, match="finite"):
        check_rotvec([0.0, np.nan, 0.0])
    r = np.array([[7.0, -8.0, 9.0]])
    assert_array_equal(check_rotvec(r), r)


@pytest.mark.parametrize("shape", [(3,), (3, 4), (4, 4), (2, 3)])
def test_check_matrix_rejects_bad_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3, 3\), got shape"):
        check_matrix(np.zeros(shape))


def test_check_matrix_rejects_non_finite_non_orthonormal_and_reflection() -> None:
    R = np.tile(np.eye(3), (2, 1, 1))
    R[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        check_matrix(R)
    with pytest.raises(ValueError, match=r"orthonormal.*index \(1,\)"):
        check_matrix(np.stack([np.eye(3), 1.1 * np.eye(3)]))
    with pytest.raises(ValueError, match=r"det \+1.*det -1"):
        check_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="tolerance"):
        check_matrix(np.eye(3), tolerance=-1.0)


def test_check_matrix_tolerance() -> None:
    R = matrix_from_rotvec([0.3, -0.2, 0.1])
    R[0, 0] += 1e-8
    assert_array_equal(check_matrix(R), R)
    with pytest.raises(ValueError, match="orthonormal"):
        check_matrix(R, tolerance=1e-12)


NAN3 = [0.0, np.nan, 0.0]
NAN4 = [1.0, 0.0, np.nan, 0.0]
GOOD4 = [1.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("func", "args"),
    [
        (quat_from_rotvec, (NAN3,)),
        (rotvec_from_quat, (NAN4,)),
        (matrix_from_quat, (NAN4,)),
        (quat_from_matrix, (np.full((3, 3), np.nan),)),
        (matrix_from_rotvec, (NAN3,)),
        (rotvec_from_matrix, (np.full((3, 3), np.nan),)),
        (quat_multiply, (GOOD4, NAN4)),
        (quat_conjugate, (NAN4,)),
        (quat_inverse, (NAN4,)),
        (quat_log, (NAN4,)),
        (quat_exp, (NAN3,)),
        (quat_slerp, (GOOD4, GOOD4, np.nan)),
        (quat_slerp, (GOOD4, NAN4, 0.5)),
        (quat_hemisphere_continuous, ([GOOD4, NAN4],)),
        (quat_angle_between, (GOOD4, NAN4)),
        (tool_axis_from_quat, (NAN4,)),
        (quat_from_two_vectors, ([1.0, 0.0, 0.0], NAN3)),
        (pq_from_ur_pose_mm, ([0.0, 0.0, np.nan, 0.0, 0.0, 0.0],)),
        (ur_pose_mm_from_pq, (NAN3, GOOD4)),
        (ur_pose_mm_from_pq, ([0.0, 0.0, 0.0], NAN4)),
    ],
)
def test_every_function_rejects_nan(func: object, args: tuple[object, ...]) -> None:
    with pytest.raises(ValueError, match="finite"):
        func(*args)  # type: ignore[operator]


@pytest.mark.parametrize(
    ("func", "args"),
    [
        (quat_from_rotvec, ([1.0, 2.0],)),
        (rotvec_from_quat, ([1.0, 0.0, 0.0],)),
        (matrix_from_quat, (np.eye(3),)),
        (quat_from_matrix, (np.eye(4),)),
        (quat_multiply, (GOOD4, [1.0, 0.0, 0.0])),
        (quat_exp, (GOOD4,)),
        (quat_hemisphere_continuous, (GOOD4,)),
        (quat_from_two_vectors, ([1.0, 0.0, 0.0], GOOD4)),
        (pq_from_ur_pose_mm, (np.zeros(5),)),
        (ur_pose_mm_from_pq, (np.zeros(4), GOOD4)),
    ],
)
def test_every_function_rejects_bad_shape(func: object, args: tuple[object, ...]) -> None:
    with pytest.raises(ValueError, match="shape"):
        func(*args)  # type: ignore[operator]


def test_zero_vectors_and_zero_quaternions_are_rejected() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        quat_from_two_vectors([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-zero norm"):
        quat_inverse(np.zeros(4))
    with pytest.raises(ValueError, match="non-zero norm"):
        rotvec_from_quat(np.zeros(4))


# --- cross-checks against scipy ---------------------------------------------------------------


@SETTINGS
@given(rotvecs)
def test_quat_from_rotvec_matches_scipy(r: np.ndarray) -> None:
    q = quat_from_rotvec(r)
    assert _sign_distance(q, _wxyz(Rotation.from_rotvec(r))) < 1e-14
    # Not canonicalised: the raw exponential map, w = cos(θ/2), negative past π.
    assert_allclose(q[0], np.cos(0.5 * np.linalg.norm(r)), atol=1e-15)


@SETTINGS
@given(unit_quats)
def test_rotvec_from_quat_matches_scipy(q: np.ndarray) -> None:
    r = rotvec_from_quat(q)
    assert np.linalg.norm(r) <= np.pi + 1e-15
    expected = _sp(q).as_rotvec()
    if np.linalg.norm(expected) < np.pi - 1e-6:
        assert_allclose(r, expected, atol=1e-14)
    else:
        # At θ = π, r and -r are the same rotation.
        assert min(np.linalg.norm(r - expected), np.linalg.norm(r + expected)) < 1e-6


@SETTINGS
@given(unit_quats)
def test_rotvec_from_quat_non_canonical_keeps_the_sign(q: np.ndarray) -> None:
    r = rotvec_from_quat(q, canonical=False)
    theta = np.linalg.norm(r)
    # 2π (or an ulp past it) only where q is within rounding of -1: there x, y, z are tiny
    # and θ = 2|xyz|·(θ/2)/|xyz| rounds either way.
    assert 0.0 <= theta < 2.0 * np.pi or (theta <= 2.0 * np.pi * (1 + 2 * EPS) and q[0] == -1.0)
    r_canonical = rotvec_from_quat(q)
    if np.all(q[1:] == 0.0):
        # ±1: θ = 0, or θ = 2π which lies outside [0, 2π); both are the identity.
        assert_array_equal(r, np.zeros(3))
        return
    assert (theta > np.pi) == (q[0] < 0.0) or abs(q[0]) < 1e-15
    # The same quaternion, not just the same rotation.
    assert_allclose(quat_from_rotvec(r), q, atol=1e-14)
    if q[0] >= 0.0:
        assert_array_equal(r, r_canonical)
    else:
        # The other way round the same axis: θ + θ_canonical = 2π with opposite axes.
        theta_canonical = np.linalg.norm(r_canonical)
        assert_allclose(theta + theta_canonical, 2.0 * np.pi, atol=1e-14)
        assert_allclose(r_canonical, -theta_canonical / theta * r, atol=1e-14)


@SETTINGS
@given(unit_quats)
def test_matrix_from_quat_matches_scipy(q: np.ndarray) -> None:
    R = matrix_from_quat(q)
    assert_allclose(R, _sp(q).as_matrix(), atol=1e-15)
    check_matrix(R, tolerance=1e-14)


@SETTINGS
@given(unit_quats)
def test_quat_from_matrix_matches_scipy(q: np.ndarray) -> None:
    R = _sp(q).as_matrix()
    q_out = quat_from_matrix(R)
    assert q_out[0] >= 0.0
    assert_allclose(np.linalg.norm(q_out), 1.0, rtol=1e-15)
    assert _sign_distance(q_out, q) < 1e-14
    assert _sign_distance(q_out, _wxyz(Rotation.from_matrix(R))) < 1e-14


@SETTINGS
@given(rotvecs)
def test_matrix_rotvec_conversions_match_scipy(r: np.ndarray) -> None:
    R = matrix_from_rotvec(r)
    assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    r_out = rotvec_from_matrix(R)
    expected = Rotation.from_matrix(R).as_rotvec()
    if np.linalg.norm(expected) < np.pi - 1e-6:
        assert_allclose(r_out, expected, atol=1e-13)
    assert_allclose(matrix_from_rotvec(r_out), R, atol=1e-14)


@SETTINGS
@given(unit_quats, unit_quats)
def test_quat_multiply_matches_scipy_composition(q1: np.ndarray, q2: np.ndarray) -> None:
    q = quat_multiply(q1, q2)
    assert _sign_distance(q, _wxyz(_sp(q1) * _sp(q2))) < 1e-14
    assert_allclose(matrix_from_quat(q), matrix_from_quat(q1) @ matrix_from_quat(q2), atol=1e-14)


def test_quat_multiply_hamilton_convention() -> None:
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    assert_array_equal(quat_multiply(i, j), k)
    assert_array_equal(quat_multiply(j, i), -k)
    assert_array_equal(quat_multiply(i, i), -IDENTITY)


@SETTINGS
@given(unit_quats, st.floats(0.1, 10.0))
def test_quat_inverse_and_conjugate(q: np.ndarray, scale: float) -> None:
    assert _sign_distance(quat_inverse(q), _wxyz(_sp(q).inv())) < 1e-15
    assert_array_equal(quat_conjugate(q), q * [1.0, -1.0, -1.0, -1.0])
    assert_allclose(quat_inverse(q), quat_conjugate(q), atol=1e-15)
    qs = scale * q
    assert_allclose(quat_multiply(qs, quat_inverse(qs)), IDENTITY, atol=1e-14)
    assert_allclose(quat_multiply(quat_inverse(qs), qs), IDENTITY, atol=1e-14)


@SETTINGS
@given(unit_quats, unit_quats)
def test_quat_angle_between_matches_scipy(q0: np.ndarray, q1: np.ndarray) -> None:
    theta = quat_angle_between(q0, q1)
    assert 0.0 <= theta <= np.pi
    assert_allclose(theta, (_sp(q0).inv() * _sp(q1)).magnitude(), atol=1e-12)
    assert theta == quat_angle_between(-q0, q1) == quat_angle_between(q0, -q1)
    assert_allclose(theta, quat_angle_between(q1, q0), atol=1e-15)


@SETTINGS
@given(unit_quats)
def test_tool_axis_matches_scipy(q: np.ndarray) -> None:
    z = tool_axis_from_quat(q)
    assert_allclose(z, _sp(q).apply([0.0, 0.0, 1.0]), atol=1e-15)
    assert_allclose(z, matrix_from_quat(q)[:, 2], atol=1e-15)


def test_tool_axis_simple_cases() -> None:
    assert_array_equal(tool_axis_from_quat(IDENTITY), [0.0, 0.0, 1.0])
    down = tool_axis_from_quat(quat_from_rotvec([np.pi, 0.0, 0.0]))
    assert_allclose(down, [0.0, 0.0, -1.0], atol=1e-15)


@SETTINGS
@given(rotvecs)
def test_quat_exp_matches_scipy(v: np.ndarray) -> None:
    q = quat_exp(v)
    assert _sign_distance(q, _wxyz(Rotation.from_rotvec(2.0 * v))) < 1e-13
    assert_allclose(q[0], np.cos(np.linalg.norm(v)), atol=1e-15)


@SETTINGS
@given(unit_quats, unit_quats)
def test_quat_slerp_matches_scipy(q0: np.ndarray, q1: np.ndarray) -> None:
    if np.dot(q0, q1) < 0.0:
        q1 = -q1
    t = np.linspace(0.0, 1.0, 7)
    expected = _wxyz(Slerp([0.0, 1.0], Rotation.from_quat(np.roll([q0, q1], -1, axis=-1)))(t))
    assert np.all(_sign_distance(quat_slerp(q0, q1, t), expected) < 1e-12)


def test_vectorised_batches_equal_single_calls() -> None:
    rng = np.random.default_rng(20250913)
    q = _random_quats(rng, (3, 5))
    q2 = _random_quats(rng, (3, 5))
    r = rng.normal(scale=2.0, size=(3, 5, 3))
    R = matrix_from_quat(q)
    assert quat_from_rotvec(r).shape == (3, 5, 4)
    assert R.shape == (3, 5, 3, 3)
    for i in range(3):
        for j in range(5):
            assert_array_equal(quat_from_rotvec(r)[i, j], quat_from_rotvec(r[i, j]))
            assert_array_equal(rotvec_from_quat(q)[i, j], rotvec_from_quat(q[i, j]))
            assert_array_equal(R[i, j], matrix_from_quat(q[i, j]))
            assert_array_equal(quat_from_matrix(R)[i, j], quat_from_matrix(R[i, j]))
            assert_array_equal(quat_log(q)[i, j], quat_log(q[i, j]))
            assert_array_equal(quat_exp(r)[i, j], quat_exp(r[i, j]))
            assert_array_equal(quat_multiply(q, q2)[i, j], quat_multiply(q[i, j], q2[i, j]))
            assert_array_equal(
                quat_angle_between(q, q2)[i, j], quat_angle_between(q[i, j], q2[i, j])
            )
            assert_array_equal(tool_axis_from_quat(q)[i, j], tool_axis_from_quat(q[i, j]))
            assert_array_equal(
                quat_from_two_vectors(r, r[::-1])[i, j],
                quat_from_two_vectors(r[i, j], r[::-1][i, j]),
            )
    flat = Rotation.from_quat(np.roll(q.reshape(-1, 4), -1, axis=-1))
    assert_allclose(R.reshape(-1, 3, 3), flat.as_matrix(), atol=1e-15)
    # Broadcasting one quaternion against a batch.
    assert quat_multiply(q[0, 0], q2).shape == (3, 5, 4)
    assert quat_angle_between(q[0, 0], q2).shape == (3, 5)


def test_empty_batches() -> None:
    assert quat_from_rotvec(np.zeros((0, 3))).shape == (0, 4)
    assert rotvec_from_quat(np.zeros((0, 4))).shape == (0, 3)
    assert quat_from_matrix(np.zeros((0, 3, 3))).shape == (0, 4)
    assert quat_hemisphere_continuous(np.zeros((0, 4))).shape == (0, 4)


# --- round trips and the awkward angles -------------------------------------------------------

ROUND_TRIP_ANGLES = [
    0.0,
    1e-300,
    1e-12,
    1e-8,
    1e-4,
    1e-3 * (1.0 - EPS),
    1e-3,
    1e-3 * (1.0 + EPS),
    0.5,
    1.0,
    np.pi / 2.0,
    2.0,
    3.0,
    np.pi - 1e-6,
    np.pi - 1e-9,
    np.pi,
]


@pytest.mark.parametrize("angle", ROUND_TRIP_ANGLES)
@pytest.mark.parametrize("axis", AXES, ids=range(len(AXES)))
def test_rotvec_quat_rotvec_round_trip(angle: float, axis: np.ndarray) -> None:
    r = angle * axis
    q = quat_from_rotvec(r)
    assert_allclose(np.linalg.norm(q), 1.0, rtol=2 * EPS)
    r_out = rotvec_from_quat(q)
    r_raw = rotvec_from_quat(q, canonical=False)
    r_matrix = rotvec_from_matrix(matrix_from_rotvec(r))
    if angle == np.pi:
        # π·n and -π·n are the same rotation; rounding of |r| decides the sign of
        # w = cos(θ/2) ≈ ±1e-16, and the matrix path cannot tell them apart at all.
        r_out, r_raw, r_matrix = (np.sign(np.dot(x, axis)) * x for x in (r_out, r_raw, r_matrix))
    assert np.linalg.norm(r_out - r) <= 4 * EPS * angle
    assert np.linalg.norm(r_raw - r) <= 4 * EPS * angle
    assert np.linalg.norm(r_matrix - r) <= 1e-14 + 4 * EPS * angle


@pytest.mark.parametrize("angle", [1e-300, 1e-100, 1e-20, 1e-12, 1e-6, 1e-3, 1e-2])
def test_small_angles_keep_relative_precision(angle: float) -> None:
    r = angle * AXES[6]
    q = quat_from_rotvec(r)
    # Compared with scipy's own small-angle series rather than the cancellation-prone formula.
    assert_allclose(q[1:], _wxyz(Rotation.from_rotvec(r))[1:], rtol=4 * EPS)
    assert_allclose(rotvec_from_quat(q), r, rtol=4 * EPS)
    v = 0.5 * r
    assert_allclose(quat_log(quat_exp(v)), v, rtol=4 * EPS)
    # A quaternion whose vector part is far below rounding of w still gives its exact rotvec.
    exact = 2.0 * np.arctan(0.5 * angle) * AXES[6]
    assert_allclose(rotvec_from_quat([1.0, *v]), exact, rtol=4 * EPS)


def test_extreme_magnitudes_neither_underflow_nor_overflow() -> None:
    assert_allclose(check_quaternion([1e200, 1e200, 0.0, 0.0]), [0.5**0.5, 0.5**0.5, 0, 0])
    assert_allclose(check_quaternion([0.0, 0.0, 3e-320, 0.0]), [0.0, 0.0, 1.0, 0.0])
    quarter_turn = quat_from_rotvec([0.0, 0.0, np.pi / 2])
    assert_allclose(quat_from_two_vectors([1e-200, 0, 0], [0, 1e200, 0]), quarter_turn)
    # Next to -1 the direction of the vector part survives even when its squares underflow.
    axis = AXES[6]
    r = rotvec_from_quat([-1.0, *(1e-200 * axis)], canonical=False)
    assert_allclose(r, 2.0 * np.pi * axis, rtol=4 * EPS)
    # |log q| ≈ π carries ulps of 4e-16, which sin turns into the vector part.
    assert_allclose(quat_exp(quat_log([-1.0, *(1e-200 * axis)])), -IDENTITY, atol=1e-15)
    assert_allclose(quat_angle_between(IDENTITY, [1.0, 1e-200, 0.0, 0.0]), 2e-200, rtol=4 * EPS)
    assert np.all(np.isfinite(quat_exp([1e200, 1e200, 1e200])))


def test_identity_is_exact() -> None:
    assert_array_equal(quat_from_rotvec(np.zeros(3)), IDENTITY)
    assert_array_equal(rotvec_from_quat(IDENTITY), np.zeros(3))
    assert_array_equal(quat_log(IDENTITY), np.zeros(3))
    assert_array_equal(quat_exp(np.zeros(3)), IDENTITY)
    assert_array_equal(matrix_from_quat(IDENTITY), np.eye(3))
    assert_array_equal(quat_from_matrix(np.eye(3)), IDENTITY)


@pytest.mark.parametrize("turns", [1, 2, 3])
def test_quat_from_rotvec_beyond_two_pi(turns: int) -> None:
    axis = AXES[7]
    q = quat_from_rotvec(2.0 * np.pi * turns * axis)
    assert_allclose(q, (-1.0) ** turns * IDENTITY, atol=1e-14)
    assert_allclose(rotvec_from_quat(q), np.zeros(3), atol=1e-14)
    r = (2.0 * np.pi * turns + 0.7) * axis
    assert_allclose(rotvec_from_quat(quat_from_rotvec(r)), 0.7 * axis, atol=1e-13)
    assert _sign_distance(quat_from_rotvec(r), _wxyz(Rotation.from_rotvec(r))) < 1e-14


def test_rotvec_from_quat_of_minus_one() -> None:
    assert_array_equal(rotvec_from_quat(-IDENTITY), np.zeros(3))
    assert_array_equal(rotvec_from_quat(-IDENTITY, canonical=False), np.zeros(3))


@pytest.mark.parametrize("axis", AXES, ids=range(len(AXES)))
def test_matrix_round_trip_at_exactly_180_degrees(axis: np.ndarray) -> None:
    # Built independently of core: a half turn is R = 2 n nᵀ - I.
    R = 2.0 * np.outer(axis, axis) - np.eye(3)
    check_matrix(R, tolerance=1e-15)
    q = quat_from_matrix(R)
    assert q[0] >= 0.0
    assert abs(q[0]) < 1e-15
    assert _sign_distance(q, np.array([0.0, *axis])) < 1e-15
    assert_allclose(matrix_from_quat(q), R, atol=1e-15)
    r = rotvec_from_matrix(R)
    assert_allclose(np.linalg.norm(r), np.pi, rtol=1e-15)
    assert min(np.linalg.norm(r - np.pi * axis), np.linalg.norm(r + np.pi * axis)) < 1e-14
    assert _sign_distance(q, _wxyz(Rotation.from_matrix(R))) < 1e-15


def test_matrix_round_trip_at_180_degrees_random_axes() -> None:
    rng = np.random.default_rng(180)
    axes = _normalised(rng.normal(size=(500, 3)))
    R = 2.0 * axes[:, :, None] * axes[:, None, :] - np.eye(3)
    q = quat_from_matrix(R)
    assert np.all(q[:, 0] >= 0.0)
    assert np.all(np.abs(q[:, 0]) < 1e-15)
    assert np.all(_sign_distance(q[:, 1:], axes) < 1e-15)
    assert_allclose(matrix_from_quat(q), R, atol=1e-15)
    assert_allclose(matrix_from_rotvec(rotvec_from_matrix(R)), R, atol=1e-14)


@pytest.mark.parametrize("delta", [1e-6, 1e-9, 1e-12])
def test_matrix_round_trip_just_below_180_degrees(delta: float) -> None:
    rng = np.random.default_rng(179)
    axes = _normalised(rng.normal(size=(200, 3)))
    r = (np.pi - delta) * axes
    r_out = rotvec_from_matrix(matrix_from_rotvec(r))
    # From a matrix the angle near π is conditioned by the skew part, ~2δ: ~eps absolute.
    assert_allclose(r_out, r, atol=1e-13)


@SETTINGS
@given(unit_quats)
def test_matrix_quat_round_trip(q: np.ndarray) -> None:
    q_out = quat_from_matrix(matrix_from_quat(q))
    assert q_out[0] >= 0.0
    assert _sign_distance(q_out, q) < 1e-14


def test_quat_from_matrix_accepts_slightly_non_orthonormal() -> None:
    R = matrix_from_rotvec([0.1, 2.0, -0.4]) + 1e-8
    q = quat_from_matrix(R)
    assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
    assert_allclose(matrix_from_quat(q), R, atol=1e-7)
    with pytest.raises(ValueError, match="orthonormal"):
        quat_from_matrix(R, tolerance=1e-10)


# --- canonical=False continuity ---------------------------------------------------------------


def test_non_canonical_rotvec_is_continuous_across_pi() -> None:
    axis = AXES[6]
    theta = np.linspace(2.9, 3.4, 51)
    assert np.any(theta < np.pi) and np.any(theta > np.pi)
    qs = quat_from_rotvec(theta[:, None] * axis)
    assert_array_equal(quat_hemisphere_continuous(qs), qs)
    assert np.any(qs[:, 0] < 0.0) and np.any(qs[:, 0] > 0.0)

    r = rotvec_from_quat(qs, canonical=False)
    assert_allclose(r, theta[:, None] * axis, atol=1e-14)
    assert np.max(np.linalg.norm(np.diff(r, axis=0), axis=1)) < 0.011

    # The pendant form jumps from π·n to -π·n at the crossing, by about 2π.
    r_canonical = rotvec_from_quat(qs)
    assert np.all(np.linalg.norm(r_canonical, axis=1) <= np.pi + 1e-15)
    assert np.max(np.linalg.norm(np.diff(r_canonical, axis=0), axis=1)) > 6.0


def test_non_canonical_rotvec_continuous_on_canonicalised_wobbly_path() -> None:
    rng = np.random.default_rng(31415)
    n = 400
    theta = np.linspace(2.6, 3.7, n)
    wobble = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)
    axes = _normalised(AXES[5] + wobble)
    r_true = theta[:, None] * axes
    q_raw = quat_from_rotvec(r_true)
    # What a pendant reports: canonical quaternions, w ≥ 0, so the signs jump at the crossing.
    q_canonical = np.where(q_raw[:, :1] < 0.0, -q_raw, q_raw)
    assert np.min(np.sum(q_canonical[1:] * q_canonical[:-1], axis=1)) < 0.0

    qs = quat_hemisphere_continuous(q_canonical)
    assert np.all(np.sum(qs[1:] * qs[:-1], axis=1) >= 0.0)
    r = rotvec_from_quat(qs, canonical=False)
    assert_allclose(r, r_true, atol=1e-13)
    steps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    true_steps = np.linalg.norm(np.diff(r_true, axis=0), axis=1)
    assert np.max(steps) < 2.0 * np.max(true_steps)


def test_paper_table1_crosses_pi_continuously() -> None:
    poses = np.loadtxt(FIXTURES / "paper-table1.csv", delimiter=",", skiprows=1)
    _, q = pq_from_ur_pose_mm(poses)
    # P3 → P4 is printed as a sign flip: far apart as vectors, close as orientations.
    assert np.linalg.norm(poses[3, 3:] - poses[2, 3:]) > 6.0
    assert np.degrees(quat_angle_between(q[2], q[3])) < 25.0
    qs = quat_hemisphere_continuous(q)
    r = rotvec_from_quat(qs, canonical=False)
    assert np.max(np.linalg.norm(r, axis=1)) > np.pi
    assert np.max(np.linalg.norm(np.diff(r, axis=0), axis=1)) < 1.1
    # Same orientations as taught.
    assert np.all(_sign_distance(quat_from_rotvec(r), q) < 1e-14)


# --- log / exp --------------------------------------------------------------------------------


@SETTINGS
@given(unit_quats)
def test_exp_of_log_is_identity(q: np.ndarray) -> None:
    v = quat_log(q)
    half = np.linalg.norm(v)
    assert 0.0 <= half <= np.pi
    if q[0] < -1e-12:
        assert half > np.pi / 2.0
    # The same quaternion, sign included.
    assert_allclose(quat_exp(v), q, atol=2e-15)
    if not np.all(q[1:] == 0.0):
        assert_allclose(2.0 * v, rotvec_from_quat(q, canonical=False), atol=1e-14)


@SETTINGS
@given(arrays(np.float64, 3, elements=st.floats(-1.8, 1.8, allow_nan=False)))
def test_log_of_exp_is_identity(v: np.ndarray) -> None:
    # Inside the ball |v| < π, where log is the inverse branch.
    assert_allclose(quat_log(quat_exp(v)), v, atol=1e-14)


@pytest.mark.parametrize("axis", AXES[:4], ids=range(4))
def test_log_at_and_near_minus_one(axis: np.ndarray) -> None:
    assert_allclose(quat_exp(quat_log(-IDENTITY)), -IDENTITY, atol=1e-15)
    assert_allclose(np.linalg.norm(quat_log(-IDENTITY)), np.pi)
    q = quat_exp((np.pi - 1e-9) * axis)
    assert_allclose(quat_log(q), (np.pi - 1e-9) * axis, atol=1e-13)


def test_log_normalises_and_is_vectorised() -> None:
    q = np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 3.0], [-1.0, 1.0, 0.0, 0.0]])
    v = quat_log(q)
    assert_allclose(v, [[0, 0, 0], [0, 0, np.pi / 2], [3 * np.pi / 4, 0, 0]], atol=1e-15)


# --- slerp ------------------------------------------------------------------------------------


@SETTINGS
@given(unit_quats, unit_quats)
def test_slerp_endpoints_and_constant_angular_speed(q0: np.ndarray, q1: np.ndarray) -> None:
    if np.dot(q0, q1) < 0.0:
        q1 = -q1
    assert_allclose(quat_slerp(q0, q1, 0.0), q0, atol=1e-15)
    assert_allclose(quat_slerp(q0, q1, 1.0), q1, atol=1e-15)
    t = np.linspace(0.0, 1.0, 21)
    qt = quat_slerp(q0, q1, t)
    assert qt.shape == (21, 4)
    assert_allclose(np.linalg.norm(qt, axis=1), 1.0, rtol=1e-14)
    total = quat_angle_between(q0, q1)
    assert_allclose(quat_angle_between(q0, qt), t * total, atol=1e-12)
    assert_allclose(quat_angle_between(qt, q1), (1.0 - t) * total, atol=1e-12)


def test_slerp_does_not_flip_hemisphere() -> None:
    q1 = quat_from_rotvec([0.0, 0.0, 1.5 * np.pi])
    assert q1[0] < 0.0
    half = quat_slerp(IDENTITY, q1, 0.5)
    # The raw form goes the long way: 3π/4 of rotation at t = 0.5, not the short -π/4.
    assert_allclose(half, quat_from_rotvec([0.0, 0.0, 0.75 * np.pi]), atol=1e-15)
    assert_allclose(quat_angle_between(IDENTITY, half), 0.75 * np.pi, atol=1e-14)
    assert_allclose(quat_slerp(IDENTITY, q1, 1.0), q1, atol=1e-15)


def test_slerp_broadcasting() -> None:
    rng = np.random.default_rng(7)
    q0 = _random_quats(rng, (6,))
    q1 = _random_quats(rng, (6,))
    t = rng.uniform(size=6)
    batch = quat_slerp(q0, q1, t)
    assert batch.shape == (6, 4)
    for i in range(6):
        assert_allclose(batch[i], quat_slerp(q0[i], q1[i], t[i]), atol=1e-15)
    assert quat_slerp(q0[0], q1[0], np.linspace(0, 1, 9)).shape == (9, 4)
    assert quat_slerp(q0[0], q1[0], 0.25).shape == (4,)
    assert quat_slerp(q0, q1, 0.25).shape == (6, 4)
    assert quat_slerp(q0[0], q1, t).shape == (6, 4)
    with pytest.raises(ValueError, match=r"broadcast.*shape \(6, 4\).*t shape \(5,\)"):
        quat_slerp(q0, q1, np.zeros(5))


@pytest.mark.parametrize("gap", [0.0, 1e-300, 1e-15, 1e-10, 1e-7, 1e-6, 2e-6])
def test_slerp_nearly_equal_quaternions(gap: float) -> None:
    q0 = _normalised(np.array([0.3, -0.5, 0.2, 0.7]))
    q1 = quat_multiply(q0, quat_exp(0.5 * gap * AXES[6]))
    t = np.linspace(0.0, 1.0, 11)
    qt = quat_slerp(q0, q1, t)
    assert np.all(np.isfinite(qt))
    assert_allclose(np.linalg.norm(qt, axis=1), 1.0, rtol=4 * EPS)
    assert_allclose(qt[0], q0, atol=2 * EPS)
    assert_allclose(qt[-1], q1, atol=2 * EPS)
    angle = quat_angle_between(q0, qt)
    assert_allclose(angle, t * quat_angle_between(q0, q1), atol=1e-15, rtol=1e-6)


def test_slerp_antipodal_is_finite_and_unit() -> None:
    q0 = _normalised(np.array([0.3, -0.5, 0.2, 0.7]))
    t = np.linspace(0.0, 1.0, 11)
    qt = quat_slerp(q0, -q0, t)
    assert np.all(np.isfinite(qt))
    assert_allclose(np.linalg.norm(qt, axis=1), 1.0, rtol=4 * EPS)
    assert_allclose(qt[0], q0, atol=1e-15)
    assert_allclose(qt[-1], -q0, atol=1e-15)
    assert_allclose(quat_slerp(q0, -q0, t), qt)


# --- hemisphere continuity --------------------------------------------------------------------


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_hemisphere_continuous(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.4, size=(n, 3))
    q_true = quat_from_rotvec(np.cumsum(steps, axis=0))
    signs = rng.choice([-1.0, 1.0], size=(n, 1))
    q_in = signs * q_true
    q_out = quat_hemisphere_continuous(q_in)
    assert_array_equal(q_out[0], q_in[0])
    assert np.all(np.sum(q_out[1:] * q_out[:-1], axis=1) >= 0.0)
    flipped = np.all(q_out == -q_in, axis=1)
    assert np.all(flipped | np.all(q_out == q_in, axis=1))
    assert_array_equal(quat_hemisphere_continuous(q_out), q_out)


def test_hemisphere_continuous_sequential_and_batched() -> None:
    q = np.array([IDENTITY, -IDENTITY, -IDENTITY, IDENTITY, [0.0, 1.0, 0.0, 0.0]])
    out = quat_hemisphere_continuous(q)
    assert_array_equal(out[:4], np.tile(IDENTITY, (4, 1)))
    # Orthogonal to its predecessor (dot 0): kept.
    assert_array_equal(out[4], q[4])
    stacked = np.stack([q, -q])
    assert_array_equal(quat_hemisphere_continuous(stacked), np.stack([out, -out]))
    # Magnitudes are left alone.
    assert_array_equal(quat_hemisphere_continuous(3.0 * q), 3.0 * out)


# --- angle between ----------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [1e-12, 1e-9, 1e-6, 1.0, np.pi - 1e-6, np.pi - 1e-9])
def test_angle_between_is_accurate_near_zero_and_pi(angle: float) -> None:
    rng = np.random.default_rng(11)
    q0 = _random_quats(rng, (50,))
    axes = _normalised(rng.normal(size=(50, 3)))
    q1 = quat_multiply(q0, quat_from_rotvec(angle * axes))
    # An arccos of the dot product would give 0 or ~1.5e-8 below 1e-8 rad.
    assert_allclose(quat_angle_between(q0, q1), angle, rtol=1e-6, atol=1e-15)
    assert_allclose(quat_angle_between(q0, -q1), angle, rtol=1e-6, atol=1e-15)


def test_angle_between_returns_array() -> None:
    theta = quat_angle_between(IDENTITY, [0.0, 1.0, 0.0, 0.0])
    assert isinstance(theta, np.ndarray)
    assert theta.shape == ()
    assert_allclose(theta, np.pi)


# --- minimal rotation between two vectors -----------------------------------------------------


def _angle_between_vectors(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


@SETTINGS
@given(vectors, vectors)
def test_quat_from_two_vectors(a: np.ndarray, b: np.ndarray) -> None:
    q = quat_from_two_vectors(a, b)
    assert_allclose(np.linalg.norm(q), 1.0, rtol=4 * EPS)
    assert q[0] >= 0.0
    ua, ub = _normalised(a), _normalised(b)
    assert_allclose(matrix_from_quat(q) @ ua, ub, atol=1e-14)
    assert_allclose(_sp(q).apply(ua), ub, atol=1e-14)
    # Minimal: the rotation angle is the angle between the vectors, about an axis normal to both.
    assert_allclose(quat_angle_between(IDENTITY, q), _angle_between_vectors(a, b), atol=1e-12)
    assert abs(np.dot(q[1:], ua)) < 1e-14
    assert abs(np.dot(q[1:], ub)) < 1e-14


@pytest.mark.parametrize("scale", [1.0, 1e-6, 3.0, 1e6])
@pytest.mark.parametrize("axis", AXES, ids=range(len(AXES)))
def test_quat_from_two_vectors_parallel(axis: np.ndarray, scale: float) -> None:
    q = quat_from_two_vectors(axis, scale * axis)
    assert_allclose(q, IDENTITY, atol=1e-16)


@pytest.mark.parametrize("axis", AXES, ids=range(len(AXES)))
def test_quat_from_two_vectors_antiparallel(axis: np.ndarray) -> None:
    q = quat_from_two_vectors(2.0 * axis, -0.5 * axis)
    assert np.all(np.isfinite(q))
    assert_allclose(np.linalg.norm(q), 1.0, rtol=4 * EPS)
    assert_allclose(quat_angle_between(IDENTITY, q), np.pi, atol=1e-15)
    assert abs(np.dot(q[1:], axis)) < 1e-15
    assert_allclose(matrix_from_quat(q) @ axis, -axis, atol=1e-15)
    # Deterministic, also inside a batch.
    assert_array_equal(quat_from_two_vectors(axis, -axis), quat_from_two_vectors(axis, -axis))
    batch = quat_from_two_vectors(np.stack([axis, AXES[6]]), np.stack([-axis, AXES[0]]))
    assert_array_equal(batch[0], quat_from_two_vectors(axis, -axis))


@pytest.mark.parametrize("offset", [1e-6, 1e-9, 1e-12, 1e-15])
@pytest.mark.parametrize("axis", AXES, ids=range(len(AXES)))
def test_quat_from_two_vectors_nearly_antiparallel(axis: np.ndarray, offset: float) -> None:
    b = -axis + offset * _perpendicular(axis)
    q = quat_from_two_vectors(axis, b)
    assert_allclose(matrix_from_quat(q) @ axis, _normalised(b), atol=4e-15)
    assert_allclose(quat_angle_between(IDENTITY, q), _angle_between_vectors(axis, b), atol=1e-14)


def test_quat_from_two_vectors_broadcasts() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(10, 3))
    b = np.array([0.0, 0.0, -5.0])
    q = quat_from_two_vectors(a, b)
    assert q.shape == (10, 4)
    rotated = np.einsum("nij,nj->ni", matrix_from_quat(q), _normalised(a))
    assert_allclose(rotated, np.tile([0.0, 0.0, -1.0], (10, 1)), atol=1e-14)


# --- UR pose format ---------------------------------------------------------------------------


def test_paper_point_to_pq_and_back() -> None:
    assert MM_PER_M == 1000.0
    p, q = pq_from_ur_pose_mm(PAPER_POINT)
    assert_allclose(p, [-0.76158, 0.27371, 0.20117], rtol=1e-15)
    assert_allclose(q, _wxyz(Rotation.from_rotvec(PAPER_POINT[3:])), atol=1e-15)
    assert_allclose(np.linalg.norm(q), 1.0, rtol=2 * EPS)
    pose = ur_pose_mm_from_pq(p, q)
    assert pose.shape == (6,)
    assert_allclose(pose, PAPER_POINT, rtol=1e-14, atol=1e-14)
    # The tool axis at P1 of Table 1 points mostly down into the surface.
    assert tool_axis_from_quat(q)[2] < -0.5


@pytest.mark.parametrize("table", ["paper-table1.csv", "paper-table2.csv", "paper-table3.csv"])
def test_paper_tables_round_trip(table: str) -> None:
    poses = np.loadtxt(FIXTURES / table, delimiter=",", skiprows=1)
    p, q = pq_from_ur_pose_mm(poses)
    assert p.shape == (len(poses), 3)
    assert q.shape == (len(poses), 4)
    assert_allclose(p * MM_PER_M, poses[:, :3], rtol=1e-15)
    assert_allclose(ur_pose_mm_from_pq(p, q), poses, rtol=1e-13, atol=1e-13)
    assert_allclose(ur_pose_mm_from_pq(p, -q), poses, rtol=1e-13, atol=1e-13)


def test_ur_pose_canonical_versus_raw() -> None:
    axis = AXES[6]
    pose = np.array([100.0, -200.0, 300.0, *(3.5 * axis)])
    p, q = pq_from_ur_pose_mm(pose)
    assert q[0] < 0.0
    assert_allclose(ur_pose_mm_from_pq(p, q, canonical=False), pose, atol=1e-13)
    pendant = ur_pose_mm_from_pq(p, q)
    assert_allclose(pendant[3:], -(2.0 * np.pi - 3.5) * axis, atol=1e-13)
    assert_allclose(pendant[:3], pose[:3], rtol=1e-15)


def test_ur_pose_batches_and_broadcasting() -> None:
    rng = np.random.default_rng(6)
    poses = np.concatenate(
        [rng.uniform(-900, 900, size=(2, 5, 3)), rng.normal(size=(2, 5, 3))], axis=-1
    )
    p, q = pq_from_ur_pose_mm(poses)
    assert p.shape == (2, 5, 3)
    assert q.shape == (2, 5, 4)
    assert_allclose(ur_pose_mm_from_pq(p, q), poses, atol=1e-12)
    # One orientation for many positions.
    assert ur_pose_mm_from_pq(p, q[0, 0]).shape == (2, 5, 6)
    with pytest.raises(ValueError, match=r"broadcast.*\(2, 5, 3\).*\(3, 4\)"):
        ur_pose_mm_from_pq(p, q[0, :3])


@pytest.mark.parametrize("tiny", [5e-324, 1e-310, 1e-301])
def test_log_next_to_minus_one_with_subnormal_xyz_is_finite(tiny: float) -> None:
    """θ/2 / |x, y, z| overflows there; the axis must come out unit and θ/2 = π."""
    q = np.array([-1.0, tiny, tiny, 0.0])
    with np.errstate(over="raise", divide="raise", invalid="raise"):
        v = quat_log(q)
        r = rotvec_from_quat(q, canonical=False)
    assert np.isfinite(v).all() and np.isfinite(r).all()
    assert abs(np.linalg.norm(v) - np.pi) <= 4 * EPS
    assert abs(np.linalg.norm(r) - 2.0 * np.pi) <= 8 * EPS
    assert_allclose(quat_exp(v), q, atol=1e-15)


def test_check_quaternion_one_pass_and_careful_paths_agree() -> None:
    """Rows in range take one pass; one row out of range sends all through the careful norm:
    each row comes out the same either way."""
    rng = np.random.default_rng(7)
    q = rng.normal(size=(50, 4))
    expected = q / np.linalg.norm(q, axis=1, keepdims=True)
    assert_array_equal(check_quaternion(q), check_quaternion(q.tolist()))
    assert_allclose(check_quaternion(q), expected, rtol=2 * EPS)
    mixed = np.vstack([q, [[1e200, 0.0, 0.0, 1e200]], [[0.0, 1e-200, 0.0, 0.0]]])
    out = check_quaternion(mixed)
    assert_allclose(out[:50], expected, rtol=4 * EPS)
    assert_allclose(out[50:], [[0.5**0.5, 0, 0, 0.5**0.5], [0, 1, 0, 0]], rtol=4 * EPS)
    for bad in (np.nan, np.inf):
        broken = q.copy()
        broken[13, 2] = bad
        with pytest.raises(ValueError, match=r"finite.*index \(13, 2\)"):
            check_quaternion(broken)
    zero = q.copy()
    zero[21] = 0.0
    with pytest.raises(ValueError, match=r"non-zero norm.*index \(21,\)"):
        check_quaternion(zero)


def test_rpy_from_rotvec_is_the_pendants_fixed_axis_roll_pitch_yaw() -> None:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll); back to the same rotation for random rotations, and at
    pitch ±90° (a horizontal tool axis) without a warning, yaw 0."""
    rng = np.random.default_rng(19)
    r = Rotation.random(200, random_state=rng).as_rotvec()
    rpy = rpy_from_rotvec(r)
    roll, pitch, yaw = rpy.T
    Rz = Rotation.from_rotvec(np.outer(yaw, [0, 0, 1]))
    Ry = Rotation.from_rotvec(np.outer(pitch, [0, 1, 0]))
    Rx = Rotation.from_rotvec(np.outer(roll, [1, 0, 0]))
    np.testing.assert_allclose((Rz * Ry * Rx).as_matrix(), matrix_from_rotvec(r), atol=1e-9)
    assert np.all(np.abs(pitch) <= np.pi / 2 + 1e-12)
    side = rpy_from_rotvec([0.0, np.pi / 2, 0.0])  # tool z along base x
    np.testing.assert_allclose(side, [0.0, np.pi / 2, 0.0], atol=1e-9)
    assert rpy_from_rotvec(np.zeros((0, 3))).shape == (0, 3)
