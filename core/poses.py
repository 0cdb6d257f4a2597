"""Orientation and pose conversions: rotation vectors, unit quaternions, rotation matrices.

Conventions (pytransform3d style):

- Functions are named ``target_from_source`` and work on plain numpy arrays, vectorised over
  any leading dimensions: rotation vectors ``(..., 3)``, quaternions ``(..., 4)``, rotation
  matrices ``(..., 3, 3)``. A single vector or matrix is accepted as well.
- Quaternions are scalar-first, ``[w, x, y, z]``, and Hamilton (``i j = k``). A unit
  quaternion ``q`` rotates a vector ``v`` as ``q ⊗ [0, v] ⊗ q*``; ``q`` and ``-q`` are the same
  rotation.
- A rotation vector is ``θ·axis`` with the angle ``θ`` in rad, the format of the UR pendant
  (``rx, ry, rz``).
- Matrices are active and map tool coordinates to base coordinates, so the columns are the tool
  axes expressed in the base frame.

Angles come from ``atan2`` rather than ``arccos``: ``arccos`` loses half the digits near 0 and
near π, where a polishing tool often sits (a tool pointing down is a rotation near π about a
horizontal axis). Near zero angle the ratios ``sin(x)/x`` and ``x/sin(x)`` are evaluated by their
Taylor series, so there is no division by zero and no loss of relative precision.

Positions in core are metres. The UR pose format ``[x, y, z, rx, ry, rz]`` is millimetres and
radians; :func:`pq_from_ur_pose_mm` and :func:`ur_pose_mm_from_pq` are the only place in core
where millimetres appear.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "MM_PER_M",
    "FloatArray",
    "check_matrix",
    "check_quaternion",
    "check_rotvec",
    "matrix_from_quat",
    "matrix_from_rotvec",
    "pq_from_ur_pose_mm",
    "quat_angle_between",
    "quat_conjugate",
    "quat_exp",
    "quat_from_matrix",
    "quat_from_rotvec",
    "quat_from_two_vectors",
    "quat_hemisphere_continuous",
    "quat_inverse",
    "quat_log",
    "quat_multiply",
    "quat_slerp",
    "rotvec_from_matrix",
    "rotvec_from_quat",
    "rpy_from_rotvec",
    "tool_axis_from_quat",
    "unchecked_canonical_rotvec",
    "unchecked_quat_from_rotvec",
    "unchecked_quat_multiply",
    "unchecked_rotvec_from_quat",
    "ur_pose_mm_from_pq",
]

#: Millimetres per metre: the UR pendant and the paper's tables give positions in mm.
MM_PER_M = 1000.0

#: Below this angle (rad) ``sin(x)/x`` and ``x/sin(x)`` use their Taylor series. The first
#: omitted term is x⁶/5040 < 3e-22 here, far below double precision, while the direct quotient
#: is still accurate just above it.
_TAYLOR_THRESHOLD = 1e-3
#: Below this |x, y, z| of a quaternion next to -1, θ/2 / |x, y, z| would overflow.
_TINY_SIN = 1e-300

#: Below this 4-D angle between the quaternions (rad) slerp falls back to normalised lerp; the
#: two differ by O(Ω³), which is below rounding here.
_SLERP_LERP_THRESHOLD = 1e-6

#: Below this ``sin Ω`` with Ω near π the slerp great circle is not determined by q0 and q1.
_SLERP_ANTIPODAL_SIN = 1e-12


def _check_last_dim(x: npt.ArrayLike, size: int, name: str, shape_text: str) -> FloatArray:
    """Convert to a float array with last dimension ``size`` and all values finite."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] != size:
        raise ValueError(f"{name} must have shape {shape_text}, got shape {a.shape}")
    _check_finite(a, name)
    return a


def _first(mask: npt.NDArray[np.bool_]) -> tuple[int, ...]:
    """Index of the first true entry of a non-empty boolean mask."""
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _at(index: tuple[int, ...], shape: tuple[int, ...]) -> str:
    """Where an offending entry is, for error messages; nothing to say for a single item."""
    where = f" at index {index}" if index else ""
    return f"{where} (shape {shape})"


def _check_finite(a: FloatArray, name: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        index = _first(bad)
        raise ValueError(f"{name} must be finite, got {a[index]}{_at(index, a.shape)}")


def check_quaternion(q: npt.ArrayLike, unit: bool = True) -> FloatArray:
    """Check quaternions and, by default, normalise them.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Quaternions ``[w, x, y, z]``.
    unit : bool
        Normalise to unit norm (the default). With ``unit=False`` the values are returned as
        given, and a zero quaternion is accepted (pure quaternions such as ``[0, ω]`` in
        quaternion kinematics can be zero).

    Returns
    -------
    q : array, shape (..., 4)
        Float quaternions; unit norm when ``unit``.

    Raises
    ------
    ValueError
        If the shape is not (..., 4), a value is not finite, or (when ``unit``) a quaternion
        has zero norm.
    """
    if unit:
        qq = np.asarray(q, dtype=np.float64)
        if qq.ndim >= 1 and qq.shape[-1] == 4:
            # One pass checks and normalises the common case; anything else takes the full
            # checks below, for their error or the careful norm.
            fast = _unit_rows_in_range(qq)
            if fast is not None:
                return fast
    qq = _check_last_dim(q, 4, "quaternion", "(..., 4)")
    if not unit:
        return qq
    index = _first_zero_row(qq)
    if index is not None:
        raise ValueError(
            f"quaternion must have non-zero norm, got {qq[index]}{_at(index, qq.shape)}"
        )
    return _normalise_rows(qq)


def _first_zero_row(a: FloatArray) -> tuple[int, ...] | None:
    zero = np.all(a == 0.0, axis=-1)
    return _first(zero) if zero.any() else None


def _unit_rows_in_range(a: FloatArray) -> FloatArray | None:
    """Each row divided by its norm, in one pass, when every squared norm is well inside the
    float range; else None. In range means no row is zero and no value is NaN or inf (either
    makes its row's square NaN or inf), so this also checks what it normalises."""
    sq = np.einsum("...i,...i->...", a, a)[..., np.newaxis]
    if np.all((sq > 1e-280) & (sq < 1e280)):
        out: FloatArray = a / np.sqrt(sq)
        return out
    return None


def _normalise_rows(a: FloatArray) -> FloatArray:
    """Divide each non-zero row by its norm."""
    # The common case, norms comfortably inside the float range, costs one pass.
    fast = _unit_rows_in_range(a)
    if fast is not None:
        return fast
    # Dividing by the largest component first keeps the squares in range: without it a row of
    # 1e200 would have norm inf and normalise to zero, and a row of 1e-200 norm 0.
    scale = np.max(np.abs(a), axis=-1, keepdims=True)
    scaled = a / scale
    out: FloatArray = scaled / np.linalg.norm(scaled, axis=-1, keepdims=True)
    return out


def _norm3(v: FloatArray) -> FloatArray:
    """Euclidean norm over the last axis of length 3, without underflow or overflow."""
    # np.linalg.norm squares: components below ~1e-154 vanish, which would lose the direction
    # of a tiny rotation vector, and components above ~1e154 overflow to inf.
    out: FloatArray = np.hypot(np.hypot(v[..., 0], v[..., 1]), v[..., 2])
    return out


def check_rotvec(r: npt.ArrayLike) -> FloatArray:
    """Check rotation vectors.

    Parameters
    ----------
    r : array-like, shape (..., 3)
        Rotation vectors ``θ·axis`` in rad; any length, including zero and beyond π.

    Returns
    -------
    r : array, shape (..., 3)

    Raises
    ------
    ValueError
        If the shape is not (..., 3) or a value is not finite.
    """
    return _check_last_dim(r, 3, "rotation vector", "(..., 3)")


def check_matrix(R: npt.ArrayLike, tolerance: float = 1e-6) -> FloatArray:
    """Check rotation matrices.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)
        Rotation matrices.
    tolerance : float
        Largest accepted ``|R Rᵀ - I|`` entry and ``|det R - 1|``.

    Returns
    -------
    R : array, shape (..., 3, 3)
        As given (not re-orthonormalised).

    Raises
    ------
    ValueError
        If the shape is not (..., 3, 3), a value is not finite, a matrix is not orthonormal
        within ``tolerance``, or its determinant is not +1 within ``tolerance`` (a reflection).
    """
    if not (np.isfinite(tolerance) and tolerance >= 0.0):
        raise ValueError(f"tolerance must be finite and ≥ 0, got {tolerance}")
    RR = np.asarray(R, dtype=np.float64)
    if RR.ndim < 2 or RR.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrix must have shape (..., 3, 3), got shape {RR.shape}")
    _check_finite(RR, "rotation matrix")
    if RR.size == 0:
        return RR
    error = np.abs(RR @ np.swapaxes(RR, -1, -2) - np.eye(3)).max(axis=(-2, -1))
    worst = tuple(int(i) for i in np.unravel_index(int(np.argmax(error)), error.shape))
    if error[worst] > tolerance:
        raise ValueError(
            f"rotation matrix must be orthonormal: max |R Rᵀ - I| = {error[worst]:.3g} exceeds "
            f"tolerance {tolerance:.3g}{_at(worst, RR.shape)}"
        )
    det_error = np.abs(np.linalg.det(RR) - 1.0)
    worst = tuple(int(i) for i in np.unravel_index(int(np.argmax(det_error)), det_error.shape))
    if det_error[worst] > tolerance:
        det = np.linalg.det(RR[worst])
        raise ValueError(
            f"rotation matrix must have det +1 within tolerance {tolerance:.3g}, got det "
            f"{det:.6g}{_at(worst, RR.shape)}; a det of -1 is a reflection"
        )
    return RR


def _sin_over_x(x: FloatArray) -> FloatArray:
    """``sin(x)/x`` for ``x ≥ 0``, exact at zero."""
    small = x < _TAYLOR_THRESHOLD
    safe = np.where(small, 1.0, x)
    # Squaring only the small ones: x² of a huge (if meaningless) angle would overflow.
    x2 = np.square(np.where(small, x, 0.0))
    taylor = 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    out: FloatArray = np.where(small, taylor, np.sin(safe) / safe)
    return out


def _x_over_sin_taylor(x: FloatArray) -> FloatArray:
    """``x/sin(x)`` by its Taylor series, for ``0 ≤ x < _TAYLOR_THRESHOLD``."""
    x2 = x * x
    out: FloatArray = 1.0 + x2 / 6.0 + 7.0 * x2 * x2 / 360.0
    return out


def quat_exp(v: npt.ArrayLike) -> FloatArray:
    """Quaternion exponential of pure quaternions ``[0, v]``.

    Parameters
    ----------
    v : array-like, shape (..., 3)
        Half-angle vectors ``(θ/2)·axis`` in rad.

    Returns
    -------
    q : array, shape (..., 4)
        Unit quaternions ``[cos |v|, sin |v| · v/|v|]``; ``w`` is negative for ``|v| > π/2``.
    """
    vv = _check_last_dim(v, 3, "quaternion log vector", "(..., 3)")
    h = _norm3(vv)
    q = np.empty((*vv.shape[:-1], 4))
    q[..., 0] = np.cos(h)
    q[..., 1:] = vv * _sin_over_x(h)[..., np.newaxis]
    return q


def quat_log(q: npt.ArrayLike) -> FloatArray:
    """Quaternion logarithm of unit quaternions, the inverse of :func:`quat_exp`.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Quaternions ``[w, x, y, z]``; normalised first.

    Returns
    -------
    v : array, shape (..., 3)
        Half-angle vectors ``(θ/2)·axis`` with ``θ/2 ∈ [0, π]``, such that
        ``quat_exp(quat_log(q)) == q``. The sign of ``q`` is kept, so ``w < 0`` gives
        ``θ/2 > π/2``. For ``q = [-1, 0, 0, 0]`` the axis is undefined and x is chosen.
    """
    return _log_unit(check_quaternion(q))[0]


def _log_unit(qq: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`quat_log` of checked unit quaternions, and ``|xyz|`` (zero only at ``±1``)."""
    w = qq[..., 0]
    xyz = qq[..., 1:]
    s = _norm3(xyz)
    half = np.arctan2(s, w)
    # For unit q, s = sin(half); away from zero the measured s is the better denominator, and
    # s == 0 there only at the single point -1, handled below.
    ratio = np.where(
        half < _TAYLOR_THRESHOLD,
        _x_over_sin_taylor(half),
        half / np.where(s > _TINY_SIN, s, 1.0),
    )
    v: FloatArray = xyz * ratio[..., np.newaxis]
    near_minus_one = (s > 0.0) & (s <= _TINY_SIN) & (half >= _TAYLOR_THRESHOLD)
    if near_minus_one.any():
        # Within a subnormal of -1 half/s overflows: take the axis from x, y, z scaled up first.
        a = xyz[near_minus_one]
        a = a / np.max(np.abs(a), axis=-1, keepdims=True)
        a /= np.linalg.norm(a, axis=-1, keepdims=True)
        v[near_minus_one] = a * half[near_minus_one][:, np.newaxis]
    minus_one = (s == 0.0) & (w < 0.0)
    if minus_one.any():
        # exp(π·axis) = -1 for every unit axis; any fixed choice keeps exp(log q) == q.
        v[minus_one] = [np.pi, 0.0, 0.0]
    return v, s


def quat_from_rotvec(r: npt.ArrayLike) -> FloatArray:
    """Unit quaternions from rotation vectors.

    Parameters
    ----------
    r : array-like, shape (..., 3)
        Rotation vectors ``θ·axis`` in rad, any length.

    Returns
    -------
    q : array, shape (..., 4)
        ``[cos(θ/2), sin(θ/2)·axis]``. Not canonicalised: ``w < 0`` for ``π < θ < 3π``, so a
        continuous rotation vector gives a continuous quaternion and
        ``rotvec_from_quat(quat_from_rotvec(r), canonical=False) == r`` for ``|r| < 2π``.
    """
    rr = check_rotvec(r)
    return quat_exp(0.5 * rr)


def rotvec_from_quat(q: npt.ArrayLike, canonical: bool = True) -> FloatArray:
    """Rotation vectors from quaternions.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Quaternions ``[w, x, y, z]``; normalised first.
    canonical : bool
        Flip ``q`` to ``w ≥ 0`` first so that ``θ ∈ [0, π]``, the UR pendant's convention.
        With ``False`` the sign of ``q`` is kept and ``θ ∈ [0, 2π)`` (up to rounding right
        next to ``-1``, where θ may round to 2π or an ulp past it): a hemisphere-continuous
        quaternion sequence (see :func:`quat_hemisphere_continuous`) then gives a continuous
        rotation vector through θ = π, where the canonical form jumps from ``π·n`` to ``-π·n``.

    Returns
    -------
    r : array, shape (..., 3)
        Rotation vectors ``θ·axis`` in rad. ``q = [-1, 0, 0, 0]`` (θ = 2π) gives zero.
    """
    qq = check_quaternion(q)
    if canonical:
        qq = np.where(qq[..., :1] < 0.0, -qq, qq)
    v, s = _log_unit(qq)
    r: FloatArray = 2.0 * v
    # θ = 2π lies outside [0, 2π); the rotation is the identity (x, y, z all zero: s == 0).
    r[s == 0.0] = 0.0
    return r


# -- Unchecked kernels on one rotation, plain floats ---------------------------------------------
# A simulation tick turns one pose a few times: numpy's per-call overhead and the checks above
# cost ~20 µs a call on a 3- or 4-vector, against ~1 µs for the same arithmetic on floats. These
# follow the checked functions step for step (same branches and thresholds; the tests compare
# them) and check nothing: the caller passes finite numbers.

Vec3 = tuple[float, float, float]
Quat4 = tuple[float, float, float, float]


def unchecked_quat_from_rotvec(rx: float, ry: float, rz: float) -> Quat4:
    """:func:`quat_from_rotvec` of one finite rotation vector, rad: ``(w, x, y, z)``."""
    vx, vy, vz = 0.5 * rx, 0.5 * ry, 0.5 * rz
    h = math.hypot(vx, vy, vz)
    if h < _TAYLOR_THRESHOLD:
        h2 = h * h
        sin_over_h = 1.0 - h2 / 6.0 + h2 * h2 / 120.0
    else:
        sin_over_h = math.sin(h) / h
    return math.cos(h), vx * sin_over_h, vy * sin_over_h, vz * sin_over_h


def unchecked_rotvec_from_quat(
    w: float, x: float, y: float, z: float, canonical: bool = True
) -> Vec3:
    """:func:`rotvec_from_quat` of one finite, non-zero quaternion ``[w, x, y, z]``, rad."""
    sq = w * w + x * x + y * y + z * z
    if not 1e-280 < sq < 1e280:
        # Norms at the ends of the float range: the checked function scales first.
        r = rotvec_from_quat(np.array([w, x, y, z]), canonical)
        return float(r[0]), float(r[1]), float(r[2])
    n = math.sqrt(sq)
    w, x, y, z = w / n, x / n, y / n, z / n
    if canonical and w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.hypot(x, y, z)
    if s == 0.0:
        return 0.0, 0.0, 0.0  # the identity, or -1 (θ = 2π): zero either way
    half = math.atan2(s, w)
    if half < _TAYLOR_THRESHOLD:
        h2 = half * half
        ratio = 1.0 + h2 / 6.0 + 7.0 * h2 * h2 / 360.0
    elif s > _TINY_SIN:
        ratio = half / s
    else:
        # Within a subnormal of -1: the checked function rescales the axis first.
        r = rotvec_from_quat(np.array([w, x, y, z]), canonical=False)
        return float(r[0]), float(r[1]), float(r[2])
    return 2.0 * (x * ratio), 2.0 * (y * ratio), 2.0 * (z * ratio)


def unchecked_quat_multiply(a: Quat4, b: Quat4) -> Quat4:
    """:func:`quat_multiply` of two quaternions ``(w, x, y, z)``: ``a ⊗ b``."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def unchecked_canonical_rotvec(rx: float, ry: float, rz: float) -> Vec3:
    """The canonical rotation vector (θ ≤ π) of the same rotation, rad, as
    ``rotvec_from_quat(quat_from_rotvec(r))``."""
    return unchecked_rotvec_from_quat(*unchecked_quat_from_rotvec(rx, ry, rz))


def matrix_from_quat(q: npt.ArrayLike) -> FloatArray:
    """Rotation matrices from quaternions.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Quaternions ``[w, x, y, z]``; normalised first.

    Returns
    -------
    R : array, shape (..., 3, 3)
        Active rotation matrices (tool axes as columns, in the base frame).
    """
    qq = check_quaternion(q)
    w, x, y, z = qq[..., 0], qq[..., 1], qq[..., 2], qq[..., 3]
    R = np.empty((*qq.shape[:-1], 3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[..., 0, 1] = 2.0 * (x * y - z * w)
    R[..., 0, 2] = 2.0 * (x * z + y * w)
    R[..., 1, 0] = 2.0 * (x * y + z * w)
    R[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[..., 1, 2] = 2.0 * (y * z - x * w)
    R[..., 2, 0] = 2.0 * (x * z - y * w)
    R[..., 2, 1] = 2.0 * (y * z + x * w)
    R[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def quat_from_matrix(R: npt.ArrayLike, tolerance: float = 1e-6) -> FloatArray:
    """Unit quaternions from rotation matrices (Shepperd's method).

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)
        Rotation matrices, checked with :func:`check_matrix`.
    tolerance : float
        Passed to :func:`check_matrix`.

    Returns
    -------
    q : array, shape (..., 4)
        Unit quaternions with ``w ≥ 0``.

    Notes
    -----
    Each of ``4w² = 1 + tr R``, ``4x² = 1 + R00 - R11 - R22`` and so on gives one component
    from the diagonal; the largest of the four is at least 1/4, so taking its square root and
    dividing the off-diagonal sums by it never loses precision, including at 180° where
    ``w = 0`` and the trace formula alone fails.
    """
    RR = check_matrix(R, tolerance)
    batch = RR.shape[:-2]
    Rf = RR.reshape(-1, 3, 3)
    d0, d1, d2 = Rf[:, 0, 0], Rf[:, 1, 1], Rf[:, 2, 2]
    # Skew (difference) and symmetric (sum) parts of the off-diagonal entries.
    a = Rf[:, 2, 1] - Rf[:, 1, 2]
    b = Rf[:, 0, 2] - Rf[:, 2, 0]
    c = Rf[:, 1, 0] - Rf[:, 0, 1]
    xy = Rf[:, 0, 1] + Rf[:, 1, 0]
    xz = Rf[:, 0, 2] + Rf[:, 2, 0]
    yz = Rf[:, 1, 2] + Rf[:, 2, 1]
    four_squares = np.stack(
        [1.0 + d0 + d1 + d2, 1.0 + d0 - d1 - d2, 1.0 - d0 + d1 - d2, 1.0 - d0 - d1 + d2],
        axis=-1,
    )
    case = np.argmax(four_squares, axis=-1)
    # The four sum to 4, so the largest, t² = 4·(component)², is ≥ 1 and never near zero.
    t2 = four_squares[np.arange(len(case)), case]
    q = np.empty((len(case), 4))
    m = case == 0
    q[m] = np.stack([t2[m], a[m], b[m], c[m]], axis=-1)
    m = case == 1
    q[m] = np.stack([a[m], t2[m], xy[m], xz[m]], axis=-1)
    m = case == 2
    q[m] = np.stack([b[m], xy[m], t2[m], yz[m]], axis=-1)
    m = case == 3
    q[m] = np.stack([c[m], xz[m], yz[m], t2[m]], axis=-1)
    # Each row is 2t times the quaternion; normalising removes that scale and also absorbs a
    # matrix that is orthonormal only to within the tolerance.
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[:, :1] < 0.0, -q, q)
    out: FloatArray = q.reshape((*batch, 4))
    return out


def matrix_from_rotvec(r: npt.ArrayLike) -> FloatArray:
    """Rotation matrices from rotation vectors.

    Parameters
    ----------
    r : array-like, shape (..., 3)
        Rotation vectors ``θ·axis`` in rad.

    Returns
    -------
    R : array, shape (..., 3, 3)
    """
    return matrix_from_quat(quat_from_rotvec(r))


def rotvec_from_matrix(R: npt.ArrayLike, tolerance: float = 1e-6) -> FloatArray:
    """Rotation vectors from rotation matrices.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)
        Rotation matrices, checked with :func:`check_matrix`.
    tolerance : float
        Passed to :func:`check_matrix`.

    Returns
    -------
    r : array, shape (..., 3)
        Rotation vectors with ``θ ∈ [0, π]``. At exactly θ = π, ``r`` and ``-r`` are the same
        rotation and either may be returned.
    """
    return rotvec_from_quat(quat_from_matrix(R, tolerance), canonical=True)


def rpy_from_rotvec(r: npt.ArrayLike) -> FloatArray:
    """Roll, pitch, yaw (rad) from rotation vectors, as the UR pendant shows them beside the
    rotation vector: ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` about the base's fixed axes.

    Parameters
    ----------
    r : array-like, shape (..., 3)
        Rotation vectors ``θ·axis`` in rad.

    Returns
    -------
    rpy : array, shape (..., 3)
        ``[roll, pitch, yaw]``, roll and yaw in (-π, π], pitch in [-π/2, π/2]; at pitch ±π/2
        yaw is 0 and roll carries the turn.
    """
    v = check_rotvec(r)
    flat = v.reshape(-1, 3)
    if flat.shape[0] == 0:
        return np.zeros(v.shape, dtype=np.float64)
    # scipy's "xyz" (lower case) is extrinsic: x first, then y, then z, about fixed axes. At
    # pitch ±π/2 (tool axis horizontal) roll and yaw turn about one axis: scipy then sets yaw
    # to 0 and says so in a warning, which is the convention wanted here, not a fault.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Gimbal lock detected", UserWarning)
        rpy = Rotation.from_rotvec(flat).as_euler("xyz")
    return np.asarray(rpy, dtype=np.float64).reshape(v.shape)


def quat_multiply(q1: npt.ArrayLike, q2: npt.ArrayLike) -> FloatArray:
    """Hamilton product ``q1 ⊗ q2`` (apply ``q2`` first, then ``q1``).

    Parameters
    ----------
    q1, q2 : array-like, shape (..., 4)
        Quaternions ``[w, x, y, z]``, broadcast against each other; not normalised.

    Returns
    -------
    q : array, shape (..., 4)
    """
    a = check_quaternion(q1, unit=False)
    b = check_quaternion(q2, unit=False)
    w1, x1, y1, z1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    q: FloatArray = np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )
    return q


def quat_conjugate(q: npt.ArrayLike) -> FloatArray:
    """Quaternion conjugates ``[w, -x, -y, -z]``.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Quaternions; not normalised.

    Returns
    -------
    q_conj : array, shape (..., 4)
    """
    qq = check_quaternion(q, unit=False)
    out: FloatArray = qq * np.array([1.0, -1.0, -1.0, -1.0])
    return out


def quat_inverse(q: npt.ArrayLike) -> FloatArray:
    """Quaternion inverses ``q* / |q|²`` (the conjugate for unit quaternions).

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Non-zero quaternions; not normalised.

    Returns
    -------
    q_inv : array, shape (..., 4)
        ``q ⊗ q_inv = q_inv ⊗ q = [1, 0, 0, 0]``.

    Raises
    ------
    ValueError
        As :func:`check_quaternion`, including for a zero quaternion.
    """
    qq = check_quaternion(q, unit=False)
    # Validates non-zero norm with the same message as everywhere else.
    check_quaternion(qq)
    norm2 = np.sum(qq * qq, axis=-1, keepdims=True)
    out: FloatArray = quat_conjugate(qq) / norm2
    return out


def quat_slerp(q0: npt.ArrayLike, q1: npt.ArrayLike, t: npt.ArrayLike) -> FloatArray:
    """Spherical linear interpolation between unit quaternions, without a hemisphere flip.

    Parameters
    ----------
    q0, q1 : array-like, shape (..., 4)
        Start and end quaternions; normalised first. Used as given: if ``dot(q0, q1) < 0`` the
        path is the long way round (rotation angle > π). SQUAD needs this raw form; callers
        that want the short path make the pair hemisphere-continuous first.
    t : array-like, shape (...)
        Interpolation parameter, 0 at ``q0`` and 1 at ``q1``; broadcast against the leading
        dimensions of ``q0`` and ``q1`` (``t[..., None]`` against ``(..., 4)``), so ``q0, q1``
        of shape (m, 4) go with ``t`` of shape (m,), and a single pair with ``t`` of shape (k,).

    Returns
    -------
    q : array, shape (..., 4)
        ``q0 (q0⁻¹ q1)^t``: unit quaternions moving at constant angular speed along the great
        circle from ``q0`` to ``q1``.

    Notes
    -----
    For ``q0 ≈ q1`` the result is normalised lerp, which equals slerp to rounding. For
    ``q0 = -q1`` (the same rotation, reached the long way) every great circle qualifies and
    a fixed one is chosen; close to that the problem is ill-conditioned.
    """
    a = check_quaternion(q0)
    b = check_quaternion(q1)
    tt = np.asarray(t, dtype=np.float64)
    _check_finite(tt, "t")
    tc = tt[..., np.newaxis]
    try:
        np.broadcast_shapes(a.shape, b.shape, tc.shape)
    except ValueError:
        raise ValueError(
            f"cannot broadcast q0 shape {a.shape}, q1 shape {b.shape} and t shape {tt.shape} "
            "(t broadcasts against the leading dimensions of q0 and q1)"
        ) from None
    # 4-D angle between q0 and q1, accurate over the whole of [0, π] (arccos of the dot is not).
    omega = 2.0 * np.arctan2(
        np.linalg.norm(b - a, axis=-1, keepdims=True),
        np.linalg.norm(b + a, axis=-1, keepdims=True),
    )
    sin_omega = np.sin(omega)
    near = omega < _SLERP_LERP_THRESHOLD
    antipodal = (omega > 0.5 * np.pi) & (sin_omega < _SLERP_ANTIPODAL_SIN)
    general = ~(near | antipodal)

    safe_sin = np.where(general, sin_omega, 1.0)
    slerp = (np.sin((1.0 - tc) * omega) * a + np.sin(tc * omega) * b) / safe_sin

    lerp = (1.0 - tc) * a + tc * b
    lerp_norm = np.linalg.norm(lerp, axis=-1, keepdims=True)
    lerp = lerp / np.where(near, lerp_norm, 1.0)

    # A quaternion orthogonal to q0 in 4-D (q0 ⊗ [0, 1, 0, 0]) fixes a deterministic circle.
    perpendicular = np.stack([-a[..., 1], a[..., 0], -a[..., 3], a[..., 2]], axis=-1)
    around = np.cos(np.pi * tc) * a + np.sin(np.pi * tc) * perpendicular

    q: FloatArray = np.where(general, slerp, np.where(near, lerp, around))
    return q


def quat_hemisphere_continuous(qs: npt.ArrayLike) -> FloatArray:
    """Flip quaternion signs along a sequence so that neighbours lie in the same hemisphere.

    Parameters
    ----------
    qs : array-like, shape (n, 4) or (..., n, 4)
        Quaternion sequence along the second-last axis; magnitudes are not changed.

    Returns
    -------
    qs : array, shape (n, 4) or (..., n, 4)
        A new array with ``qs[i]`` or ``-qs[i]`` such that ``dot(qs[i], qs[i-1]) ≥ 0`` for
        every ``i ≥ 1``; ``qs[0]`` is kept. Each flip is relative to the already-flipped
        predecessor.

    Raises
    ------
    ValueError
        If the shape is not (..., n, 4) or a value is not finite.
    """
    q = check_quaternion(qs, unit=False)
    if q.ndim < 2:
        raise ValueError(f"quaternion sequence must have shape (n, 4), got shape {q.shape}")
    dots = np.sum(q[..., 1:, :] * q[..., :-1, :], axis=-1)
    step: FloatArray = np.where(dots < 0.0, -1.0, 1.0)
    # Flipping q[i-1] flips its dot with q[i] too, so the signs accumulate as a product.
    sign = np.concatenate([np.ones((*q.shape[:-2], 1)), np.cumprod(step, axis=-1)], axis=-1)
    out: FloatArray = q * sign[..., np.newaxis]
    return out


def quat_angle_between(q0: npt.ArrayLike, q1: npt.ArrayLike) -> FloatArray:
    """Rotation angle between orientations.

    Parameters
    ----------
    q0, q1 : array-like, shape (..., 4)
        Quaternions, broadcast against each other; normalised first. The sign of either is
        irrelevant.

    Returns
    -------
    theta : array, shape (...)
        Angle in rad in [0, π] of the rotation ``q0⁻¹ ⊗ q1``; a 0-d array for single
        quaternions. Uses ``2·atan2(|v|, |w|)``, accurate for small angles too.
    """
    a = check_quaternion(q0)
    b = check_quaternion(q1)
    d = quat_multiply(quat_conjugate(a), b)
    theta: FloatArray = np.asarray(
        2.0 * np.arctan2(_norm3(d[..., 1:]), np.abs(d[..., 0])),
        dtype=np.float64,
    )
    return theta


def tool_axis_from_quat(q: npt.ArrayLike) -> FloatArray:
    """Tool z axis in the base frame: the third column of the rotation matrix.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Tool orientations ``[w, x, y, z]`` in the base frame; normalised first.

    Returns
    -------
    z : array, shape (..., 3)
        Unit vectors.
    """
    qq = check_quaternion(q)
    w, x, y, z = qq[..., 0], qq[..., 1], qq[..., 2], qq[..., 3]
    axis: FloatArray = np.stack(
        [2.0 * (x * z + y * w), 2.0 * (y * z - x * w), 1.0 - 2.0 * (x * x + y * y)], axis=-1
    )
    return axis


def _unit_vectors(v: npt.ArrayLike, name: str) -> FloatArray:
    vv = _check_last_dim(v, 3, name, "(..., 3)")
    index = _first_zero_row(vv)
    if index is not None:
        raise ValueError(f"{name} must be non-zero, got {vv[index]}{_at(index, vv.shape)}")
    return _normalise_rows(vv)


def quat_from_two_vectors(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Minimal rotation taking direction ``a`` to direction ``b``.

    Parameters
    ----------
    a, b : array-like, shape (..., 3)
        Non-zero vectors, broadcast against each other; only their directions matter.

    Returns
    -------
    q : array, shape (..., 4)
        Unit quaternions with ``w ≥ 0`` and rotation angle equal to the angle between ``a``
        and ``b``, about ``a × b``. For antiparallel vectors the axis is ``a`` crossed with the
        coordinate axis least aligned with it, normalised.

    Raises
    ------
    ValueError
        If a shape is not (..., 3), a value is not finite, or a vector is zero.
    """
    ua = _unit_vectors(a, "vector a")
    ub = _unit_vectors(b, "vector b")
    ua, ub = np.broadcast_arrays(ua, ub)
    theta = 2.0 * np.arctan2(np.linalg.norm(ub - ua, axis=-1), np.linalg.norm(ub + ua, axis=-1))
    half = 0.5 * theta
    cross = np.cross(ua, ub)
    q = np.empty((*ua.shape[:-1], 4))
    q[..., 0] = np.cos(half)

    # Up to 90°, |a × b| = sin θ and sin(θ/2)/sin θ = 1/(2 cos(θ/2)), with no division by |a × b|
    # (which vanishes for parallel vectors).
    acute = theta <= 0.5 * np.pi
    q[..., 1:] = cross / (2.0 * np.where(acute, q[..., 0], 1.0))[..., np.newaxis]

    # Beyond 90° only the direction of a × b is used. Rounding leaves it slightly out of the
    # plane normal to a; projecting back matters because a rotation by nearly π about an axis
    # that is ε off normal moves a by 2ε away from -a.
    axis = cross - np.sum(cross * ua, axis=-1, keepdims=True) * ua
    # Only numerically antiparallel vectors leave no axis at all (parallel ones took the branch
    # above); then any normal works, and a × e_k with e_k least aligned with a has norm ≥ 0.8.
    fallback = np.cross(ua, np.eye(3)[np.argmin(np.abs(ua), axis=-1)])
    use_fallback = acute | np.all(axis == 0.0, axis=-1)
    axis = _normalise_rows(np.where(use_fallback[..., np.newaxis], fallback, axis))
    obtuse_xyz = np.sin(half)[..., np.newaxis] * axis
    q[..., 1:] = np.where(acute[..., np.newaxis], q[..., 1:], obtuse_xyz)

    return _normalise_rows(q)


def pq_from_ur_pose_mm(pose_mm: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Position and quaternion from UR poses in millimetres.

    Parameters
    ----------
    pose_mm : array-like, shape (..., 6)
        ``[x, y, z, rx, ry, rz]``: position in mm, rotation vector in rad (the UR pendant's
        and the paper's table format).

    Returns
    -------
    p : array, shape (..., 3)
        Positions in m.
    q : array, shape (..., 4)
        Unit quaternions ``[w, x, y, z]``, ``w < 0`` where ``|r| > π``.

    Raises
    ------
    ValueError
        If the shape is not (..., 6) or a value is not finite.
    """
    pose = _check_last_dim(pose_mm, 6, "UR pose", "(..., 6) [x, y, z (mm), rx, ry, rz (rad)]")
    p: FloatArray = pose[..., :3] / MM_PER_M
    return p, quat_from_rotvec(pose[..., 3:])


def ur_pose_mm_from_pq(p_m: npt.ArrayLike, q: npt.ArrayLike, canonical: bool = True) -> FloatArray:
    """UR poses in millimetres from position and quaternion.

    Parameters
    ----------
    p_m : array-like, shape (..., 3)
        Positions in m.
    q : array-like, shape (..., 4)
        Quaternions ``[w, x, y, z]``; normalised first. Leading dimensions broadcast against
        those of ``p_m``.
    canonical : bool
        Passed to :func:`rotvec_from_quat`: ``True`` gives ``|r| ≤ π`` as the pendant shows it.

    Returns
    -------
    pose_mm : array, shape (..., 6)
        ``[x, y, z, rx, ry, rz]``: position in mm, rotation vector in rad.

    Raises
    ------
    ValueError
        If a shape is wrong, a value is not finite, or the leading dimensions do not broadcast.
    """
    p = _check_last_dim(p_m, 3, "position", "(..., 3)")
    qq = check_quaternion(q)
    r = rotvec_from_quat(qq, canonical=canonical)
    try:
        batch = np.broadcast_shapes(p.shape[:-1], r.shape[:-1])
    except ValueError:
        raise ValueError(
            f"cannot broadcast position shape {p.shape} against quaternion shape {qq.shape}"
        ) from None
    pose = np.empty((*batch, 6))
    pose[..., :3] = p * MM_PER_M
    pose[..., 3:] = r
    return pose
