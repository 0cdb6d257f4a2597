"""Arc length of a Bézier curve by Simpson's rule (paper eqs. 5–6) and by adaptive Simpson.

The paper integrates ``|B'(u)|`` over each span ``[u_i, u_{i+1}]`` between data parameters with
one five-point Simpson rule, ``L_i ≈ e/3 (f0 + 4 f1 + 2 f2 + 4 f3 + f4)``, ``e = (b - a)/4``
(the printed ``e/12`` would be four times too small for that ``e``), and normalises
``s_{i+1} = s_i + L_i / L``.

Five samples per span is coarse. :func:`adaptive_arc_length` bisects until each interval's
Simpson estimate agrees with its two halves (Lyness' criterion ``|S2 - S1| ≤ 15 tol``), all
intervals of one level in a single vectorised evaluation. The accepted intervals give a dense
table of ``(u, s, ds/du)`` that the accurate timing law inverts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.bezier import Curve

FloatArray = npt.NDArray[np.float64]


#: ``|B'(u)|`` below this fraction of the length means the curve stops (a cusp): arc length
#: cannot be inverted there, and the tool would have to halt and turn back.
STOP_SPEED_RATIO = 1e-9


class CurveStopsError(ValueError):
    """The curve's speed ``|B'(u)|`` reaches zero at ``u``: it stops and (usually) turns back."""

    def __init__(self, u: float) -> None:
        super().__init__(f"the curve stops (zero speed) at u = {u:.4f}")
        self.u = u


def _simpson(fa: FloatArray, fm: FloatArray, fb: FloatArray, h: FloatArray) -> FloatArray:
    return np.asarray(h / 6.0 * (fa + 4.0 * fm + fb), dtype=np.float64)


def simpson_span_lengths(curve: Curve, u_knots: npt.ArrayLike) -> FloatArray:
    """Span lengths ``L_i`` by the paper's five-point Simpson rule.

    Parameters
    ----------
    curve : Curve
    u_knots : array-like, shape (n+1,)
        Increasing parameters of the data points.

    Returns
    -------
    L : array, shape (n,)
        Arc length of each span, in the curve's units.
    """
    k = np.asarray(u_knots, dtype=np.float64)
    a, b = k[:-1], k[1:]
    e = (b - a) / 4.0
    x = a[:, None] + e[:, None] * np.arange(5)[None, :]
    f = curve.speed(x.ravel()).reshape(x.shape)
    return np.asarray(e / 3.0 * (f @ np.array([1.0, 4.0, 2.0, 4.0, 1.0])), dtype=np.float64)


def normalized_arc_parameters(span_lengths: npt.ArrayLike) -> tuple[FloatArray, float]:
    """The paper's ``s_i`` (eq. 6): ``s_0 = 0``, ``s_{i+1} = s_i + L_i / L``; and ``L = Σ L_i``.

    Returns
    -------
    s : array, shape (n+1,)
        Normalised arc-length parameters, ``s_n = 1``.
    L : float
        Total length.
    """
    lengths = np.asarray(span_lengths, dtype=np.float64)
    total = float(lengths.sum())
    s = np.concatenate([[0.0], np.cumsum(lengths) / total])
    s[-1] = 1.0
    return s, total


@dataclass(frozen=True)
class ArcLengthTable:
    """Dense arc-length table of a curve, from adaptive Simpson.

    Attributes
    ----------
    u : array, shape (K,)
        Increasing parameters from 0 to 1: the accepted interval ends.
    s_m : array, shape (K,)
        Arc length from ``u = 0`` to ``u[k]``.
    speed : array, shape (K,)
        ``ds/du = |B'(u)|`` at ``u[k]``.
    span_lengths : array, shape (n,)
        ``L_i`` between the knots it was built with.
    """

    u: FloatArray
    s_m: FloatArray
    speed: FloatArray
    span_lengths: FloatArray

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def s_from_u(self, u: npt.ArrayLike) -> FloatArray:
        """Arc length at parameters ``u`` (shape (m,)) by cubic Hermite on the table."""
        uu = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        return _hermite(self.u, self.s_m, self.speed, uu)

    def u_from_s(self, s_m: npt.ArrayLike) -> FloatArray:
        """Parameters at arc lengths ``s_m`` (shape (m,)): the inverse, by cubic Hermite.

        Uses the exact slopes ``du/ds = 1/|B'|`` at the nodes, so the error is fourth order in
        the node spacing and the speed error third order.
        """
        ss = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m)
        u = _hermite(self.s_m, self.u, 1.0 / self.speed, ss)
        # Where |B'| is small the cubic's slopes are steep and it can overshoot its interval;
        # keeping it inside the bracket keeps u(s) monotone, so the tool never jumps back.
        i = np.clip(np.searchsorted(self.s_m, ss, side="right") - 1, 0, self.u.shape[0] - 2)
        return np.clip(u, self.u[i], self.u[i + 1])


def _hermite(x: FloatArray, y: FloatArray, dydx: FloatArray, xq: FloatArray) -> FloatArray:
    i = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, x.shape[0] - 2)
    h = x[i + 1] - x[i]
    t = (xq - x[i]) / h
    t2 = t * t
    t3 = t2 * t
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + t
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    return np.asarray(
        h00 * y[i] + h10 * h * dydx[i] + h01 * y[i + 1] + h11 * h * dydx[i + 1],
        dtype=np.float64,
    )


def adaptive_arc_length(
    curve: Curve,
    u_knots: npt.ArrayLike | None = None,
    rel_tol: float = 1e-10,
    max_interval: float = 1.0 / 64.0,
    max_depth: int = 40,
) -> ArcLengthTable:
    """Arc length by vectorised adaptive Simpson, and the dense table it leaves behind.

    Parameters
    ----------
    curve : Curve
    u_knots : array-like, shape (n+1,), optional
        Data parameters; each span ``[u_i, u_{i+1}]`` is integrated separately so that
        ``span_lengths`` are the paper's ``L_i``. Default ``[0, 1]``.
    rel_tol : float
        Target error of the total length relative to the length.
    max_interval : float
        Largest accepted interval in ``u``: keeps the table dense enough for interpolation even
        where the integrand is nearly linear.

    Returns
    -------
    ArcLengthTable
    """
    knots = np.asarray([0.0, 1.0] if u_knots is None else u_knots, dtype=np.float64)
    if knots.ndim != 1 or knots.shape[0] < 2 or not np.all(np.diff(knots) > 0):
        raise ValueError(f"u_knots must be strictly increasing, shape (n+1,), got {knots}")
    if not rel_tol > 0:
        raise ValueError(f"rel_tol must be positive, got {rel_tol}")

    # Seed: each span cut into pieces no longer than max_interval.
    pieces = np.maximum(np.ceil(np.diff(knots) / max_interval).astype(int), 1)
    span = np.repeat(np.arange(pieces.shape[0]), pieces)
    first = np.repeat(np.cumsum(pieces) - pieces, pieces)
    frac = (np.arange(span.shape[0]) - first) / pieces[span]
    a = knots[span] + frac * (knots[span + 1] - knots[span])
    b = np.concatenate([a[1:], knots[-1:]])
    f = curve.speed(np.concatenate([a, (a + b) / 2, b]))
    n0 = a.shape[0]
    fa, fm, fb = f[:n0], f[n0 : 2 * n0], f[2 * n0 :]
    whole = _simpson(fa, fm, fb, b - a)
    tol_total = rel_tol * float(whole.sum())
    width_total = float(knots[-1] - knots[0])

    done_a: list[FloatArray] = []
    done_fa: list[FloatArray] = []
    done_val: list[FloatArray] = []
    for _ in range(max_depth):
        m = (a + b) / 2
        lm, rm = (a + m) / 2, (m + b) / 2
        f2 = curve.speed(np.concatenate([lm, rm]))
        flm, frm = f2[: a.shape[0]], f2[a.shape[0] :]
        left = _simpson(fa, flm, fm, m - a)
        right = _simpson(fm, frm, fb, b - m)
        # Share the tolerance in proportion to width so the accepted errors add up to tol_total.
        tol = tol_total * (b - a) / width_total
        err = np.abs(left + right - whole)
        ok = err <= 15.0 * tol
        if ok.any():
            # Richardson extrapolation: the standard adaptive-Simpson correction.
            corr = (left + right + (left + right - whole) / 15.0)[ok]
            done_a.extend([a[ok], m[ok]])
            done_fa.extend([fa[ok], fm[ok]])
            # Split the accepted value between the halves by their own estimates.
            share = left[ok] / (left[ok] + right[ok])
            done_val.extend([corr * share, corr * (1 - share)])
        keep = ~ok
        if not keep.any():
            break
        a, m_k, b = a[keep], m[keep], b[keep]
        fa, fm_k, fb = fa[keep], fm[keep], fb[keep]
        flm, frm = flm[keep], frm[keep]
        left, right = left[keep], right[keep]
        a = np.concatenate([a, m_k])
        b = np.concatenate([m_k, b])
        fm = np.concatenate([flm, frm])
        fb = np.concatenate([fm_k, fb])
        fa = np.concatenate([fa, fm_k])
        whole = np.concatenate([left, right])
    else:
        raise ValueError(
            f"adaptive arc length did not reach rel_tol={rel_tol:g} in {max_depth} bisections"
        )

    starts = np.concatenate(done_a)
    order = np.argsort(starts, kind="stable")
    u = np.concatenate([starts[order], knots[-1:]])
    vals = np.concatenate(done_val)[order]
    speed = np.concatenate([np.concatenate(done_fa)[order], curve.speed(knots[-1:])])
    s = np.concatenate([[0.0], np.cumsum(vals)])
    stopped = speed <= STOP_SPEED_RATIO * s[-1]
    if stopped.any():
        raise CurveStopsError(float(u[int(np.argmax(stopped))]))
    idx = np.searchsorted(u, knots)
    spans = np.diff(s[idx])
    return ArcLengthTable(u=u, s_m=s, speed=speed, span_lengths=spans)
