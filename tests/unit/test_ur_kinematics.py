"""Tests for core.ur_kinematics: UR forward kinematics, the closed-form inverse, TCP offsets.

The forward kinematics is checked against poses worked out by hand from the DH table (zero
joints, the arm upright) and against a plain product of textbook DH matrices; the inverse
against the forward kinematics, on joint vectors from seeded generators, so every run tests
the same cases.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from core.poses import matrix_from_rotvec, rotvec_from_matrix
from core.ur_kinematics import (
    ALPHA_RAD,
    UR5E,
    UR10,
    UR10E,
    UR_MODELS,
    T_base_flange_from_joints,
    T_base_flange_from_pose_base_tcp,
    T_base_flange_from_T_base_tcp,
    URParameters,
    joint_frames,
    joints_from_T_base_flange,
    nearest_solution,
    wrap_angle,
)

MODELS = [UR10, UR10E, UR5E]
SEEDS = range(4)
SAMPLES = 250
#: Joint recovery and FK residuals away from singularities.
TOL = 1e-9
#: At the elbow singularity (arm stretched) θ₃ is only good to about √ε.
SINGULAR_TOL = 1e-7


def transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def textbook_fk(q: np.ndarray, dh: URParameters) -> np.ndarray:
    """Product of standard DH matrices with cos α and sin α in floating point."""
    T = np.eye(4)
    for theta, d, a, alpha in zip(q, dh.d, dh.a, dh.alpha, strict=True):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        T = T @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return T


def angular_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Largest per-joint difference taken the short way round, per row."""
    out: np.ndarray = np.max(np.abs(wrap_angle(np.asarray(a) - np.asarray(b))), axis=-1)
    return out


# -- the tables -----------------------------------------------------------------------------


def test_published_parameters() -> None:
    # Universal Robots' published DH tables, m (guards against a typo in the module).
    assert (UR10.d1, UR10.a2, UR10.a3, UR10.d4, UR10.d5, UR10.d6) == (
        0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922
    )  # fmt: skip
    assert (UR10E.d1, UR10E.a2, UR10E.a3, UR10E.d4, UR10E.d5, UR10E.d6) == (
        0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655
    )  # fmt: skip
    assert (UR5E.d1, UR5E.a2, UR5E.a3, UR5E.d4, UR5E.d5, UR5E.d6) == (
        0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996
    )  # fmt: skip
    assert UR10.alpha == ALPHA_RAD == (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
    assert UR10.d == (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
    assert UR10.a == (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
    assert UR_MODELS == {"ur10": UR10, "ur10e": UR10E, "ur5e": UR5E}


def test_parameters_are_frozen_and_checked() -> None:
    with pytest.raises(AttributeError):
        UR10.d1 = 0.2  # type: ignore[misc]
    with pytest.raises(ValueError, match="d4"):
        URParameters("bad", d1=0.1, a2=-0.6, a3=-0.5, d4=float("nan"), d5=0.1, d6=0.1)
    with pytest.raises(ValueError, match="d6 must be > 0"):
        URParameters("bad", d1=0.1, a2=-0.6, a3=-0.5, d4=0.1, d5=0.1, d6=0.0)
    with pytest.raises(ValueError, match="a2 and a3"):
        URParameters("bad", d1=0.1, a2=-0.5, a3=-0.5, d4=0.1, d5=0.1, d6=0.1)


# -- forward kinematics ---------------------------------------------------------------------


def test_ur10_zero_configuration() -> None:
    T = T_base_flange_from_joints(np.zeros(6), UR10)
    # x = a2 + a3, y = -(d4 + d6), z = d1 - d5; the flange z axis along the base's -y.
    assert_allclose(T[:3, 3], [-1.1843, -0.256141, 0.0116], atol=1e-15)
    assert_allclose(T[:3, :3], [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], atol=1e-15)
    assert_allclose(T[3], [0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize("dh", MODELS, ids=lambda m: m.name)
def test_zero_and_upright_configurations(dh: URParameters) -> None:
    T = T_base_flange_from_joints(np.zeros(6), dh)
    assert_allclose(T[:3, 3], [dh.a2 + dh.a3, -(dh.d4 + dh.d6), dh.d1 - dh.d5], atol=1e-15)
    # Shoulder and wrist 1 at -90°: the arm stands straight up, the flange facing -y.
    up = T_base_flange_from_joints([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0], dh)
    assert_allclose(up[:3, 3], [0.0, -(dh.d4 + dh.d6), dh.d1 - dh.a2 - dh.a3 + dh.d5], atol=1e-15)
    assert_allclose(up[:3, 2], [0.0, -1.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("dh", MODELS, ids=lambda m: m.name)
def test_forward_kinematics_matches_textbook_dh(dh: URParameters) -> None:
    rng = np.random.default_rng(11)
    for q in rng.uniform(-2.0 * math.pi, 2.0 * math.pi, (50, 6)):
        assert_allclose(T_base_flange_from_joints(q, dh), textbook_fk(q, dh), atol=1e-14)


def test_joint_frames() -> None:
    rng = np.random.default_rng(5)
    q = rng.uniform(-math.pi, math.pi, (3, 2, 6))
    frames = joint_frames(q, UR10)
    assert frames.shape == (3, 2, 7, 4, 4)
    assert_allclose(frames[..., 0, :, :], np.broadcast_to(np.eye(4), (3, 2, 4, 4)))
    assert_allclose(frames[..., 6, :, :], T_base_flange_from_joints(q, UR10), atol=0.0)
    R = frames[..., :3, :3]
    assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    # Joints 2-4 turn about z₁ = (sin θ₁, -cos θ₁, 0); the shoulder sits d1 above the base.
    q1 = q[..., 0]
    z1 = np.stack([np.sin(q1), -np.cos(q1), np.zeros_like(q1)], axis=-1)
    for i in (1, 2, 3):
        assert_allclose(frames[..., i, :3, 2], z1, atol=1e-15)
    assert_allclose(frames[..., 1, :3, 3], np.broadcast_to([0.0, 0.0, UR10.d1], (3, 2, 3)))
    # The links between have the published lengths.
    upper = np.linalg.norm(frames[..., 2, :3, 3] - frames[..., 1, :3, 3], axis=-1)
    fore = np.linalg.norm(frames[..., 3, :3, 3] - frames[..., 2, :3, 3], axis=-1)
    assert_allclose(upper, -UR10.a2)
    assert_allclose(fore, -UR10.a3)


# -- inverse kinematics ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("dh", MODELS, ids=lambda m: m.name)
def test_inverse_contains_the_original_and_every_solution_is_exact(
    dh: URParameters, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    counts = []
    for q in rng.uniform(-2.0 * math.pi, 2.0 * math.pi, (SAMPLES, 6)):
        T = T_base_flange_from_joints(q, dh)
        solutions = joints_from_T_base_flange(T, dh)
        assert solutions.ndim == 2
        assert 1 <= len(solutions) <= 8
        counts.append(len(solutions))
        assert np.all(solutions > -math.pi)
        assert np.all(solutions <= math.pi)
        assert angular_distance(solutions, q).min() < TOL
        assert_allclose(
            T_base_flange_from_joints(solutions, dh),
            np.broadcast_to(T, (len(solutions), 4, 4)),
            atol=TOL,
        )
    # Most poses in the middle of the workspace have all eight.
    assert np.mean(np.array(counts) == 8) > 0.3


def test_a_typical_working_pose_has_eight_distinct_solutions() -> None:
    q = np.array([0.3, -1.2, 1.4, -1.8, -1.5, 0.2])
    solutions = joints_from_T_base_flange(T_base_flange_from_joints(q, UR10), UR10)
    assert solutions.shape == (8, 6)
    gaps = [angular_distance(a, b) for i, a in enumerate(solutions) for b in solutions[i + 1 :]]
    assert min(gaps) > 0.1


def test_elbow_singularity_keeps_the_stretched_arm() -> None:
    rng = np.random.default_rng(3)
    for q in rng.uniform(-math.pi, math.pi, (20, 6)):
        q[2] = 0.0
        T = T_base_flange_from_joints(q, UR10)
        solutions = joints_from_T_base_flange(T, UR10)
        assert angular_distance(solutions, q).min() < SINGULAR_TOL
        assert_allclose(
            T_base_flange_from_joints(solutions, UR10),
            np.broadcast_to(T, (len(solutions), 4, 4)),
            atol=TOL,
        )


def test_wrist_singularity() -> None:
    # At zero joints sin θ₅ = 0: wrist 3 turns about an axis parallel to joints 2-4.
    T = T_base_flange_from_joints(np.zeros(6), UR10)
    regular = joints_from_T_base_flange(T, UR10)
    assert len(regular) > 0  # the other shoulder branch is not singular
    assert np.all(np.abs(np.sin(regular[:, 4])) > 1e-3)
    assert angular_distance(regular, np.zeros(6)).min() > 1.0

    at_zero = joints_from_T_base_flange(T, UR10, q6_singular=0.0)
    assert angular_distance(at_zero, np.zeros(6)).min() < SINGULAR_TOL
    # Another wrist 3 is another arm shape reaching the same pose: wrist 3 swings wrist 1's
    # centre on a circle of radius d5, and from zero joints (arm stretched) only half of that
    # circle is within reach.
    for q6, reachable in ((0.7, True), (2.0, True), (-1.0, False)):
        fixed = joints_from_T_base_flange(T, UR10, q6_singular=q6)
        singular = np.abs(np.sin(fixed[:, 4])) < 1e-6
        assert singular.any() == reachable
        assert_allclose(fixed[singular, 5], q6)
        assert_allclose(
            T_base_flange_from_joints(fixed, UR10),
            np.broadcast_to(T, (len(fixed), 4, 4)),
            atol=TOL,
        )


def test_pose_reachable_only_at_the_wrist_singularity() -> None:
    # Upright with wrist 1 at -90°: the wrist centre sits on the shoulder boundary (r = d4, the
    # two shoulder branches are one), and with wrist 2 at 0 that one branch is singular.
    q = np.array([0.3, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.4])
    T = T_base_flange_from_joints(q, UR10)
    assert joints_from_T_base_flange(T, UR10).shape == (0, 6)
    fixed = joints_from_T_base_flange(T, UR10, q6_singular=0.4)
    assert angular_distance(fixed, q).min() < SINGULAR_TOL
    assert_allclose(
        T_base_flange_from_joints(fixed, UR10), np.broadcast_to(T, (len(fixed), 4, 4)), atol=TOL
    )


def test_unreachable_poses_give_no_solution() -> None:
    down = matrix_from_rotvec([math.pi, 0.0, 0.0])
    for dh in MODELS:
        reach = -(dh.a2 + dh.a3) + dh.d5 + dh.d6
        too_far = transform(down, np.array([2.0 * reach, 0.3, 0.2]))
        # Wrist centre on the base axis, and just inside the cylinder of radius d4 about it.
        on_axis = transform(down, np.array([0.0, 0.0, 0.3 + dh.d6]))
        inside = transform(down, np.array([0.5 * dh.d4, 0.0, 0.3]))
        for T in (too_far, on_axis, inside):
            solutions = joints_from_T_base_flange(T, dh)
            assert solutions.shape == (0, 6)
            assert nearest_solution(solutions, np.zeros(6)) is None


def test_tool_pointing_down_in_front_of_the_robot() -> None:
    # A polishing pose: 0.9 m in front, 0.2 m up, tool straight down.
    T = transform(matrix_from_rotvec([0.0, math.pi, 0.0]), np.array([-0.9, -0.2, 0.2]))
    solutions = joints_from_T_base_flange(T, UR10)
    assert len(solutions) == 8
    assert_allclose(
        T_base_flange_from_joints(solutions, UR10), np.broadcast_to(T, (8, 4, 4)), atol=TOL
    )


# -- nearest solution -----------------------------------------------------------------------


def test_nearest_solution_follows_the_previous_joints() -> None:
    rng = np.random.default_rng(8)
    for q in rng.uniform(-math.pi, math.pi, (50, 6)):
        solutions = joints_from_T_base_flange(T_base_flange_from_joints(q, UR10), UR10)
        q_prev = q + rng.normal(0.0, 0.01, 6)
        best = nearest_solution(solutions, q_prev)
        assert best is not None
        assert_allclose(best, q, atol=TOL)
        # Joints several turns away: the same configuration, expressed next to q_prev.
        turns = 2.0 * math.pi * rng.integers(-2, 3, 6)
        shifted = nearest_solution(solutions, q_prev + turns)
        assert shifted is not None
        assert_allclose(shifted, q + turns, atol=TOL)
        assert np.all(np.abs(shifted - (q_prev + turns)) <= math.pi)


def test_nearest_solution_picks_by_joint_distance() -> None:
    solutions = np.array([[0.0] * 6, [1.0] * 6, [-3.0, 0, 0, 0, 0, 0]])
    q = nearest_solution(solutions, [3.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert q is not None
    # -3.0 is 0.18 rad from 3.1 the short way round.
    assert_allclose(q, [-3.0 + 2.0 * math.pi, 0, 0, 0, 0, 0])


# -- TCP offset -----------------------------------------------------------------------------


def test_flange_from_tcp() -> None:
    rng = np.random.default_rng(21)
    tcp = np.array([0.01, -0.02, 0.18, 0.1, -0.2, 0.3])  # m, rad
    T_flange_tcp = transform(matrix_from_rotvec(tcp[3:]), tcp[:3])
    q = rng.uniform(-math.pi, math.pi, (10, 6))
    T_base_flange = T_base_flange_from_joints(q, UR10E)
    T_base_tcp = T_base_flange @ T_flange_tcp
    assert_allclose(
        T_base_flange_from_T_base_tcp(T_base_tcp, T_flange_tcp), T_base_flange, atol=1e-14
    )
    pose_base_tcp = np.concatenate(
        [T_base_tcp[:, :3, 3], rotvec_from_matrix(T_base_tcp[:, :3, :3])], axis=-1
    )
    assert_allclose(T_base_flange_from_pose_base_tcp(pose_base_tcp, tcp), T_base_flange, atol=1e-12)
    # TCP pose to joints, end to end.
    solutions = joints_from_T_base_flange(
        T_base_flange_from_pose_base_tcp(pose_base_tcp[0], tcp), UR10E
    )
    assert angular_distance(solutions, q[0]).min() < 1e-8


# -- wrapping and input checks --------------------------------------------------------------


def test_wrap_angle() -> None:
    x = np.array([math.pi, -math.pi, 3.0 * math.pi, -3.0 * math.pi, 0.0, -1e-300, 1e-300, 7.0])
    w = wrap_angle(x)
    assert_allclose(w[:4], math.pi, atol=1e-15)
    assert w[4] == 0.0 and w[5] == -1e-300 and w[6] == 1e-300
    assert_allclose(w[7], 7.0 - 2.0 * math.pi)
    many = wrap_angle(np.random.default_rng(0).uniform(-50.0, 50.0, 10_000))
    assert np.all(many > -math.pi)
    assert np.all(many <= math.pi)


@pytest.mark.parametrize(
    ("T", "match"),
    [
        (np.eye(4)[:3], r"T_base_flange must have shape \(\.\.\., 4, 4\), got shape \(3, 4\)"),
        (np.eye(3), r"T_base_flange must have shape \(\.\.\., 4, 4\), got shape \(3, 3\)"),
        (np.stack([np.eye(4)] * 2), r"T_base_flange must have shape \(4, 4\), got \w+ \(2, 4, 4\)"),
        (np.where(np.eye(4) == 1.0, np.nan, 0.0), "T_base_flange must be finite, got nan"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "T_base_flange: rotation matrix must be orthonormal"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), "T_base_flange: rotation matrix must have det"),
        (np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]), r"T_base_flange must have the last row"),
        ([["a"] * 4] * 4, "T_base_flange must be numbers"),
    ],
)
def test_malformed_transform_is_refused(T: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        joints_from_T_base_flange(T, UR10)  # type: ignore[arg-type]


def test_malformed_arguments_are_named() -> None:
    with pytest.raises(
        ValueError, match=r"q must have shape \(\.\.\., 6\) \(rad\), got shape \(5,\)"
    ):
        T_base_flange_from_joints(np.zeros(5), UR10)
    with pytest.raises(ValueError, match="q must be finite, got nan at index"):
        joint_frames([0.0, 0.0, math.nan, 0.0, 0.0, 0.0], UR10)
    with pytest.raises(ValueError, match="dh must be URParameters"):
        joint_frames(np.zeros(6), "ur10")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="q6_singular must be finite"):
        joints_from_T_base_flange(np.eye(4), UR10, q6_singular=math.inf)
    with pytest.raises(ValueError, match=r"solutions must have shape \(k, 6\)"):
        nearest_solution(np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError, match="solutions must be finite"):
        nearest_solution(np.full((1, 6), math.nan), np.zeros(6))
    with pytest.raises(ValueError, match=r"q_prev must have shape \(6,\)"):
        nearest_solution(np.zeros((1, 6)), np.zeros((1, 6)))
    with pytest.raises(ValueError, match="q_prev must be finite"):
        nearest_solution(np.zeros((1, 6)), [0.0, 0.0, 0.0, 0.0, 0.0, math.inf])
    with pytest.raises(ValueError, match="T_flange_tcp must be finite"):
        T_base_flange_from_T_base_tcp(np.eye(4), np.full((4, 4), math.nan))
    with pytest.raises(ValueError, match="T_base_tcp must have shape"):
        T_base_flange_from_T_base_tcp(np.eye(3), np.eye(4))
    with pytest.raises(ValueError, match="pose_flange_tcp"):
        T_base_flange_from_pose_base_tcp(np.zeros(6), np.zeros(5))
    with pytest.raises(ValueError, match="pose_base_tcp"):
        T_base_flange_from_pose_base_tcp([0.0, math.nan, 0.0, 0.0, 0.0, 0.0], np.zeros(6))
