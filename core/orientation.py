"""Tool orientation along the path by SQUAD (paper eqs. 12–14), C1 in arc length.

Shoemake's SQUAD interpolates span ``i`` between knots ``q_i`` and ``q_{i+1}`` as
``Squad(τ) = Slerp(Slerp(q_i, q_{i+1}; τ), Slerp(a_i, b_i; τ); 2τ(1-τ))`` with inner
quaternions ``a_i``, ``b_i``. His choice ``a_i = b_{i-1} = q_i exp(-(log(q_i⁻¹q_{i+1}) +
log(q_i⁻¹q_{i-1}))/4)`` makes the curve C1 in the local parameter τ, which is C1 in time only
when every span takes equally long. Taught points are not evenly spaced, so here τ is linear in
arc length inside each span and the inner quaternions are chosen for a common tangent per unit
arc length at each knot:

- body-frame half-angle rates of the neighbouring geodesics, ``c = log(q_{i-1}⁻¹ q_i) / h_{i-1}``
  and ``g = log(q_i⁻¹ q_{i+1}) / h_i`` (``h`` = span lengths in metres);
- the knot tangent is the non-uniform three-point derivative
  ``ω_i = (h_i c + h_{i-1} g) / (h_{i-1} + h_i)``;
- with ``d/dτ Squad = log(q_i⁻¹q_{i+1}) + 2 log(q_i⁻¹ a_i)`` at τ = 0 and
  ``log(q_i⁻¹q_{i+1}) - 2 log(q_{i+1}⁻¹ b_i)`` at τ = 1 (both exact), the span's inner
  quaternions are ``a_i = q_i exp((h_i ω_i - log(q_i⁻¹q_{i+1}))/2)`` and
  ``b_{i-1} = q_i exp((log(q_{i-1}⁻¹q_i) - h_{i-1} ω_i)/2)``.

With equal spans this is exactly Shoemake's SQUAD. The end knots keep ``a_0 = q_0`` and
``b_{n-1} = q_n`` as Shoemake does. Knot quaternions are first made hemisphere-continuous,
so rotations near π whose rotation vectors flip sign (paper Table 1, P2 → P3) take the short way.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from core.poses import (
    check_quaternion,
    quat_angle_between,
    quat_conjugate,
    quat_exp,
    quat_from_two_vectors,
    quat_hemisphere_continuous,
    quat_log,
    quat_multiply,
    tool_axis_from_quat,
)

FloatArray = npt.NDArray[np.float64]

#: Below this 4-D angle (rad) slerp's weights are lerp's (see :func:`_slerp_by_angle`).
_LERP_BELOW = 1e-6


def _relative_log(q0: FloatArray, q1: FloatArray) -> FloatArray:
    """``log(q0⁻¹ q1)``, shape (..., 3), for unit quaternions."""
    return quat_log(quat_multiply(quat_conjugate(q0), q1))


@dataclass(frozen=True)
class SquadSpline:
    """Orientation as a function of arc length.

    Attributes
    ----------
    knots_s_m : array, shape (n,)
        Arc length of each knot (taught pose), strictly increasing, in metres.
    q : array, shape (n, 4)
        Knot quaternions (wxyz), hemisphere-continuous.
    a : array, shape (n-1, 4)
        Inner quaternion at the start of each span.
    b : array, shape (n-1, 4)
        Inner quaternion at the end of each span.
    """

    knots_s_m: FloatArray
    q: FloatArray
    a: FloatArray
    b: FloatArray

    @classmethod
    def fit(cls, knots_s_m: npt.ArrayLike, q: npt.ArrayLike) -> SquadSpline:
        """Build the spline through quaternions ``q`` (shape (n, 4), n ≥ 2) at ``knots_s_m``."""
        s = np.asarray(knots_s_m, dtype=np.float64)
        qq = quat_hemisphere_continuous(check_quaternion(q))
        if qq.ndim != 2 or qq.shape[0] < 2 or s.shape != (qq.shape[0],):
            raise ValueError(f"need n ≥ 2 knots and quaternions, got {s.shape} and {qq.shape}")
        h = np.diff(s)
        if not np.all(h > 0):
            raise ValueError(f"knots_s_m must be strictly increasing, got {s}")
        n = qq.shape[0]
        seg = _relative_log(qq[:-1], qq[1:])  # (n-1, 3): log(q_i⁻¹ q_{i+1})
        a = qq[:-1].copy()
        b = qq[1:].copy()
        if n > 2:
            rate = seg / h[:, None]
            hl, hr = h[:-1, None], h[1:, None]
            omega = (hr * rate[:-1] + hl * rate[1:]) / (hl + hr)  # tangent at knots 1..n-2
            qi = qq[1:-1]
            a[1:] = quat_multiply(qi, quat_exp((hr * omega - seg[1:]) / 2.0))
            b[:-1] = quat_multiply(qi, quat_exp((seg[:-1] - hl * omega) / 2.0))
        return cls(s, qq, a, b)

    @cached_property
    def _span_angles(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """4-D angles of each span's outer (q_i, q_i+1) and inner (a_i, b_i) pair, and the
        slerp factor ``1/sin θ`` of each (:func:`_inv_sin`), once per span not per sample."""
        theta_q, theta_ab = _angle4(self.q[:-1], self.q[1:]), _angle4(self.a, self.b)
        return theta_q, theta_ab, _inv_sin(theta_q), _inv_sin(theta_ab)

    def span_index(self, s_m: FloatArray) -> tuple[npt.NDArray[np.intp], FloatArray]:
        """Span of each arc length and the local parameter τ ∈ [0, 1] in it."""
        k = self.knots_s_m
        ss = np.clip(s_m, k[0], k[-1])
        i = np.clip(np.searchsorted(k, ss, side="right") - 1, 0, k.shape[0] - 2)
        tau = (ss - k[i]) / (k[i + 1] - k[i])
        return i, tau

    def evaluate(self, s_m: npt.ArrayLike) -> FloatArray:
        """Orientations at arc lengths ``s_m`` (shape (m,)) → quaternions (m, 4).

        The result is hemisphere-continuous along increasing ``s_m``.
        """
        ss = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        i, tau = self.span_index(ss)
        theta_q, theta_ab, inv_q, inv_ab = self._span_angles
        # Work on (4, m) arrays: numpy is several times faster on long rows than on (m, 4).
        q_t, a_t, b_t = self._columns
        outer = _slerp_by_angle(q_t[:, i], q_t[:, i + 1], theta_q[i], tau, inv_q[i])
        inner = _slerp_by_angle(a_t[:, i], b_t[:, i], theta_ab[i], tau, inv_ab[i])
        out = _slerp_by_angle(outer, inner, _angle4(outer, inner, 0), 2.0 * tau * (1.0 - tau))
        return np.ascontiguousarray(out.T)

    @cached_property
    def _columns(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return (
            np.ascontiguousarray(self.q.T),
            np.ascontiguousarray(self.a.T),
            np.ascontiguousarray(self.b.T),
        )

    def angular_rate(self, s_m: npt.ArrayLike, ds_m: float = 1e-6) -> FloatArray:
        """``|dθ/ds|``: rotation angle per metre of path (rad/m), shape (m,).

        A one-sided difference over ``ds_m`` of arc: far below any feature of the path and far
        above rounding in the angle.
        """
        ss = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        end = self.knots_s_m[-1]
        step = np.where(ss + ds_m <= end, ds_m, -ds_m)
        return np.asarray(
            quat_angle_between(self.evaluate(ss), self.evaluate(ss + step)) / ds_m,
            dtype=np.float64,
        )


def _angle4(q0: FloatArray, q1: FloatArray, axis: int = -1) -> FloatArray:
    """4-D angle between unit quaternions, accurate over [0, π] (arccos of the dot is not)."""
    d = q1 - q0
    s = q1 + q0
    return np.asarray(
        2.0 * np.arctan2(np.sqrt((d * d).sum(axis=axis)), np.sqrt((s * s).sum(axis=axis))),
        dtype=np.float64,
    )


def _inv_sin(theta: FloatArray) -> FloatArray:
    """``1/sin θ`` for :func:`_slerp_by_angle` (1 where θ < 1e-6, where it is not used)."""
    return np.asarray(1.0 / np.sin(np.where(theta < _LERP_BELOW, 1.0, theta)), dtype=np.float64)


def _slerp_by_angle(
    q0: FloatArray,
    q1: FloatArray,
    theta: FloatArray,
    t: FloatArray,
    inv_sin: FloatArray | None = None,
) -> FloatArray:
    """Slerp of quaternion columns (4, m) with the 4-D angle θ (m,) given.

    ``sin((1-t)θ)/sin θ · q0 + sin(tθ)/sin θ · q1``. Below θ = 1e-6 the weights are those of
    lerp, 1-t and t, which agree with slerp's to O(θ²) ~ 1e-12. SQUAD's pairs are neighbours on
    a hemisphere-continuous sequence, so θ stays well below π and sin θ away from zero.
    ``inv_sin`` is :func:`_inv_sin` of θ when the caller has it already.
    """
    inv = _inv_sin(theta) if inv_sin is None else inv_sin
    w0 = np.sin((1.0 - t) * theta) * inv
    w1 = np.sin(t * theta) * inv
    small = theta < _LERP_BELOW
    if small.any():
        w0 = np.where(small, 1.0 - t, w0)
        w1 = np.where(small, t, w1)
    return np.asarray(w0 * q0 + w1 * q1, dtype=np.float64)


def respin_minimal(q: npt.ArrayLike) -> FloatArray:
    """Keep each orientation's tool axis (z) and choose the spin about it that rotates least.

    For a round tool only the axis matters. The first orientation is kept; each next one is the
    previous one carried by the minimal rotation that takes its tool axis onto the next taught
    axis, so the spin about the axis changes as little as possible along the path.

    Parameters
    ----------
    q : array-like, shape (n, 4)

    Returns
    -------
    q_free : array, shape (n, 4)
        Same tool axes as ``q``, hemisphere-continuous.
    """
    qq = check_quaternion(q)
    axes = tool_axis_from_quat(qq)
    out = np.empty_like(qq)
    out[0] = qq[0]
    for i in range(1, qq.shape[0]):
        prev_axis = tool_axis_from_quat(out[i - 1])
        out[i] = quat_multiply(quat_from_two_vectors(prev_axis, axes[i]), out[i - 1])
    return quat_hemisphere_continuous(out)
