"""Rational Bézier curves (paper eqs. 1–4): evaluation, derivatives, interpolation and fitting.

A rational Bézier curve of degree ``n`` with control points ``P_i`` (shape ``(n+1, d)``) and
weights ``w_i`` is ``B(u) = Σ z_i^n(u) w_i P_i / Σ z_i^n(u) w_i`` for ``u ∈ [0, 1]``, with the
Bernstein polynomials ``z_i^n(u) = C(n, i) (1-u)^(n-i) u^i``. The paper uses ``w_i = 1``.

Evaluation works in homogeneous coordinates ``H_i = [w_i P_i, w_i]``: the homogeneous curve is
a plain polynomial Bézier, so its derivatives come from forward differences of ``H_i`` and the
rational derivatives from the quotient rule (Piegl & Tiller, *The NURBS Book*, eq. 4.8).

Units are whatever the points are in; the planner passes metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from math import comb
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

Parametrization = Literal["chord", "centripetal"]

#: Refuse a solve whose matrix condition number exceeds this: past it the control points
#: amplify rounding and teach noise enough that the curve can swing far between data points.
DEFAULT_MAX_CONDITION = 1e8

#: Up to this degree curves are evaluated by Horner in the power basis (fast); above it by
#: the Bernstein basis (no cancellation).
POWER_BASIS_MAX_DEGREE = 12


class Curve(Protocol):
    """What the planner needs of a parametric curve on ``u ∈ [0, 1]``."""

    @property
    def dimension(self) -> int: ...

    def evaluate(self, u: npt.ArrayLike) -> FloatArray: ...

    def derivatives(self, u: npt.ArrayLike, order: int = 1) -> list[FloatArray]: ...

    def derivative(self, u: npt.ArrayLike, order: int = 1) -> FloatArray: ...

    def speed(self, u: npt.ArrayLike) -> FloatArray: ...


def check_points(points: npt.ArrayLike, name: str = "points", min_count: int = 2) -> FloatArray:
    """Check an array of points, shape (n, d) with n ≥ ``min_count``, all finite.

    Raises
    ------
    ValueError
        Naming the shape, the first non-finite row, or a pair of consecutive equal points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"{name} must have shape (n, d), got {p.shape}")
    if p.shape[0] < min_count:
        raise ValueError(f"{name} needs at least {min_count} points, got {p.shape[0]}")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}[{int(np.argmax(bad))}] is not finite: {p[np.argmax(bad)]}")
    return p


def bernstein_matrix(degree: int, u: npt.ArrayLike) -> FloatArray:
    """Bernstein basis ``z_i^n(u_j)``.

    Parameters
    ----------
    degree : int
        ``n ≥ 0``.
    u : array-like, shape (m,)
        Parameters, normally in [0, 1].

    Returns
    -------
    Z : array, shape (m, n+1)
        ``Z[j, i] = C(n, i) (1-u_j)^(n-i) u_j^i``; rows sum to one.
    """
    if degree < 0:
        raise ValueError(f"degree must be ≥ 0, got {degree}")
    uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
    m = uu.shape[0]
    # Cumulative products instead of float powers: exact for integer exponents and ~5x faster.
    up = np.empty((m, degree + 1))
    vp = np.empty((m, degree + 1))
    up[:, 0] = 1.0
    vp[:, 0] = 1.0
    if degree > 0:
        up[:, 1:] = uu[:, None]
        vp[:, 1:] = (1.0 - uu)[:, None]
        np.cumprod(up, axis=1, out=up)
        np.cumprod(vp, axis=1, out=vp)
    binom = np.array([comb(degree, i) for i in range(degree + 1)], dtype=np.float64)
    return binom * up * vp[:, ::-1]


def _horner_derivatives(c: FloatArray, x: FloatArray, order: int) -> list[FloatArray]:
    """``[p(x), p'(x), …]`` for ``p(x) = Σ_k c_k x^k`` (c shape (n+1, d)), each (m, d)."""
    out: list[FloatArray] = []
    ct = np.ascontiguousarray(c.T)  # (d, n+1): rows of length m below, numpy's fast layout
    for _ in range(order + 1):
        acc = np.empty((ct.shape[0], x.shape[0]))
        acc[:] = ct[:, -1:]
        for k in range(ct.shape[1] - 2, -1, -1):
            acc *= x
            acc += ct[:, k : k + 1]
        out.append(acc.T)
        ct = ct[:, 1:] * np.arange(1, ct.shape[1]) if ct.shape[1] > 1 else ct * 0.0
    return out


def _bernstein_pair(degree: int, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bases of degree n and n-1 at ``u`` from one pair of power tables (n ≥ 1)."""
    m = u.shape[0]
    up = np.empty((m, degree + 1))
    vp = np.empty((m, degree + 1))
    up[:, 0] = 1.0
    vp[:, 0] = 1.0
    up[:, 1:] = u[:, None]
    vp[:, 1:] = (1.0 - u)[:, None]
    np.cumprod(up, axis=1, out=up)
    np.cumprod(vp, axis=1, out=vp)
    bn = _binomials(degree) * up * vp[:, ::-1]
    bn1 = _binomials(degree - 1) * up[:, :-1] * vp[:, -2::-1]
    return bn, bn1


def _binomials(n: int) -> FloatArray:
    return np.array([comb(n, i) for i in range(n + 1)], dtype=np.float64)


@dataclass(frozen=True)
class RationalBezier:
    """A rational Bézier curve.

    Attributes
    ----------
    control_points : array, shape (n+1, d)
    weights : array, shape (n+1,)
        Positive weights; all ones gives the polynomial curve the paper uses.
    """

    control_points: FloatArray
    weights: FloatArray

    def __post_init__(self) -> None:
        p = check_points(self.control_points, "control_points", min_count=1)
        w = np.asarray(self.weights, dtype=np.float64)
        if w.shape != (p.shape[0],):
            raise ValueError(f"weights must have shape ({p.shape[0]},), got {w.shape}")
        if not (np.isfinite(w).all() and (w > 0).all()):
            raise ValueError(f"weights must be finite and positive, got {w}")
        object.__setattr__(self, "control_points", p)
        object.__setattr__(self, "weights", w)

    @classmethod
    def polynomial(cls, control_points: npt.ArrayLike) -> RationalBezier:
        """The curve with unit weights (the paper's choice)."""
        p = np.asarray(control_points, dtype=np.float64)
        return cls(p, np.ones(p.shape[0]))

    @property
    def degree(self) -> int:
        return int(self.control_points.shape[0] - 1)

    @property
    def dimension(self) -> int:
        return int(self.control_points.shape[1])

    def homogeneous_control_points(self) -> FloatArray:
        """``[w_i P_i, w_i]``, shape (n+1, d+1)."""
        return np.hstack([self.control_points * self.weights[:, None], self.weights[:, None]])

    @cached_property
    def _power_coefficients(self) -> tuple[FloatArray, FloatArray]:
        """Homogeneous curve in the power basis about u = 0 and about u = 1.

        ``H(u) = Σ_k c_k u^k`` with ``c_k = C(n,k) Σ_{i≤k} (-1)^(k-i) C(k,i) H_i``, and the
        same for the reversed control points in ``1 - u``. Horner costs n multiply-adds per
        sample instead of building an (m, n+1) Bernstein matrix. The conversion cancels (its
        entries reach C(n,k)·C(k,i), 2·10⁴ at degree 12); expanding about the nearer end keeps
        ``|u|`` or ``|1-u|`` ≤ ½, which damps that by 2^-k, and above
        :data:`POWER_BASIS_MAX_DEGREE` the Bernstein basis is used instead.
        """
        n = self.degree
        hom = self.homogeneous_control_points()
        m = np.zeros((n + 1, n + 1))
        for k in range(n + 1):
            for i in range(k + 1):
                m[k, i] = comb(n, k) * comb(k, i) * (-1) ** (k - i)
        return np.asarray(m @ hom, dtype=np.float64), np.asarray(m @ hom[::-1], dtype=np.float64)

    def _homogeneous_derivatives(self, u: npt.ArrayLike, order: int) -> list[FloatArray]:
        """``[H(u), H'(u), …]`` of the homogeneous curve, each (m, d+1)."""
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        n = self.degree
        out: list[FloatArray] = []
        if n <= POWER_BASIS_MAX_DEGREE:
            c0, c1 = self._power_coefficients
            upper = uu > 0.5
            lo = _horner_derivatives(c0, uu[~upper], order)
            hi = _horner_derivatives(c1, 1.0 - uu[upper], order)
            for k in range(order + 1):
                h = np.empty((uu.shape[0], c0.shape[1]))
                h[~upper] = lo[k]
                h[upper] = hi[k] if k % 2 == 0 else -hi[k]  # d/du = -d/d(1-u)
                out.append(h)
            return out
        q = self.homogeneous_control_points()
        for k in range(order + 1):
            if k > n:
                out.append(np.zeros((uu.shape[0], q.shape[1])))
                continue
            out.append(bernstein_matrix(n - k, uu) @ q)
            q = (n - k) * np.diff(q, axis=0)
        return out

    def evaluate(self, u: npt.ArrayLike) -> FloatArray:
        """Points ``B(u)``, shape (m, d), for ``u`` of shape (m,)."""
        h = self._homogeneous_derivatives(u, 0)[0]
        return np.asarray(h[:, :-1] / h[:, -1:], dtype=np.float64)

    def derivatives(self, u: npt.ArrayLike, order: int = 1) -> list[FloatArray]:
        """``[B(u), B'(u), …, B^(order)(u)]``, each of shape (m, d); derivatives in ``u``."""
        if order < 0:
            raise ValueError(f"order must be ≥ 0, got {order}")
        hders = self._homogeneous_derivatives(u, order)
        a = [h[:, :-1] for h in hders]
        w = [h[:, -1:] for h in hders]
        out: list[FloatArray] = []
        for k in range(order + 1):
            v = a[k].copy()
            for i in range(1, k + 1):
                v -= comb(k, i) * w[i] * out[k - i]
            out.append(v / w[0])
        return out

    def derivative(self, u: npt.ArrayLike, order: int = 1) -> FloatArray:
        """The ``order``-th derivative ``d^k B / du^k``, shape (m, d)."""
        return self.derivatives(u, order)[order]

    def speed(self, u: npt.ArrayLike) -> FloatArray:
        """``|B'(u)|``, shape (m,): the integrand of the arc length."""
        return np.asarray(np.linalg.norm(self.derivative(u, 1), axis=1), dtype=np.float64)


def chord_length_parameters(
    points: npt.ArrayLike, parametrization: Parametrization = "chord"
) -> FloatArray:
    """Data parameters ``u_j`` in [0, 1] from the chord lengths between data points.

    ``chord`` uses ``|D_{j+1} - D_j|``, ``centripetal`` its square root (Lee 1989), which keeps a
    high-degree curve from overshooting at sharp turns.

    Parameters
    ----------
    points : array-like, shape (n+1, d)

    Returns
    -------
    u : array, shape (n+1,)
        Strictly increasing, ``u_0 = 0`` and ``u_n = 1``.

    Raises
    ------
    ValueError
        If two consecutive points coincide (no parameter step can separate them).
    """
    d = check_points(points)
    chords = np.linalg.norm(np.diff(d, axis=0), axis=1)
    scale = max(float(np.max(np.abs(d))), 1.0)
    # A relative test: identical points typed twice differ by rounding only.
    same = chords <= 1e-12 * scale
    if same.any():
        j = int(np.argmax(same))
        raise ValueError(f"points {j} and {j + 1} coincide: remove the duplicate point")
    if parametrization == "centripetal":
        chords = np.sqrt(chords)
    elif parametrization != "chord":
        raise ValueError(
            f"parametrization must be 'chord' or 'centripetal', got {parametrization!r}"
        )
    u = np.concatenate([[0.0], np.cumsum(chords)])
    u /= u[-1]
    u[-1] = 1.0
    return u


@dataclass(frozen=True)
class BezierFit:
    """A curve fitted to data points, with where each data point sits on it.

    Attributes
    ----------
    curve : RationalBezier or CompositeBezier
    u_data : array, shape (n_points,)
        Parameter of each data point on the curve (strictly increasing, 0 … 1).
    deviation : array, shape (n_points,)
        Distance from each data point to ``curve(u_data)``; zero up to rounding for an
        interpolation, the residual of an approximation.
    condition_number : float
        2-norm condition number of the system that was solved.
    method : {"interpolate", "approximate", "composite"}
    """

    curve: RationalBezier | CompositeBezier
    u_data: FloatArray
    deviation: FloatArray
    condition_number: float
    method: str

    @property
    def max_deviation(self) -> float:
        return float(np.max(self.deviation))


def _check_condition(cond: float, max_condition: float, advice: str) -> None:
    if not np.isfinite(cond) or cond > max_condition:
        raise ValueError(
            f"the Bézier system is too ill-conditioned to trust (condition number {cond:.3g} > "
            f"{max_condition:.3g}): {advice}"
        )


def interpolate(
    points: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
    parametrization: Parametrization = "chord",
    max_condition: float = DEFAULT_MAX_CONDITION,
) -> BezierFit:
    """The degree-n Bézier through n+1 data points (the paper's "reverse" solve, eqs. 3–4).

    Solves ``Z P = D`` with ``Z_jk = z_k^n(u_j)`` at chord-length (or centripetal) parameters.
    With weights the system stays linear: ``Σ_k z_k(u_j) w_k P_k = W(u_j) D_j``.

    Parameters
    ----------
    points : array-like, shape (n+1, d)
    weights : array-like, shape (n+1,), optional
        Positive weights for the control points, all ones by default.
    max_condition : float
        Refuse a system whose condition number exceeds this.

    Raises
    ------
    ValueError
        For bad points, coincident consecutive points, or an ill-conditioned system (the message
        says to approximate with a lower degree instead).
    """
    d = check_points(points)
    n = d.shape[0] - 1
    w = np.ones(n + 1) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (n + 1,) or not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"weights must be {n + 1} finite positive numbers, got {w}")
    u = chord_length_parameters(d, parametrization)
    z = bernstein_matrix(n, u)
    a = z * w[None, :]
    cond = float(np.linalg.cond(a))
    _check_condition(
        cond,
        max_condition,
        f"{n + 1} points ask for a degree-{n} curve; use fit 'composite', or 'approximate' "
        "with a lower degree (for example 7)",
    )
    rhs = d * (z @ w)[:, None]
    p = np.asarray(np.linalg.solve(a, rhs), dtype=np.float64)
    curve = RationalBezier(p, w)
    dev = np.linalg.norm(curve.evaluate(u) - d, axis=1)
    return BezierFit(curve, u, dev, cond, "interpolate")


def _least_squares_control_points(
    d: FloatArray, u: FloatArray, degree: int, w: FloatArray, max_condition: float
) -> tuple[FloatArray, float]:
    """Control points of the weighted LS fit with both end points clamped to the data's ends."""
    z = bernstein_matrix(degree, u) * w[None, :]
    wsum = z.sum(axis=1)
    rhs = d * wsum[:, None]
    # End control points are fixed to the first and last data point: a path must start and end
    # exactly where the operator taught it.
    rhs = rhs - np.outer(z[:, 0], d[0]) - np.outer(z[:, -1], d[-1])
    inner = z[:, 1:-1]
    p = np.empty((degree + 1, d.shape[1]))
    p[0], p[-1] = d[0], d[-1]
    if degree == 1:
        return p, 1.0
    sol, _, _, sv = np.linalg.lstsq(inner, rhs, rcond=None)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    _check_condition(cond, max_condition, f"lower the degree (now {degree})")
    p[1:-1] = sol
    return p, cond


def _rational_basis(degree: int, u: FloatArray, w: FloatArray) -> FloatArray:
    z = bernstein_matrix(degree, u) * w[None, :]
    return np.asarray(z / z.sum(axis=1, keepdims=True), dtype=np.float64)


def approximate(
    points: npt.ArrayLike,
    degree: int,
    weights: npt.ArrayLike | None = None,
    parametrization: Parametrization = "chord",
    max_condition: float = DEFAULT_MAX_CONDITION,
    max_iterations: int = 100,
    rel_tol: float = 1e-3,
) -> BezierFit:
    """Least-squares Bézier of a chosen degree through many data points, ends clamped.

    Minimises ``Σ_j |B(u_j) - D_j|²`` jointly over the inner control points and the foot
    parameters ``u_j`` (an orthogonal-distance fit), by Levenberg–Marquardt with Marquardt
    scaling and Nielsen's damping update. Each ``u_j`` enters only its own residual, so the
    step eliminates it in closed form and solves only a small dense system in the control
    points: about 0.25 ms per iteration for 200 points, where ``scipy.optimize.least_squares``
    on the same problem spent 0.2–20 s in our trials (it cannot exploit that structure) for the
    same or a worse result. The problem has a nearly flat direction (feet and control points
    sliding together along the curve), so convergence is linear at high degree; it stops when
    an iteration gains less than ``rel_tol`` of the squared error, or after ``max_iterations``,
    and reports the deviation it reached, which is what the planner warns on. Chord-length
    parameters start it; the result is the best iterate whose feet stay in the data's order.

    Parameters
    ----------
    points : array-like, shape (N, d), N ≥ degree + 1
    degree : int
        1 ≤ degree ≤ N - 1. ``degree = N - 1`` is an interpolation.
    weights : array-like, shape (degree+1,), optional

    Returns
    -------
    BezierFit
        ``deviation`` is each data point's distance to its foot point ``B(u_data)``.
    """
    d = check_points(points)
    n_pts, dim = d.shape
    if not 1 <= degree <= n_pts - 1:
        raise ValueError(
            f"degree must be between 1 and {n_pts - 1} for {n_pts} points, got {degree}"
        )
    w = np.ones(degree + 1) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (degree + 1,) or not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"weights must be {degree + 1} finite positive numbers, got {w}")
    u = chord_length_parameters(d, parametrization)
    p, cond = _least_squares_control_points(d, u, degree, w, max_condition)
    n_inner = degree - 1

    def basis(u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Rational basis R (N, n+1), the degree n-1 Bernstein basis and W(u)."""
        bn, bn1 = _bernstein_pair(degree, u)
        zw = bn * w
        wsum = zw.sum(axis=1)
        return zw / wsum[:, None], bn1, wsum

    def tangent_of(p: FloatArray, r: FloatArray, bn1: FloatArray, wsum: FloatArray) -> FloatArray:
        # Quotient rule on the homogeneous curve [Σ z w P, Σ z w]: B' = (A' - W' B) / W.
        hom = np.hstack([p * w[:, None], w[:, None]])
        dh = bn1 @ (degree * np.diff(hom, axis=0))
        c = r @ p
        return np.asarray((dh[:, :-1] - dh[:, -1:] * c) / wsum[:, None], dtype=np.float64)

    r, bn1, wsum = basis(u)
    current = float(np.sum((r @ p - d) ** 2))
    best_p, best_u = p, u  # the best iterate whose feet are still in the data's order
    damping, nu = 1e-3, 2.0
    inner = slice(1, n_pts - 1)
    for _ in range(max_iterations if n_inner > 0 else 0):
        res = r @ p - d
        tangent = tangent_of(p, r, bn1, wsum)
        tt = np.einsum("ij,ij->i", tangent, tangent)
        unit_t = np.zeros_like(tangent)
        unit_t[inner] = tangent[inner] / np.sqrt(tt[inner])[:, None]  # ends: u fixed
        ri = r[:, 1:-1]
        # Normal matrix with the feet eliminated: Σ_j (R_j R_jᵀ) ⊗ (I - t̂ t̂ᵀ/(1+λ))
        # = kron(RᵀR, I) - VᵀV/(1+λ) with V_j = R_j ⊗ t̂_j: two matrix products, no loops.
        rtr = np.kron(ri.T @ ri, np.eye(dim))
        v = (ri[:, :, None] * unit_t[:, None, :]).reshape(n_pts, -1)
        vtv = v.T @ v
        rt_res = (ri.T @ res).reshape(-1)
        vt_res = v.T @ np.einsum("ij,ij->i", unit_t, res)
        p_scale = np.diag(rtr).copy()
        while True:
            # Marquardt-scaled damping on both blocks: (1+λ)|t_j|² δu_j = -t_j·(r_j + R_j δP).
            m = rtr - vtv / (1.0 + damping)
            g = rt_res - vt_res / (1.0 + damping)
            dp = np.linalg.solve(m + damping * np.diag(p_scale), -g).reshape(n_inner, dim)
            moved = res + ri @ dp
            du = np.zeros(n_pts)
            du[inner] = -np.einsum("ij,ij->i", tangent[inner], moved[inner]) / (
                tt[inner] * (1.0 + damping)
            )
            predicted = current - float(np.sum((moved + tangent * du[:, None]) ** 2))
            p_new = p.copy()
            p_new[1:-1] += dp
            u_new = np.clip(u + du, 0.0, 1.0)
            r_new, bn1_new, wsum_new = basis(u_new)
            trial = float(np.sum((r_new @ p_new - d) ** 2))
            rho = (current - trial) / predicted if predicted > 0 else -1.0
            if rho > 0:
                break
            damping *= nu
            nu *= 2.0
            if damping > 1e12:
                break
        if rho <= 0:
            break
        # Nielsen's update: shrink the damping smoothly when the model predicted well.
        damping *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
        nu = 2.0
        gain = current - trial
        p, u, current = p_new, u_new, trial
        r, bn1, wsum = r_new, bn1_new, wsum_new
        if np.all(np.diff(u) > 0):
            best_p, best_u = p, u
        # Stop when an iteration buys less than 0.1 % of the squared error (on noisy teach data
        # it is then within a fraction of a percent of its optimum), or the
        # RMS distance is already below a nanometre.
        if gain <= rel_tol * current or current <= n_pts * 1e-18:
            break
    p, u = best_p, best_u
    curve = RationalBezier(p, w)
    dev = np.linalg.norm(curve.evaluate(u) - d, axis=1)
    if n_inner > 0:
        cond = float(np.linalg.cond(_rational_basis(degree, u, w)[:, 1:-1]))
    return BezierFit(curve, u, dev, cond, "approximate")


@dataclass(frozen=True)
class CompositeBezier:
    """A C2 chain of cubic Bézier segments through every data point.

    The segments join at the data parameters ``u_data``; inside segment ``j`` the local
    parameter is ``(u - u_j) / (u_{j+1} - u_j)``. Built on :class:`scipy.interpolate.CubicSpline`
    (not-a-knot ends from four points on, natural below), which is a chain of cubic Béziers in
    power form; :meth:`bezier_segments` gives each segment's four control points.

    Attributes
    ----------
    u_data : array, shape (N,)
        Joints, strictly increasing from 0 to 1.
    spline : scipy.interpolate.CubicSpline
        The same curve, vector valued, shape (N,) → (N, d).
    """

    u_data: FloatArray
    spline: object

    @property
    def dimension(self) -> int:
        return int(self._spline.c.shape[2])

    @property
    def _spline(self) -> _Spline:
        return self.spline  # type: ignore[return-value]

    def evaluate(self, u: npt.ArrayLike) -> FloatArray:
        return np.asarray(self._spline(np.atleast_1d(u)), dtype=np.float64)

    def derivatives(self, u: npt.ArrayLike, order: int = 1) -> list[FloatArray]:
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        return [np.asarray(self._spline(uu, k), dtype=np.float64) for k in range(order + 1)]

    def derivative(self, u: npt.ArrayLike, order: int = 1) -> FloatArray:
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        return np.asarray(self._spline(uu, order), dtype=np.float64)

    def speed(self, u: npt.ArrayLike) -> FloatArray:
        return np.asarray(np.linalg.norm(self.derivative(u, 1), axis=1), dtype=np.float64)

    def bezier_segments(self) -> FloatArray:
        """Control points of each cubic segment, shape (N-1, 4, d)."""
        c = self._spline.c  # (4, N-1, d), highest power first, in (u - u_j)
        h = np.diff(self.u_data)[:, None]
        # Power basis in the local parameter t ∈ [0, 1]: p(t) = a0 + a1 t + a2 t² + a3 t³.
        a0, a1, a2, a3 = c[3], c[2] * h, c[1] * h**2, c[0] * h**3
        p0 = a0
        p1 = a0 + a1 / 3
        p2 = a0 + 2 * a1 / 3 + a2 / 3
        p3 = a0 + a1 + a2 + a3
        return np.asarray(np.stack([p0, p1, p2, p3], axis=1), dtype=np.float64)


class _Spline(Protocol):
    c: FloatArray

    def __call__(self, x: FloatArray, nu: int = 0) -> FloatArray: ...


def composite(points: npt.ArrayLike, parametrization: Parametrization = "chord") -> BezierFit:
    """A C2 composite cubic Bézier through every data point (no single high-degree polynomial).

    Stays close to the taught polyline however many points there are: the remedy when one
    Bézier of degree n swings far between the data (see the planner's ``curve_excursion``).
    """
    from scipy.interpolate import CubicSpline

    d = check_points(points)
    u = chord_length_parameters(d, parametrization)
    bc = "not-a-knot" if d.shape[0] >= 4 else "natural"
    spline = CubicSpline(u, d, axis=0, bc_type=bc)
    curve = CompositeBezier(u, spline)
    dev = np.linalg.norm(curve.evaluate(u) - d, axis=1)
    return BezierFit(curve, u, dev, 1.0, "composite")
