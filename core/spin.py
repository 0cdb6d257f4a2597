"""The tool's spin about its axis, from the direction the path travels.

A point clicked on a surface fixes the tool axis (z into the surface) but not the spin about
it. The rule, in one place: tool x is the path's direction of travel at the point, projected
onto the tangent plane; y = z × x. The direction at a point is the step that arrives there
from the point before it, and at the first point the step that leaves it towards the second,
so the spin depends on the order of the points and on nothing else (not on the order they
were clicked in): reordering and then applying the rule gives the frames that clicking in the
new order would have given.

Plain functions on numpy arrays (pytransform3d style); positions in any one unit, the rule
only uses directions. Rotation matrices map tool to base coordinates (columns: tool axes).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = ["matrix_from_axis_and_travel", "respin_along_path", "travel_directions"]

#: Below this length (of a unit vector's projection) the travel is along the tool axis and
#: says nothing about the spin: the next fallback direction is used.
DEGENERATE = 1e-6

_BASE_X = np.array([1.0, 0.0, 0.0])
_BASE_Y = np.array([0.0, 1.0, 0.0])


def matrix_from_axis_and_travel(
    z_base: npt.ArrayLike, travel_base: npt.ArrayLike | None
) -> FloatArray:
    """The tool's rotation matrix for tool axis ``z_base`` (need not be unit) with tool x
    along ``travel_base`` projected onto the plane normal to z; without a usable travel
    (None, zero, or along z) base x projected instead, and base y where x is the axis."""
    z = np.asarray(z_base, dtype=np.float64)
    z = z / np.linalg.norm(z)
    candidates = [_BASE_X, _BASE_Y]
    if travel_base is not None:
        t = np.asarray(travel_base, dtype=np.float64)
        length = float(np.linalg.norm(t))
        if np.isfinite(length) and length > 0.0:
            candidates.insert(0, t / length)
    x = _BASE_X
    for c in candidates:
        projected = c - float(c @ z) * z
        length = float(np.linalg.norm(projected))
        if length > DEGENERATE:
            x = projected / length
            break
    return np.column_stack([x, np.cross(z, x), z])


def travel_directions(p: npt.ArrayLike) -> FloatArray:
    """The direction of travel at each of the points ``p`` (n, 3), not normalised: the step
    arriving at a point, and at the first the step leaving it; zeros for a single point."""
    pts = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    out = np.zeros_like(pts)
    if pts.shape[0] >= 2:
        steps = np.diff(pts, axis=0)
        out[1:] = steps
        out[0] = steps[0]
    return out


def respin_along_path(
    p: npt.ArrayLike, R_base_tcp: npt.ArrayLike, which: npt.ArrayLike | None = None
) -> FloatArray:
    """The frames ``R_base_tcp`` (n, 3, 3) with the spin of the points ``which`` (a boolean
    mask, default all) derived from the travel along ``p`` (n, 3); their tool axes (z) are
    kept (to rounding), the other points are returned unchanged."""
    pts = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    R = np.array(R_base_tcp, dtype=np.float64).reshape(-1, 3, 3)
    if R.shape[0] != pts.shape[0]:
        raise ValueError(f"p has {pts.shape[0]} points and R_base_tcp {R.shape[0]} frames")
    mask = (
        np.ones(pts.shape[0], dtype=bool)
        if which is None
        else np.asarray(which, dtype=bool).reshape(-1)
    )
    travel = travel_directions(pts)
    for i in np.flatnonzero(mask):
        R[i] = matrix_from_axis_and_travel(R[i, :, 2], travel[i])
    return R
