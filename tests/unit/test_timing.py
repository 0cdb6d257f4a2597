"""Timing laws u(s): the accurate table and the paper's quintic fit."""

from __future__ import annotations

import numpy as np
import pytest

from core import arclength as al
from core import bezier as bz
from core import timing as tm
from tests.conftest import load_table


def curve_and_table(name: str) -> tuple[bz.BezierFit, al.ArcLengthTable]:
    d = load_table(name)[:, :3] / 1000.0
    fit = bz.interpolate(d)
    return fit, al.adaptive_arc_length(fit.curve, fit.u_data)


def speed_ratio(fit: bz.BezierFit, law: tm.TimingLaw, length: float) -> np.ndarray:
    """|dB/ds| = |B'(u)| du/ds along the path: 1 for an exact arc-length parametrisation.

    Computed from the analytic |B'| and a central difference of u(s), not from chords between
    positions: the paper's Table 1 curve has a 3.6 mm-radius turn where chords run short.
    """
    s = np.linspace(0.02 * length, 0.98 * length, 4001)
    h = 1e-6 * length
    dudS = (law.u_from_s(s + h) - law.u_from_s(s - h)) / (2 * h)
    return fit.curve.speed(law.u_from_s(s)) * dudS


@pytest.mark.parametrize("table", ["paper-table1", "paper-table2", "paper-table3"])
def test_accurate_law_is_an_arc_length_parametrisation(table: str) -> None:
    fit, tab = curve_and_table(table)
    law = tm.build_timing(tab, fit.u_data, "accurate")
    ratio = speed_ratio(fit, law, tab.length_m)
    # 0.1 %: five times inside the 0.5 % cruise-speed bound, on every paper table.
    assert np.abs(ratio - 1).max() < 1e-3


def test_quintic_law_is_measurably_worse() -> None:
    fit, tab = curve_and_table("paper-table1")
    quintic = tm.build_timing(tab, fit.u_data, "quintic")
    assert isinstance(quintic, tm.QuinticTiming)
    assert quintic.coefficients.shape == (6,)
    err_q = np.abs(speed_ratio(fit, quintic, tab.length_m) - 1).max()
    err_a = np.abs(speed_ratio(fit, tab, tab.length_m) - 1).max()
    assert err_q > 100 * err_a
    # It still passes near the data samples it was fitted to.
    s_data = tab.s_from_u(fit.u_data)
    assert np.abs(quintic.u_from_s(s_data) - fit.u_data).max() < 0.05


def test_quintic_fit_is_exact_for_few_samples() -> None:
    s = np.array([0.0, 0.3, 0.7, 1.0])
    u = np.array([0.0, 0.2, 0.8, 1.0])
    law = tm.QuinticTiming.fit(s, u, 1.0)
    assert law.coefficients.shape == (4,)
    np.testing.assert_allclose(law.u_from_s(s), u, atol=1e-12)


def test_quintic_monotonicity_is_reported() -> None:
    good = tm.QuinticTiming(np.array([0.0, 1.0, 0, 0, 0, 0]), 1.0)
    bad = tm.QuinticTiming(np.array([0.0, 3.0, -6.0, 4.0, 0, 0]), 1.0)  # turns back mid-way
    assert good.is_monotone
    assert not bad.is_monotone


def test_unknown_method_is_refused() -> None:
    fit, tab = curve_and_table("paper-table2")
    with pytest.raises(ValueError, match="timing must be"):
        tm.build_timing(tab, fit.u_data, "cubic")  # type: ignore[arg-type]
