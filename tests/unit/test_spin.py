"""The spin rule (core.spin): tool x along the travel, the axis kept, the order decides."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core import spin

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None)


def _frames(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points on a bumpy sheet and frames whose tool axes point roughly down, random spins."""
    p = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), np.zeros(n)])
    p[:, 2] = 0.02 * np.sin(8 * p[:, 0]) * np.cos(5 * p[:, 1])
    tilt = Rotation.from_rotvec(rng.normal(scale=0.3, size=(n, 3)))
    down = Rotation.from_rotvec([np.pi, 0.0, 0.0])
    twist = Rotation.from_rotvec(np.column_stack([np.zeros((n, 2)), rng.uniform(-3, 3, n)]))
    return p, (tilt * down * twist).as_matrix()


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12))
def test_tool_x_follows_the_travel_and_the_axis_is_kept(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    p, R = _frames(rng, n)
    out = spin.respin_along_path(p, R)
    # Orthonormal and right-handed.
    np.testing.assert_allclose(
        out @ out.transpose(0, 2, 1), np.broadcast_to(np.eye(3), out.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)
    # The tool axis is the taught one.
    np.testing.assert_allclose(out[:, :, 2], R[:, :, 2], atol=1e-12)
    # Tool x is the travel (arriving; leaving at the first point) in the tangent plane.
    travel = np.vstack([p[1] - p[0], np.diff(p, axis=0)])
    z = out[:, :, 2]
    tangent = travel - np.sum(travel * z, axis=1)[:, None] * z
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    np.testing.assert_allclose(out[:, :, 0], tangent, atol=1e-9)


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 12))
def test_a_reorder_gives_the_frames_clicking_in_that_order_gives(seed: int, n: int) -> None:
    """The spin depends on the order of the points, not on the order they were taught in."""
    rng = np.random.default_rng(seed)
    p, R = _frames(rng, n)
    taught = spin.respin_along_path(p, R)  # as clicked in the first order
    order = rng.permutation(n)
    reordered = spin.respin_along_path(p[order], taught[order])
    fresh = spin.respin_along_path(p[order], R[order])  # as clicked in the new order
    np.testing.assert_allclose(reordered, fresh, atol=1e-9)
    # And twice is once.
    np.testing.assert_allclose(spin.respin_along_path(p[order], reordered), reordered, atol=1e-12)


def test_only_the_chosen_points_turn() -> None:
    rng = np.random.default_rng(7)
    p, R = _frames(rng, 5)
    which = np.array([True, False, True, False, False])
    out = spin.respin_along_path(p, R, which)
    np.testing.assert_array_equal(out[~which], R[~which])
    assert not np.allclose(out[which], R[which])


def test_without_a_usable_travel_base_x_then_base_y() -> None:
    down = np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(spin.matrix_from_axis_and_travel(down, None)[:, 0], [1, 0, 0])
    # Travel along the axis says nothing about the spin.
    np.testing.assert_allclose(spin.matrix_from_axis_and_travel(down, [0, 0, 2.0])[:, 0], [1, 0, 0])
    np.testing.assert_allclose(spin.matrix_from_axis_and_travel([1.0, 0, 0], None)[:, 0], [0, 1, 0])
    # A single point has no travel.
    R = spin.respin_along_path([[0.0, 0, 0]], [Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()])
    np.testing.assert_allclose(R[0][:, 0], [1, 0, 0], atol=1e-12)
