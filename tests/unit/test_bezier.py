"""Rational Bézier: basis, evaluation, derivatives, interpolation and fitting."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from core import bezier as bz
from tests.conftest import load_table

SETTINGS = settings(max_examples=80, deadline=None, derandomize=True, database=None)


def random_curve(rng: np.random.Generator, degree: int, rational: bool) -> bz.RationalBezier:
    p = rng.normal(size=(degree + 1, 3))
    w = rng.uniform(0.3, 3.0, degree + 1) if rational else np.ones(degree + 1)
    return bz.RationalBezier(p, w)


@SETTINGS
@given(degree=st.integers(0, 20), u=arrays(np.float64, 7, elements=st.floats(0, 1)))
def test_bernstein_partition_of_unity_and_nonnegative(degree: int, u: np.ndarray) -> None:
    z = bz.bernstein_matrix(degree, u)
    assert z.shape == (7, degree + 1)
    np.testing.assert_allclose(z.sum(axis=1), 1.0, rtol=0, atol=1e-13)
    assert (z >= 0).all()


def test_bernstein_matches_definition() -> None:
    u = np.linspace(0, 1, 11)
    n = 6
    ref = np.array([[comb(n, i) * (1 - x) ** (n - i) * x**i for i in range(n + 1)] for x in u])
    np.testing.assert_allclose(bz.bernstein_matrix(n, u), ref, rtol=1e-14, atol=1e-16)


def test_curve_hits_end_control_points() -> None:
    c = random_curve(np.random.default_rng(1), 7, rational=True)
    np.testing.assert_allclose(c.evaluate([0.0, 1.0]), c.control_points[[0, -1]], atol=1e-14)


@pytest.mark.parametrize("rational", [False, True])
@pytest.mark.parametrize("degree", [1, 2, 5, 9])
def test_derivatives_against_finite_differences(degree: int, rational: bool) -> None:
    c = random_curve(np.random.default_rng(degree), degree, rational)
    u = np.linspace(0.05, 0.95, 13)
    h = 1e-5
    d0, d1, d2, d3 = c.derivatives(u, 3)
    np.testing.assert_allclose(d0, c.evaluate(u), atol=1e-14)
    fd1 = (c.evaluate(u + h) - c.evaluate(u - h)) / (2 * h)
    fd2 = (c.evaluate(u + h) - 2 * c.evaluate(u) + c.evaluate(u - h)) / h**2
    fd3 = (c.derivative(u + h, 2) - c.derivative(u - h, 2)) / (2 * h)
    scale = 1 + np.abs(d1).max()
    np.testing.assert_allclose(d1, fd1, atol=1e-7 * scale)
    np.testing.assert_allclose(d2, fd2, atol=2e-3 * (1 + np.abs(d2).max()))
    np.testing.assert_allclose(d3, fd3, atol=1e-5 * (1 + np.abs(d3).max()))


def test_rational_curve_equals_projective_evaluation() -> None:
    """A rational Bézier is the perspective image of a polynomial one in 4-D."""
    rng = np.random.default_rng(7)
    p = rng.normal(size=(6, 3))
    w = np.array([1.0, 0.4, 2.5, 0.7, 3.0, 1.3])
    c = bz.RationalBezier(p, w)
    u = np.linspace(0, 1, 101)
    # Independent route: de Casteljau on homogeneous points, then divide by the last coordinate.
    hom = np.hstack([p * w[:, None], w[:, None]])
    out = []
    for x in u:
        pts = hom.copy()
        for r in range(1, pts.shape[0]):
            pts = (1 - x) * pts[:-1] + x * pts[1:]
            del r
        out.append(pts[0, :3] / pts[0, 3])
    np.testing.assert_allclose(c.evaluate(u), np.array(out), atol=1e-13)
    # And it differs from the unweighted curve: the weights do something.
    assert np.abs(bz.RationalBezier.polynomial(p).evaluate(u) - c.evaluate(u)).max() > 1e-2


def test_rational_circle_is_exact() -> None:
    """The quarter circle as a quadratic rational Bézier with middle weight √2/2."""
    c = bz.RationalBezier(np.array([[1.0, 0], [1, 1], [0, 1]]), np.array([1, np.sqrt(0.5), 1]))
    r = np.linalg.norm(c.evaluate(np.linspace(0, 1, 57)), axis=1)
    np.testing.assert_allclose(r, 1.0, atol=1e-15)


@pytest.mark.parametrize("table", ["paper-table1", "paper-table2", "paper-table3"])
@pytest.mark.parametrize("parametrization", ["chord", "centripetal"])
def test_interpolation_passes_through_paper_points(table: str, parametrization: str) -> None:
    d = load_table(table)[:, :3] / 1000.0
    fit = bz.interpolate(d, parametrization=parametrization)  # type: ignore[arg-type]
    assert fit.curve.degree == d.shape[0] - 1
    np.testing.assert_allclose(fit.curve.evaluate(fit.u_data), d, rtol=0, atol=1e-9)
    assert fit.max_deviation < 1e-9
    assert fit.u_data[0] == 0 and fit.u_data[-1] == 1 and np.all(np.diff(fit.u_data) > 0)


def test_chord_length_parameters_are_proportional_to_chords() -> None:
    d = np.array([[0.0, 0, 0], [1, 0, 0], [1, 3, 0], [1, 3, 4]])
    np.testing.assert_allclose(bz.chord_length_parameters(d), [0, 1 / 8, 4 / 8, 1])
    np.testing.assert_allclose(
        bz.chord_length_parameters(d, "centripetal"),
        np.array([0, 1, 1 + 3**0.5, 3 + 3**0.5]) / (3 + 3**0.5),
    )


def test_weighted_interpolation_passes_through_points() -> None:
    d = load_table("paper-table2")[:, :3] / 1000.0
    w = np.linspace(0.5, 2.0, d.shape[0])
    fit = bz.interpolate(d, weights=w)
    np.testing.assert_allclose(fit.curve.evaluate(fit.u_data), d, atol=1e-9)
    np.testing.assert_array_equal(fit.curve.weights, w)


def test_ill_conditioned_interpolation_is_refused_with_advice() -> None:
    t = np.linspace(0, 1, 30)
    d = np.c_[t, np.sin(3 * t), 0.1 * np.cos(5 * t)]
    with pytest.raises(ValueError, match=r"ill-conditioned.*condition number.*approximate"):
        bz.interpolate(d)
    # The same points approximated at a modest degree are fine (well under 0.1 mm on a 1 m path).
    fit = bz.approximate(d, 7)
    assert fit.max_deviation < 1e-4


def test_coincident_points_are_refused_by_index() -> None:
    d = np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 1, 0]])
    with pytest.raises(ValueError, match="points 1 and 2 coincide"):
        bz.interpolate(d)


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (np.zeros((1, 3)), "at least 2"),
        (np.zeros(3), "shape"),
        (np.array([[0.0, 0, 0], [np.nan, 1, 0]]), r"points\[1\] is not finite"),
        (np.array([[0.0, 0, 0], [np.inf, 1, 0]]), r"points\[1\] is not finite"),
    ],
)
def test_bad_points_are_refused(points: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        bz.interpolate(points)


def test_bad_weights_are_refused() -> None:
    with pytest.raises(ValueError, match="weights"):
        bz.RationalBezier(np.zeros((3, 2)), np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="weights"):
        bz.interpolate(np.eye(3), weights=[1.0, 0.0, 1.0])


def test_approximation_recovers_a_polynomial_curve_exactly() -> None:
    """Points sampled unevenly on a degree-5 Bézier: the degree-5 fit must find it again."""
    rng = np.random.default_rng(3)
    i = np.arange(6)
    truth = bz.RationalBezier.polynomial(np.c_[i / 5, 0.1 * np.sin(i), 0.05 * np.cos(2 * i)])
    u = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 60)]))
    d = truth.evaluate(u)
    fit = bz.approximate(d, 5)
    assert fit.max_deviation < 1e-8
    np.testing.assert_allclose(fit.curve.control_points, truth.control_points, atol=1e-5)
    # Fixed chord-length parameters alone leave a visible error: the foot-point search matters.
    u0 = bz.chord_length_parameters(d)
    p0 = np.linalg.lstsq(bz.bernstein_matrix(5, u0), d, rcond=None)[0]
    assert np.linalg.norm(bz.bernstein_matrix(5, u0) @ p0 - d, axis=1).max() > 1e-5


def test_approximation_reports_its_deviation_honestly() -> None:
    """A cubic cannot follow a full sine wave: the reported deviation is the real distance."""
    t = np.linspace(0, 1, 200)
    d = np.c_[t, 0.2 * np.sin(2 * np.pi * t), np.zeros_like(t)]
    fit = bz.approximate(d, 3)
    dense = fit.curve.evaluate(np.linspace(0, 1, 20001))
    true_dist = np.min(np.linalg.norm(d[:, None, :] - dense[None, :, :], axis=2), axis=1)
    np.testing.assert_allclose(fit.deviation, true_dist, atol=2e-5)
    assert fit.max_deviation > 1e-3
    # Ends are clamped to the data.
    np.testing.assert_allclose(fit.curve.evaluate([0.0, 1.0]), d[[0, -1]], atol=1e-15)


def test_approximation_beats_fixed_chord_parameters() -> None:
    t = np.linspace(0, 1, 200)
    d = np.c_[t, 0.2 * np.sin(6 * t), 0.05 * np.cos(9 * t)]
    fit = bz.approximate(d, 10)
    u = bz.chord_length_parameters(d)
    z = bz.bernstein_matrix(10, u)
    p = np.linalg.lstsq(z, d, rcond=None)[0]
    chord_err = np.linalg.norm(z @ p - d, axis=1).max()
    assert fit.max_deviation < chord_err / 10


def test_approximation_degree_is_checked() -> None:
    with pytest.raises(ValueError, match="degree must be between 1 and 3"):
        bz.approximate(np.eye(4, 3), 4)


def test_composite_is_c2_through_every_point() -> None:
    d = load_table("paper-table1")[:, :3] / 1000.0
    fit = bz.composite(d)
    c = fit.curve
    np.testing.assert_allclose(c.evaluate(fit.u_data), d, atol=1e-12)
    eps = 1e-9
    for uj in fit.u_data[1:-1]:
        for k in (1, 2):
            left = c.derivative([uj - eps], k)
            right = c.derivative([uj + eps], k)
            np.testing.assert_allclose(left, right, atol=1e-5 * (1 + np.abs(left).max()))


def test_composite_bezier_segments_reproduce_the_curve() -> None:
    d = load_table("paper-table3")[:, :3] / 1000.0
    fit = bz.composite(d)
    assert isinstance(fit.curve, bz.CompositeBezier)
    segs = fit.curve.bezier_segments()
    assert segs.shape == (d.shape[0] - 1, 4, 3)
    for j, seg in enumerate(segs):
        t = np.linspace(0, 1, 9)
        u = fit.u_data[j] + t * (fit.u_data[j + 1] - fit.u_data[j])
        np.testing.assert_allclose(
            bz.RationalBezier.polynomial(seg).evaluate(t), fit.curve.evaluate(u), atol=1e-12
        )


@pytest.mark.parametrize("degree", [1, 4, 8, 12, 13, 20])
@pytest.mark.parametrize("rational", [False, True])
def test_power_basis_and_bernstein_evaluation_agree(degree: int, rational: bool) -> None:
    """Horner in the power basis (degree ≤ 12) against the Bernstein matrix, with derivatives."""
    c = random_curve(np.random.default_rng(100 + degree), degree, rational)
    u = np.linspace(0, 1, 301)
    hom = c.homogeneous_control_points()
    h = bz.bernstein_matrix(degree, u) @ hom
    np.testing.assert_allclose(c.evaluate(u), h[:, :-1] / h[:, -1:], rtol=0, atol=1e-11)
    dh = bz.bernstein_matrix(degree - 1, u) @ (degree * np.diff(hom, axis=0))
    d1 = (dh[:, :-1] - dh[:, -1:] * (h[:, :-1] / h[:, -1:])) / h[:, -1:]
    np.testing.assert_allclose(c.derivative(u, 1), d1, rtol=0, atol=1e-9 * (1 + np.abs(d1).max()))
