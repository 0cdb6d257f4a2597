"""Timing law ``u(s)``: which curve parameter a given arc length reaches (paper eq. 11).

Two laws, selectable:

``accurate`` (default)
    The dense adaptive-Simpson table of :class:`core.arclength.ArcLengthTable`, inverted by
    cubic Hermite interpolation with the exact slopes ``du/ds = 1/|B'(u)|``. The speed along
    the path then follows the profile to well under 0.1 %.
``quintic``
    The paper's method: a least-squares quintic ``u = Σ a_k σ^k`` in the normalised arc length
    ``σ = s / L`` through the data points' samples ``(σ_i, u_i)``, here with both ends held
    (``u(0) = 0``, ``u(L) = 1``) so the trajectory starts and stops on the taught points. Its
    error shows up directly as a speed error along the path (``benchmarks/bench_plan.py``);
    it can even turn back (``du/dσ < 0``) on a long or wiggly path, which
    :attr:`QuinticTiming.is_monotone` reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from core.arclength import ArcLengthTable

FloatArray = npt.NDArray[np.float64]

TimingMethod = Literal["accurate", "quintic"]

QUINTIC_DEGREE = 5


class TimingLaw(Protocol):
    """Maps arc length in metres (shape (m,)) to the curve parameter ``u`` (shape (m,))."""

    def u_from_s(self, s_m: npt.ArrayLike) -> FloatArray: ...


@dataclass(frozen=True)
class QuinticTiming:
    """The paper's quintic fit ``u(σ) = Σ_{k=0..5} a_k σ^k``, ``σ = s / L``.

    Attributes
    ----------
    coefficients : array, shape (deg+1,)
        ``a_0 … a_deg``, lowest power first; ``deg = min(5, n_samples - 1)``.
    length_m : float
        ``L``.
    """

    coefficients: FloatArray
    length_m: float

    @classmethod
    def fit(cls, s_m: npt.ArrayLike, u: npt.ArrayLike, length_m: float) -> QuinticTiming:
        """Least-squares fit through samples ``(s_i, u_i)``, each shape (n,), ends held.

        The paper fits all six coefficients freely; that leaves ``u(0) ≠ 0`` and
        ``u(L) ≠ 1``, so the trajectory would start a step away from the first taught point
        and stop short of the last. Here the fit keeps the paper's quintic but holds both
        ends: ``u = σ + σ(1-σ) Σ_{k<deg-1} b_k σ^k``, the ``b_k`` by least squares.
        """
        ss = np.asarray(s_m, dtype=np.float64) / length_m
        uu = np.asarray(u, dtype=np.float64)
        if ss.shape != uu.shape or ss.ndim != 1 or ss.shape[0] < 2:
            raise ValueError(f"need matching sample arrays of shape (n,), n ≥ 2, got {ss.shape}")
        deg = min(QUINTIC_DEGREE, ss.shape[0] - 1)
        poly = np.polynomial.polynomial
        coef = np.zeros(deg + 1)
        coef[1] = 1.0
        if deg >= 2:
            bump = ss * (1.0 - ss)
            basis = bump[:, None] * ss[:, None] ** np.arange(deg - 1)[None, :]
            b = np.linalg.lstsq(basis, uu - ss, rcond=None)[0]
            # σ(1-σ) Σ b_k σ^k in the power basis: Σ b_k (σ^{k+1} - σ^{k+2}).
            coef = poly.polyadd(coef, poly.polymul([0.0, 1.0, -1.0], b))
        return cls(np.asarray(coef, dtype=np.float64), float(length_m))

    def u_from_s(self, s_m: npt.ArrayLike) -> FloatArray:
        sigma = np.clip(np.asarray(s_m, dtype=np.float64) / self.length_m, 0.0, 1.0)
        u = np.polynomial.polynomial.polyval(sigma, self.coefficients)
        return np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)

    def du_ds(self, s_m: npt.ArrayLike) -> FloatArray:
        """``du/ds`` in 1/m at arc lengths ``s_m`` (shape (m,))."""
        sigma = np.clip(np.asarray(s_m, dtype=np.float64) / self.length_m, 0.0, 1.0)
        d = np.polynomial.polynomial.polyder(self.coefficients)
        return np.asarray(np.polynomial.polynomial.polyval(sigma, d) / self.length_m)

    @property
    def min_du_ds(self) -> float:
        """Smallest ``du/ds`` (1/m) on the path, on a fine grid; ≤ 0 means the law turns back."""
        return float(np.min(self.du_ds(np.linspace(0.0, self.length_m, 2001))))

    @property
    def is_monotone(self) -> bool:
        """Whether ``du/ds > 0`` along the whole path (checked on a fine grid)."""
        return self.min_du_ds > 0


def build_timing(
    table: ArcLengthTable, u_data: npt.ArrayLike, method: TimingMethod = "accurate"
) -> TimingLaw:
    """The timing law of the given method for a curve.

    Parameters
    ----------
    table : ArcLengthTable
        Adaptive arc-length table of the curve (its nodes include the data parameters).
    u_data : array-like, shape (n,)
        Data parameters: the samples the quintic is fitted to.
    method : {"accurate", "quintic"}
    """
    if method == "accurate":
        return table
    if method == "quintic":
        u = np.asarray(u_data, dtype=np.float64)
        return QuinticTiming.fit(table.s_from_u(u), u, table.length_m)
    raise ValueError(f"timing must be 'accurate' or 'quintic', got {method!r}")
