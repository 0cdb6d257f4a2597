"""The unchecked single-rotation kernels of core.poses against the checked functions.

The kernels follow the checked functions step for step on plain floats; these tests hold them
to that on seeded random inputs, with the edge cases the checked functions treat apart drawn
on purpose: angles below the Taylor threshold, at and around π, beyond π up to 2π and past it,
the identity, ``-1``, and quaternions far from unit norm.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from core.poses import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rotvec_from_quat,
    unchecked_canonical_rotvec,
    unchecked_quat_from_rotvec,
    unchecked_quat_multiply,
    unchecked_rotvec_from_quat,
)

EPS = np.finfo(np.float64).eps


def _rotvecs(seed: int, n: int = 3000) -> np.ndarray:
    """Random axes times angles from several ranges, each where a branch changes."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            rng.uniform(0.0, 2e-3, n // 6),  # Taylor branch of sin(x)/x and below/above it
            10.0 ** rng.uniform(-12, -3, n // 6),
            rng.uniform(0.0, 2.0 * math.pi, n // 6),
            math.pi + rng.uniform(-1e-6, 1e-6, n // 6),  # where the canonical form jumps
            rng.uniform(2.0 * math.pi, 20.0, n // 6),
        ]
    )
    angles = np.concatenate([angles, 2.0 * math.pi + rng.uniform(-1e-4, 1e-4, n - angles.size)])
    return axes * angles[:, np.newaxis]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quat_from_rotvec_matches_the_checked_function(seed: int) -> None:
    r = _rotvecs(seed)
    fast = np.array([unchecked_quat_from_rotvec(*row) for row in r.tolist()])
    assert_allclose(fast, quat_from_rotvec(r), rtol=0.0, atol=8 * EPS)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("canonical", [True, False])
def test_rotvec_from_quat_matches_the_checked_function(seed: int, canonical: bool) -> None:
    rng = np.random.default_rng(seed)
    q = quat_from_rotvec(_rotvecs(seed))
    # Not unit: both normalise first, over a wide range of norms.
    q *= 10.0 ** rng.uniform(-100, 100, (q.shape[0], 1))
    fast = np.array(
        [unchecked_rotvec_from_quat(w, x, y, z, canonical) for w, x, y, z in q.tolist()]
    )
    assert_allclose(fast, rotvec_from_quat(q, canonical=canonical), rtol=0.0, atol=64 * EPS)


@pytest.mark.parametrize(
    "q",
    [
        (1.0, 0.0, 0.0, 0.0),
        (-1.0, 0.0, 0.0, 0.0),
        (0.0, 1.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, -1.0),
        (-1.0, 1e-310, 0.0, 0.0),  # within a subnormal of -1
        (-1.0, 0.0, -3e-320, 0.0),
        (1e-200, 1e-200, 0.0, 0.0),  # norms at the ends of the float range
        (3e200, 0.0, -4e200, 0.0),
    ],
)
@pytest.mark.parametrize("canonical", [True, False])
def test_rotvec_from_quat_edge_cases_match(
    q: tuple[float, float, float, float], canonical: bool
) -> None:
    fast = unchecked_rotvec_from_quat(*q, canonical=canonical)
    assert_allclose(fast, rotvec_from_quat(np.array(q), canonical=canonical), rtol=0, atol=EPS)


@pytest.mark.parametrize("seed", [0, 1])
def test_canonical_rotvec_is_the_checked_round_trip(seed: int) -> None:
    r = _rotvecs(seed)
    fast = np.array([unchecked_canonical_rotvec(*row) for row in r.tolist()])
    assert_allclose(fast, rotvec_from_quat(quat_from_rotvec(r)), rtol=0.0, atol=64 * EPS)
    # Canonical: no angle above π (up to rounding).
    assert np.linalg.norm(fast, axis=1).max() <= math.pi + 8 * EPS


def test_quat_multiply_is_the_checked_product_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2000, 4))
    b = rng.normal(size=(2000, 4))
    fast = np.array(
        [unchecked_quat_multiply(tuple(x), tuple(y)) for x, y in zip(a, b, strict=True)]
    )
    # The same products and sums in the same order: equal, not just close.
    assert np.array_equal(fast, quat_multiply(a, b))
    conj = np.array([unchecked_quat_multiply(tuple(x), (1.0, 0.0, 0.0, 0.0)) for x in a])
    assert np.array_equal(conj, quat_multiply(a, [1.0, 0.0, 0.0, 0.0]))
    assert np.array_equal(quat_conjugate(a)[:, 1:], -a[:, 1:])


def test_the_relative_rotation_of_two_poses_matches() -> None:
    """What the simulated arm computes each tick for its angular speed."""
    rng = np.random.default_rng(4)
    r0 = _rotvecs(5, 600)
    r1 = r0 + rng.normal(0.0, 1e-3, r0.shape)
    checked = rotvec_from_quat(
        quat_multiply(quat_from_rotvec(r1), quat_conjugate(quat_from_rotvec(r0)))
    )
    fast = []
    for a, b in zip(r0.tolist(), r1.tolist(), strict=True):
        w, x, y, z = unchecked_quat_from_rotvec(*a)
        fast.append(
            unchecked_rotvec_from_quat(
                *unchecked_quat_multiply(unchecked_quat_from_rotvec(*b), (w, -x, -y, -z))
            )
        )
    assert_allclose(np.array(fast), checked, rtol=0.0, atol=64 * EPS)
