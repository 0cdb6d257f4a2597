"""Arc length: the paper's Simpson per span, adaptive Simpson, and the dense table."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.integrate import quad

from core import arclength as al
from core import bezier as bz
from tests.conftest import PAPER_TABLES, load_table


def reference_span_lengths(curve: bz.Curve, knots: np.ndarray) -> np.ndarray:
    """Independent dense quadrature (QUADPACK) of |B'(u)| per span."""
    return np.array(
        [
            quad(lambda x: float(curve.speed([x])[0]), a, b, epsabs=0, epsrel=1e-13, limit=500)[0]
            for a, b in itertools.pairwise(knots)
        ]
    )


@pytest.mark.parametrize("table", PAPER_TABLES)
@pytest.mark.parametrize("method", ["interpolate", "composite"])
def test_adaptive_arc_length_meets_its_tolerance(table: str, method: str) -> None:
    d = load_table(table)[:, :3] / 1000.0
    fit = bz.interpolate(d) if method == "interpolate" else bz.composite(d)
    tab = al.adaptive_arc_length(fit.curve, fit.u_data, rel_tol=1e-10)
    ref = reference_span_lengths(fit.curve, fit.u_data)
    assert abs(tab.length_m - ref.sum()) / ref.sum() < 1e-8
    np.testing.assert_allclose(tab.span_lengths, ref, rtol=1e-8)


def test_paper_simpson_is_coarse_but_close() -> None:
    d = load_table("paper-table2")[:, :3] / 1000.0
    fit = bz.interpolate(d)
    ref = reference_span_lengths(fit.curve, fit.u_data)
    paper = al.simpson_span_lengths(fit.curve, fit.u_data)
    rel = np.abs(paper - ref) / ref
    # Five samples a span: good to a few percent, not to the 1e-8 the adaptive rule reaches.
    assert rel.max() < 0.05
    assert rel.max() > 1e-6


def test_simpson_is_exact_for_a_straight_line() -> None:
    line = bz.RationalBezier.polynomial(np.array([[0.0, 0, 0], [1.0, 2.0, 2.0]]))
    np.testing.assert_allclose(al.simpson_span_lengths(line, [0, 0.5, 1]), [1.5, 1.5])
    tab = al.adaptive_arc_length(line)
    assert tab.length_m == pytest.approx(3.0, rel=1e-14)


def test_quarter_circle_length() -> None:
    c = bz.RationalBezier(np.array([[1.0, 0], [1, 1], [0, 1]]), np.array([1, np.sqrt(0.5), 1]))
    tab = al.adaptive_arc_length(c, rel_tol=1e-12)
    assert tab.length_m == pytest.approx(np.pi / 2, rel=1e-11)


def test_normalized_parameters_follow_eq6() -> None:
    s, total = al.normalized_arc_parameters([1.0, 3.0, 4.0])
    assert total == 8.0
    np.testing.assert_allclose(s, [0, 1 / 8, 4 / 8, 1])


def test_table_inverts_consistently() -> None:
    d = load_table("paper-table1")[:, :3] / 1000.0
    fit = bz.interpolate(d)
    tab = al.adaptive_arc_length(fit.curve, fit.u_data)
    u = np.linspace(0, 1, 777)
    s = tab.s_from_u(u)
    assert np.all(np.diff(s) > 0)
    np.testing.assert_allclose(tab.u_from_s(s), u, atol=1e-6)
    # s(u) against quadrature from 0 at a few points.
    for x in (0.13, 0.5, 0.91):
        ref = quad(lambda v: float(fit.curve.speed([v])[0]), 0, x, epsrel=1e-13, limit=500)[0]
        assert float(tab.s_from_u([x])[0]) == pytest.approx(ref, rel=1e-8)


def test_bad_knots_are_refused() -> None:
    line = bz.RationalBezier.polynomial(np.eye(2))
    with pytest.raises(ValueError, match="strictly increasing"):
        al.adaptive_arc_length(line, [0.0, 0.5, 0.5, 1.0])
    with pytest.raises(ValueError, match="rel_tol"):
        al.adaptive_arc_length(line, rel_tol=0.0)
