"""Material removal from height maps measured before and after polishing.

A height map is ``z[j, i]``, mm, the surface height at the grid node ``(x0 + i·dx, y0 + j·dy)``
(rows along y, columns along x) of a regular grid with spacings ``dx``, ``dy`` in mm. Height
is measured along the axis pointing *out of* the material, so removing material lowers ``z``.
The two maps must be registered, that is, on the same grid in the same frame: nothing here
levels, aligns or resamples them.

Formulas (the paper's eqs. 34–36, Wahballa et al. 2025, with their symbols mapped to names):

``depth_mm = before_mm - after_mm``
    The removed depth ``ΔZ_ij = z_initial,ij - z_final,ij`` at each node, mm.
``removed_volume_mm3 = Σ max(0, ΔZ_ij) · dx_mm · dy_mm``
    ``V_removed = Σ ΔV_ij`` (eqs. 34–35), mm³: each node stands for one ``dx × dy`` cell.
``net_volume_mm3 = Σ ΔZ_ij · dx_mm · dy_mm``
    Removed minus added, mm³.
``added_volume_mm3 = Σ max(0, -ΔZ_ij) · dx_mm · dy_mm``
    Where the surface rose, mm³ (``removed - added = net``).
``mrr_mm3_per_s = removed_volume_mm3 / time_s``
    ``MRR = V_removed / t`` (eq. 36), mm³/s, for a polishing time ``t`` in s.

Negative depth
--------------
A node where the surface is *higher* after polishing has not gained material, in polishing:
it is measurement noise, a registration error, or debris. Following the paper, the removed
volume and hence the MRR count only the positive depths. That clipping is biased upwards
under noise: with no removal at all and zero-mean noise of SD ``σ`` in ``ΔZ``, the removed
volume is about ``σ / √(2π)`` times the area. The net volume is unbiased, and its gap to the
removed volume (the added volume) shows how much the clipping contributed: both are reported.

No I/O here, only numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "Removal",
    "added_volume_mm3",
    "check_height_map",
    "check_positive",
    "depth_map_mm",
    "mrr_mm3_per_s",
    "net_volume_mm3",
    "removal",
    "removed_volume_mm3",
]


# -- checks ---------------------------------------------------------------------------------


def check_height_map(z_mm: npt.ArrayLike, name: str = "z_mm") -> FloatArray:
    """Check a height map: shape (ny, nx) with at least one node, finite, mm.

    Raises
    ------
    ValueError
        Naming ``name``: not numbers, not two-dimensional, empty, or a non-finite value (with
        its index ``[j, i]``).
    """
    try:
        z = np.asarray(z_mm, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be numbers: {e}") from None
    if z.ndim != 2:
        raise ValueError(f"{name} must have shape (ny, nx), got {z.shape}")
    if z.size == 0:
        raise ValueError(f"{name} must have at least one node, got shape {z.shape}")
    bad = ~np.isfinite(z)
    if bad.any():
        j, i = (int(k) for k in np.argwhere(bad)[0])
        raise ValueError(f"{name}[{j}, {i}] must be finite, got {z[j, i]}")
    return z


def check_positive(value: object, name: str) -> float:
    """Check a finite number > 0 (a spacing in mm, a time in s).

    Raises
    ------
    ValueError
        Naming ``name``: not a real number, not finite, or not > 0.
    """
    x = _number(value, name)
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {x}")
    return x


def _number(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


def _check_volume(value: object, name: str) -> float:
    x = _number(value, name)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    return x


# -- the formulas ---------------------------------------------------------------------------


def depth_map_mm(before_mm: npt.ArrayLike, after_mm: npt.ArrayLike) -> FloatArray:
    """The removed depth ``ΔZ = before - after`` at each node, shape (ny, nx), mm.

    Raises
    ------
    ValueError
        From :func:`check_height_map`, or if the maps' shapes differ.
    """
    before = check_height_map(before_mm, "before_mm")
    after = check_height_map(after_mm, "after_mm")
    if before.shape != after.shape:
        raise ValueError(
            f"after_mm has shape {after.shape} but before_mm has {before.shape}: the maps must "
            "be on the same grid"
        )
    out: FloatArray = before - after
    return out


def _cell_mm2(dx_mm: float, dy_mm: float) -> float:
    return check_positive(dx_mm, "dx_mm") * check_positive(dy_mm, "dy_mm")


def removed_volume_mm3(depth_mm: npt.ArrayLike, dx_mm: float, dy_mm: float) -> float:
    """``Σ max(0, ΔZ) · dx · dy``, mm³ (eqs. 34–35): the positive depths only.

    Parameters
    ----------
    depth_mm : array-like, shape (ny, nx)
        ``ΔZ``, mm (:func:`depth_map_mm`).
    dx_mm, dy_mm : float
        Grid spacings, mm, > 0.

    Raises
    ------
    ValueError
        From :func:`check_height_map` (naming ``depth_mm``) or :func:`check_positive`.
    """
    dz = check_height_map(depth_mm, "depth_mm")
    return float(np.sum(np.maximum(dz, 0.0))) * _cell_mm2(dx_mm, dy_mm)


def added_volume_mm3(depth_mm: npt.ArrayLike, dx_mm: float, dy_mm: float) -> float:
    """``Σ max(0, -ΔZ) · dx · dy``, mm³: where the surface is higher after. Raises as
    :func:`removed_volume_mm3`."""
    dz = check_height_map(depth_mm, "depth_mm")
    return float(np.sum(np.maximum(-dz, 0.0))) * _cell_mm2(dx_mm, dy_mm)


def net_volume_mm3(depth_mm: npt.ArrayLike, dx_mm: float, dy_mm: float) -> float:
    """``Σ ΔZ · dx · dy``, mm³: removed minus added. Raises as :func:`removed_volume_mm3`."""
    dz = check_height_map(depth_mm, "depth_mm")
    return float(np.sum(dz)) * _cell_mm2(dx_mm, dy_mm)


def mrr_mm3_per_s(volume_mm3: float, time_s: float) -> float:
    """Material removal rate ``volume / time``, mm³/s (eq. 36).

    Parameters
    ----------
    volume_mm3 : float
        The removed volume (or the net one, which may be negative), mm³, finite.
    time_s : float
        The polishing time over the measured area, s, > 0.

    Raises
    ------
    ValueError
        A volume that is not a finite number, or a time that is not > 0.
    """
    return _check_volume(volume_mm3, "volume_mm3") / check_positive(time_s, "time_s")


# -- all at once ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Removal:
    """Material removed between two height maps (the module docstring defines each value).

    Attributes
    ----------
    depth_mm : array, shape (ny, nx)
        ``ΔZ = before - after``, mm, read-only.
    dx_mm, dy_mm : float
        Grid spacings, mm.
    area_mm2 : float
        ``nx · ny · dx · dy``, mm²: the area the nodes stand for.
    removed_volume_mm3, added_volume_mm3, net_volume_mm3 : float
        mm³.
    mean_depth_mm : float
        Mean of ``ΔZ`` over the nodes, signed (``net_volume_mm3 / area_mm2``), mm.
    max_depth_mm : float
        Largest ``ΔZ``, mm (negative if the surface rose everywhere).
    time_s : float or None
        Polishing time, s, if given.
    mrr_mm3_per_s : float or None
        ``removed_volume_mm3 / time_s``, mm³/s; None without a time.

    Equality is identity (arrays have no single truth value).
    """

    depth_mm: FloatArray
    dx_mm: float
    dy_mm: float
    area_mm2: float
    removed_volume_mm3: float
    added_volume_mm3: float
    net_volume_mm3: float
    mean_depth_mm: float
    max_depth_mm: float
    time_s: float | None
    mrr_mm3_per_s: float | None


def removal(
    before_mm: npt.ArrayLike,
    after_mm: npt.ArrayLike,
    dx_mm: float,
    dy_mm: float,
    time_s: float | None = None,
) -> Removal:
    """Depth map, volumes, mean and max depth and (with a time) the MRR of one polish.

    Parameters
    ----------
    before_mm, after_mm : array-like, shape (ny, nx)
        Registered height maps before and after polishing, mm (``z[j, i]`` at
        ``(x0 + i·dx, y0 + j·dy)``).
    dx_mm, dy_mm : float
        Grid spacings along x (columns) and y (rows), mm, > 0.
    time_s : float, optional
        Polishing time over the mapped area, s, > 0.

    Returns
    -------
    Removal

    Raises
    ------
    ValueError
        From :func:`depth_map_mm` and :func:`check_positive` (naming ``dx_mm``, ``dy_mm`` or
        ``time_s``).
    """
    dz = depth_map_mm(before_mm, after_mm)
    dx = check_positive(dx_mm, "dx_mm")
    dy = check_positive(dy_mm, "dy_mm")
    t = None if time_s is None else check_positive(time_s, "time_s")
    removed = removed_volume_mm3(dz, dx, dy)
    dz.flags.writeable = False
    return Removal(
        depth_mm=dz,
        dx_mm=dx,
        dy_mm=dy,
        area_mm2=dz.size * dx * dy,
        removed_volume_mm3=removed,
        added_volume_mm3=added_volume_mm3(dz, dx, dy),
        net_volume_mm3=net_volume_mm3(dz, dx, dy),
        mean_depth_mm=float(np.mean(dz)),
        max_depth_mm=float(np.max(dz)),
        time_s=t,
        mrr_mm3_per_s=None if t is None else mrr_mm3_per_s(removed, t),
    )
