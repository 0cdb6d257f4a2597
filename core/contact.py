"""Contact with the workpiece: analytic surfaces, penetration along the tool axis, spring force.

Conventions (SI units, robot base frame):

- A surface is a height field ``z = h(x, y)`` in metres. The material fills ``z ≤ h``: the
  workpiece lies below its top surface, as the robot sees it from above. Normals point out of
  the material (``n_z > 0``).
- The tool axis is the tool z axis, a unit vector pointing *into* the surface (for a tool
  held above a horizontal workpiece, about ``(0, 0, -1)``).
- The *penetration* of a tool tip is its signed distance along the tool axis to the surface:
  positive when the tip is inside the material, negative when it is clear of it.
- The force controller works in a *depth* coordinate ``d`` along the tool axis, measured from a
  reference point on the planned path, positive into the surface: the tip is at
  ``p_ref + d·axis``. Moving the tip along its own axis changes the penetration one to one, so
  with ``d_s`` the depth at which the surface crosses the axis (:attr:`SurfaceAlongPath.depth_m`)
  the penetration is ``d - d_s``.
- The workpiece is a spring of stiffness ``K_e`` (N/m) and damping ``D_e`` (N·s/m) along the
  tool axis (:func:`spring_force`).

Surfaces are frozen dataclasses (:class:`FlatSurface`, :class:`SineSurface`,
:class:`RampSurface`, and the paper's three "modified sine" surfaces :class:`CurvedSurface`,
:class:`ComplexSurface`, :class:`CurvedComplexSurface`), each with ``validate() -> list[str]``
whose messages start with the field name. :data:`SURFACES` maps names to factories with
defaults; :func:`make_surface` builds one and validates it. :class:`TeachErrorSurface` turns a
taught (nominal) surface into the "true" one by a :class:`TeachError`.
"""

from __future__ import annotations

import bisect
import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Protocol, overload

import numpy as np
import numpy.typing as npt

from core.profile import positive_number_error
from core.validation import Issue

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "SURFACES",
    "ComplexSurface",
    "CurvedComplexSurface",
    "CurvedSurface",
    "FlatSurface",
    "FloatArray",
    "HeightField",
    "RampSurface",
    "SineSurface",
    "SurfaceAlongPath",
    "TeachError",
    "TeachErrorSurface",
    "check_axes",
    "check_positions",
    "make_surface",
    "normal_from_gradient",
    "penetration_along_axis",
    "spring_force",
]

#: Where the paper's taught paths lie (Tables 1–3: x ≈ −0.76 m, y from about +0.3 m to
#: −0.3 m): the modified-sine surfaces start here by default and run along −y.
PAPER_ORIGIN_XY_M = (-0.76, 0.30)
PAPER_DIRECTION_RAD = -math.pi / 2
#: Length of the paper's paths (its speed-profile example covers 0.6 m).
PAPER_LENGTH_M = 0.6

#: Newton on the penetration stops when the last step is this small.
PENETRATION_TOL_M = 1e-12
PENETRATION_MAX_ITERATIONS = 50

# Below this |axis · normal| the axis grazes the surface: the crossing is ill-conditioned (and
# undefined when parallel), so it is reported rather than returned as a huge number.
_MIN_AXIS_NORMAL_COSINE = 1e-9


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------


def _finite_error(name: str, value: object) -> str | None:
    """Why ``value`` is not a finite number (``"name: reason"``), or None if it is."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        return Issue(name, f"must be a number (got {value!r})")
    if not math.isfinite(value):
        return Issue(name, f"must be finite (got {value})")
    return None


def _pair_error(name: str, value: object, what: str = "(x, y) in m") -> str | None:
    """Why ``value`` is not a pair of finite numbers, or None if it is."""
    if not isinstance(value, tuple | list) or len(value) != 2:
        return Issue(name, f"must be a pair {what} (got {value!r})")
    for item in value:
        message = _finite_error(name, item)
        if message is not None:
            return message
    return None


def _collect(*messages: str | None) -> list[str]:
    return [m for m in messages if m is not None]


def _fraction_error(name: str, value: object, upper: float) -> str | None:
    message = _finite_error(name, value)
    if message is not None:
        return message
    assert isinstance(value, int | float | np.floating | np.integer)
    if not 0.0 <= value <= upper:
        return Issue(name, f"must be in [0, {upper:g}] (got {value:g})")
    return None


def _check_rows3(v: npt.ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 1:
        a = a[np.newaxis, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (m, 3) or (3,), got {np.shape(v)}")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"{name}[{k}] is not finite: {a[k]}")
    return a


def check_positions(p: npt.ArrayLike, name: str = "p_base_m") -> FloatArray:
    """Check points in metres, shape (m, 3) or (3,); returns shape (m, 3).

    Raises
    ------
    ValueError
        Naming the shape or the first row that is not finite.
    """
    return _check_rows3(p, name)


def check_axes(axis: npt.ArrayLike, name: str = "axis_base") -> FloatArray:
    """Check direction vectors, shape (m, 3) or (3,), and normalise them; returns shape (m, 3).

    Raises
    ------
    ValueError
        Naming the shape, the first row that is not finite, or the first zero row.
    """
    a = _check_rows3(axis, name)
    norm = np.linalg.norm(a, axis=1)
    zero = norm == 0.0
    if zero.any():
        raise ValueError(f"{name}[{int(np.argmax(zero))}] must be non-zero, got {a[zero][0]}")
    out: FloatArray = a / norm[:, np.newaxis]
    return out


# --------------------------------------------------------------------------------------------
# Surfaces
# --------------------------------------------------------------------------------------------


class HeightField(Protocol):
    """A surface ``z = h(x, y)`` in the base frame; the material fills ``z ≤ h``.

    ``x_m`` and ``y_m`` are broadcast against each other; the shapes below are for inputs of
    shape (m,).
    """

    def height(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        """``h`` in m, shape (m,)."""
        ...

    def gradient(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        """``(∂h/∂x, ∂h/∂y)`` (dimensionless), shape (m, 2)."""
        ...

    def normal(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        """Unit normal pointing out of the material, shape (m, 3)."""
        ...

    def validate(self) -> list[str]:
        """One message per bad field, each starting with the field name; empty when valid."""
        ...


def normal_from_gradient(gradient: npt.ArrayLike) -> FloatArray:
    """Unit normal ``(-h_x, -h_y, 1) / √(1 + h_x² + h_y²)`` of a height field.

    Parameters
    ----------
    gradient : array-like, shape (..., 2)
        ``(∂h/∂x, ∂h/∂y)``.

    Returns
    -------
    n : array, shape (..., 3)
        Pointing out of the material (``n_z > 0``).
    """
    g = np.asarray(gradient, dtype=np.float64)
    n = np.stack([-g[..., 0], -g[..., 1], np.ones(g.shape[:-1])], axis=-1)
    out: FloatArray = n / np.sqrt(1.0 + g[..., 0] ** 2 + g[..., 1] ** 2)[..., np.newaxis]
    return out


def _xy(x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    x, y = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
    return x, y


class _Surface:
    """Shared by the surfaces: the normal follows from the gradient."""

    def gradient(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        raise NotImplementedError

    def normal(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        return normal_from_gradient(self.gradient(x_m, y_m))


class _AlongDirection(_Surface):
    """A surface that varies along one direction only: ``h = z0 + f(ξ)``, ``ξ`` the distance
    along ``direction_rad`` from ``origin_xy_m``."""

    z0_m: float
    direction_rad: float
    origin_xy_m: tuple[float, float]

    def _profile(self, xi_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``f(ξ)`` in m and ``df/dξ``."""
        raise NotImplementedError

    def _xi(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        x, y = _xy(x_m, y_m)
        c, s = math.cos(self.direction_rad), math.sin(self.direction_rad)
        out: FloatArray = (x - self.origin_xy_m[0]) * c + (y - self.origin_xy_m[1]) * s
        return out

    def height(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        f, _ = self._profile(self._xi(x_m, y_m))
        out: FloatArray = self.z0_m + f
        return out

    def gradient(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        _, df = self._profile(self._xi(x_m, y_m))
        c, s = math.cos(self.direction_rad), math.sin(self.direction_rad)
        return np.stack([df * c, df * s], axis=-1)

    def _placement_errors(self) -> list[str]:
        return _collect(
            _finite_error("z0_m", self.z0_m),
            _finite_error("direction_rad", self.direction_rad),
            _pair_error("origin_xy_m", self.origin_xy_m),
        )


def _sine(
    xi_m: FloatArray, amplitude_m: float, wavelength_m: float, phase_rad: float
) -> tuple[FloatArray, FloatArray]:
    k = 2.0 * math.pi / wavelength_m
    arg = k * xi_m + phase_rad
    return amplitude_m * np.sin(arg), amplitude_m * k * np.cos(arg)


def _fillet(sigma: FloatArray, taper_fraction: float) -> tuple[FloatArray, FloatArray]:
    """Quintic Hermite on ``-τ ≤ σ ≤ τ`` from the ground (value, slope and curvature 0) to
    ``sin(πσ)`` (its value, slope and curvature at ``τ``), and its σ-derivative."""
    tau = taper_fraction
    width = 2.0 * tau
    # Clipped so that far-away points cannot overflow the powers; outside, the caller masks.
    u = np.clip((sigma + tau) / width, 0.0, 1.0)
    u2, u3 = u * u, u * u * u
    y1 = math.sin(math.pi * tau)
    d1 = width * math.pi * math.cos(math.pi * tau)
    c1 = -(width**2) * math.pi**2 * math.sin(math.pi * tau)
    # The three quintic Hermite basis functions that start flat at u = 0 and carry the value,
    # slope and curvature at u = 1.
    f = u3 * (y1 * (10.0 - 15.0 * u + 6.0 * u2) + d1 * (-4.0 + 7.0 * u - 3.0 * u2))
    f += u3 * c1 * 0.5 * (1.0 - 2.0 * u + u2)
    df = u2 * (y1 * (30.0 - 60.0 * u + 30.0 * u2) + d1 * (-12.0 + 28.0 * u - 15.0 * u2))
    df += u2 * c1 * 0.5 * (3.0 - 8.0 * u + 5.0 * u2)
    return f, df / width


def _bump(sigma: FloatArray, taper_fraction: float) -> tuple[FloatArray, FloatArray]:
    """The arch ``sin(πσ)`` on ``0 < σ < 1``, zero elsewhere, and its σ-derivative.

    The bare arch meets the ground with a kink of slope π (a step in the normal, hence in
    the planned tool axis). With ``taper_fraction = τ > 0`` a C2 quintic fillet of half-width
    ``τ`` replaces each kink (over ``-τ < σ < τ`` and ``1 - τ < σ < 1 + τ``), and the arch
    is exactly ``sin(πσ)`` in between. Its slope stays within that of the arch (``≤ π``);
    tapering by a window ``w(σ)·sin(πσ)`` instead would steepen the feet to about 5.
    """
    sin, dsin = np.sin(math.pi * sigma), math.pi * np.cos(math.pi * sigma)
    tau = taper_fraction
    if tau == 0.0:
        inside = (sigma > 0.0) & (sigma < 1.0)
        return np.where(inside, sin, 0.0), np.where(inside, dsin, 0.0)
    left = (sigma > -tau) & (sigma < tau)
    right = (sigma > 1.0 - tau) & (sigma < 1.0 + tau)
    middle = (sigma >= tau) & (sigma <= 1.0 - tau)
    fl, dfl = _fillet(sigma, tau)
    fr, dfr = _fillet(1.0 - sigma, tau)
    f = np.select([middle, left, right], [sin, fl, fr], 0.0)
    df = np.select([middle, left, right], [dsin, dfl, -dfr], 0.0)
    return f, df


@dataclass(frozen=True)
class FlatSurface(_Surface):
    """The plane ``z = z0_m``."""

    z0_m: float = 0.0

    def height(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        x, _ = _xy(x_m, y_m)
        return np.full(x.shape, float(self.z0_m))

    def gradient(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        x, _ = _xy(x_m, y_m)
        return np.zeros((*x.shape, 2))

    def validate(self) -> list[str]:
        return _collect(_finite_error("z0_m", self.z0_m))


@dataclass(frozen=True)
class SineSurface(_AlongDirection):
    """``z = z0 + A·sin(2π ξ / λ + φ)``, ``ξ`` the distance along ``direction_rad`` (from +x
    towards +y) from ``origin_xy_m``; constant across that direction."""

    z0_m: float = 0.0
    amplitude_m: float = 0.03
    wavelength_m: float = 0.3
    direction_rad: float = 0.0
    phase_rad: float = 0.0
    origin_xy_m: tuple[float, float] = (0.0, 0.0)

    def _profile(self, xi_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        return _sine(xi_m, self.amplitude_m, self.wavelength_m, self.phase_rad)

    def validate(self) -> list[str]:
        return self._placement_errors() + _collect(
            _finite_error("amplitude_m", self.amplitude_m),
            positive_number_error("wavelength_m", self.wavelength_m),
            _finite_error("phase_rad", self.phase_rad),
        )


@dataclass(frozen=True)
class RampSurface(_AlongDirection):
    """The inclined plane ``z = z0 + slope·ξ``; ``slope`` is rise over run (``tan`` of the
    incline), ``ξ`` the distance along ``direction_rad`` from ``origin_xy_m``."""

    z0_m: float = 0.0
    slope: float = 0.2
    direction_rad: float = 0.0
    origin_xy_m: tuple[float, float] = (0.0, 0.0)

    def _profile(self, xi_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.slope * xi_m, np.full(xi_m.shape, float(self.slope))

    def validate(self) -> list[str]:
        return self._placement_errors() + _collect(_finite_error("slope", self.slope))


@dataclass(frozen=True)
class CurvedSurface(_AlongDirection):
    """The paper's "curved" surface: one smooth arch ``z0 + A·sin(πσ)``, ``σ = ξ / L``.

    Flat (``z = z0``) before the start (``σ ≤ 0``) and after the end (``σ ≥ 1``) of the path,
    except that the kinks where the arch meets the flat are tapered by C2 fillets of
    half-width ``τ = taper_fraction`` (over ``|σ| < τ`` and ``|σ - 1| < τ``): the arch is
    exactly ``z0 + A·sin(πσ)`` between them, and no steeper than ``π·A/L`` anywhere.

    The paper does not define its surfaces; the defaults are sized like its Table 1 path (an
    arch of some 0.1 m rise over about 0.45 m) and placed where it lies
    (:data:`PAPER_ORIGIN_XY_M`, running along −y).

    Attributes
    ----------
    z0_m : float
        Height of the flat ground, m.
    amplitude_m : float
        Rise ``A`` of the arch, m (negative for a trough).
    length_m : float
        ``L``: the arch spans ``0 < ξ < L``, m.
    direction_rad : float
        Direction of ``ξ`` in the base xy plane, from +x towards +y.
    origin_xy_m : (float, float)
        Where ``ξ = 0``, m.
    taper_fraction : float
        Half-width of the end fillets over ``L``, in [0, 0.25]; 0 gives the bare ``sin(πσ)``
        with its kinks.
    """

    z0_m: float = 0.20
    amplitude_m: float = 0.08
    length_m: float = PAPER_LENGTH_M
    direction_rad: float = PAPER_DIRECTION_RAD
    origin_xy_m: tuple[float, float] = PAPER_ORIGIN_XY_M
    taper_fraction: float = 0.05

    def _profile(self, xi_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        f, df = _bump(xi_m / self.length_m, self.taper_fraction)
        return self.amplitude_m * f, (self.amplitude_m / self.length_m) * df

    def validate(self) -> list[str]:
        return self._placement_errors() + _collect(
            _finite_error("amplitude_m", self.amplitude_m),
            positive_number_error("length_m", self.length_m),
            _fraction_error("taper_fraction", self.taper_fraction, 0.25),
        )


@dataclass(frozen=True)
class ComplexSurface(_AlongDirection):
    """The paper's "complex" surface: two superposed sines along one direction,
    ``z0 + Σ_i A_i·sin(2π ξ / λ_i + φ_i)``.

    Defaults: a 40 mm sine of one path length (0.6 m) plus a 30 mm sine of 0.4 m, whose peaks
    drift against each other so that no two humps along the path look alike; the steepest
    slope is below 0.9 (42°). Placed like :class:`CurvedSurface`, at the height of the paper's
    Table 2 points (all near z = 54 mm, so they say nothing of the shape).

    Attributes
    ----------
    amplitudes_m : (float, float)
        ``A_1, A_2``, m.
    wavelengths_m : (float, float)
        ``λ_1, λ_2``, m, > 0.
    phases_rad : (float, float)
        ``φ_1, φ_2``.
    """

    z0_m: float = 0.055
    amplitudes_m: tuple[float, float] = (0.04, 0.03)
    wavelengths_m: tuple[float, float] = (PAPER_LENGTH_M, 0.4)
    phases_rad: tuple[float, float] = (0.0, 0.0)
    direction_rad: float = PAPER_DIRECTION_RAD
    origin_xy_m: tuple[float, float] = PAPER_ORIGIN_XY_M

    def _profile(self, xi_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        f1, df1 = _sine(xi_m, self.amplitudes_m[0], self.wavelengths_m[0], self.phases_rad[0])
        f2, df2 = _sine(xi_m, self.amplitudes_m[1], self.wavelengths_m[1], self.phases_rad[1])
        return f1 + f2, df1 + df2

    def validate(self) -> list[str]:
        messages = self._placement_errors()
        for name in ("amplitudes_m", "wavelengths_m", "phases_rad"):
            value = getattr(self, name)
            message = _pair_error(name, value, "of numbers")
            if message is not None:
                messages.append(message)
        if not messages:
            for i, wavelength in enumerate(self.wavelengths_m):
                message = positive_number_error(f"wavelengths_m[{i}]", wavelength)
                if message is not None:
                    messages.append(message)
        return messages


@dataclass(frozen=True)
class CurvedComplexSurface(_AlongDirection):
    """The paper's "curved–complex" surface: the arch of :class:`CurvedSurface` plus a ripple
    of smaller wavelength, ``z0 + A·sin(πσ) + A_r·sin(2π ξ / λ_r + φ_r)`` (ends tapered alike).

    The ripple runs over the whole surface, not only the arch. Defaults: a 60 mm arch over
    0.6 m and a 10 mm ripple of 0.15 m (steepest slope below 0.75, 37°), placed like
    :class:`CurvedSurface`. The paper's Table 3 path rises and dips by more (its heights span
    some 0.14 m over 0.39 m); raise ``amplitude_m`` and ``ripple_amplitude_m`` to match it.
    """

    z0_m: float = 0.25
    amplitude_m: float = 0.06
    length_m: float = PAPER_LENGTH_M
    ripple_amplitude_m: float = 0.01
    ripple_wavelength_m: float = 0.15
    ripple_phase_rad: float = 0.0
    direction_rad: float = PAPER_DIRECTION_RAD
    origin_xy_m: tuple[float, float] = PAPER_ORIGIN_XY_M
    taper_fraction: float = 0.05

    def _profile(self, xi_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        f, df = _bump(xi_m / self.length_m, self.taper_fraction)
        fr, dfr = _sine(
            xi_m, self.ripple_amplitude_m, self.ripple_wavelength_m, self.ripple_phase_rad
        )
        return self.amplitude_m * f + fr, (self.amplitude_m / self.length_m) * df + dfr

    def validate(self) -> list[str]:
        return self._placement_errors() + _collect(
            _finite_error("amplitude_m", self.amplitude_m),
            positive_number_error("length_m", self.length_m),
            _finite_error("ripple_amplitude_m", self.ripple_amplitude_m),
            positive_number_error("ripple_wavelength_m", self.ripple_wavelength_m),
            _finite_error("ripple_phase_rad", self.ripple_phase_rad),
            _fraction_error("taper_fraction", self.taper_fraction, 0.25),
        )


#: Surface factories by name; each called with no arguments gives the documented defaults.
SURFACES: dict[str, Callable[..., HeightField]] = {
    "flat": FlatSurface,
    "sine": SineSurface,
    "ramp": RampSurface,
    "curved": CurvedSurface,
    "complex": ComplexSurface,
    "curved-complex": CurvedComplexSurface,
}


def make_surface(name: str, **params: Any) -> HeightField:
    """Build the surface ``name`` of :data:`SURFACES` with ``params`` overriding its defaults.

    Raises
    ------
    ValueError
        For an unknown name or parameter, or with the surface's ``validate()`` messages
        joined by ``"; "``.
    """
    factory = SURFACES.get(name)
    if factory is None:
        raise ValueError(
            Issue("name", f"unknown surface {name!r}, expected one of {', '.join(SURFACES)}")
        )
    try:
        surface = factory(**params)
    except TypeError as exc:
        raise ValueError(Issue("params", f"{exc}")) from exc
    messages = surface.validate()
    if messages:
        raise ValueError("; ".join(messages))
    return surface


# --------------------------------------------------------------------------------------------
# Teach error
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TeachError:
    """How far the true surface is from the taught one, as a height added to it.

    ``Δh(x, y) = offset + tan(tilt)·ξ_t + A_w·sin(2π ξ_w / λ_w)``, where ``ξ_t`` is the distance
    along ``tilt_direction_rad`` from ``pivot_xy_m`` and ``ξ_w`` that along
    ``waviness_direction_rad``. Positive ``Δh`` puts the true surface higher (further out of
    the material, along base +z) than taught.

    The tilt shears the surface rather than rotating it (a rotated height field need not be a
    height field); the two agree to first order in the angle, and on a flat surface the true
    one is exactly the taught plane rotated by ``tilt_rad``.

    Attributes
    ----------
    offset_m : float
        Height error, m.
    tilt_rad : float
        Angle of the tilt plane, |tilt| < π/2; the true surface rises towards
        ``tilt_direction_rad``.
    tilt_direction_rad : float
        Direction in the base xy plane, from +x towards +y.
    waviness_amplitude_m, waviness_wavelength_m : float
        A sine error, m (wavelength > 0, used only when the amplitude is not zero).
    waviness_direction_rad : float
        Direction along which the waviness varies.
    pivot_xy_m : (float, float)
        Where the tilt adds no height (put it on the workpiece: a tilt about the base origin
        also lifts a workpiece 0.8 m away by 0.8 m × tan(tilt)).
    """

    offset_m: float = 0.0
    tilt_rad: float = 0.0
    tilt_direction_rad: float = 0.0
    waviness_amplitude_m: float = 0.0
    waviness_wavelength_m: float = 0.1
    waviness_direction_rad: float = 0.0
    pivot_xy_m: tuple[float, float] = (0.0, 0.0)

    def validate(self) -> list[str]:
        messages = _collect(
            _finite_error("offset_m", self.offset_m),
            _finite_error("tilt_rad", self.tilt_rad),
            _finite_error("tilt_direction_rad", self.tilt_direction_rad),
            _finite_error("waviness_amplitude_m", self.waviness_amplitude_m),
            positive_number_error("waviness_wavelength_m", self.waviness_wavelength_m),
            _finite_error("waviness_direction_rad", self.waviness_direction_rad),
            _pair_error("pivot_xy_m", self.pivot_xy_m),
        )
        if not any(m.startswith("tilt_rad") for m in messages) and abs(self.tilt_rad) >= (
            math.pi / 2
        ):
            messages.append(
                Issue("tilt_rad", f"must be less than π/2 in magnitude (got {self.tilt_rad:g})")
            )
        return messages

    def _coordinates(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        x, y = _xy(x_m, y_m)
        dx, dy = x - self.pivot_xy_m[0], y - self.pivot_xy_m[1]
        xi_t = dx * math.cos(self.tilt_direction_rad) + dy * math.sin(self.tilt_direction_rad)
        xi_w = dx * math.cos(self.waviness_direction_rad) + dy * math.sin(
            self.waviness_direction_rad
        )
        return xi_t, xi_w

    def height_error(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        """``Δh`` in m, shape (m,)."""
        xi_t, xi_w = self._coordinates(x_m, y_m)
        wave, _ = _sine(xi_w, self.waviness_amplitude_m, self.waviness_wavelength_m, 0.0)
        out: FloatArray = self.offset_m + math.tan(self.tilt_rad) * xi_t + wave
        return out

    def gradient_error(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        """``∇Δh``, shape (m, 2)."""
        _, xi_w = self._coordinates(x_m, y_m)
        _, dwave = _sine(xi_w, self.waviness_amplitude_m, self.waviness_wavelength_m, 0.0)
        slope = math.tan(self.tilt_rad)
        gx = slope * math.cos(self.tilt_direction_rad) + dwave * math.cos(
            self.waviness_direction_rad
        )
        gy = slope * math.sin(self.tilt_direction_rad) + dwave * math.sin(
            self.waviness_direction_rad
        )
        return np.stack([gx, gy], axis=-1)


@dataclass(frozen=True)
class TeachErrorSurface(_Surface):
    """The true surface: ``h_true = h_nominal + Δh`` of a :class:`TeachError`."""

    nominal: HeightField
    error: TeachError

    def height(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        out: FloatArray = self.nominal.height(x_m, y_m) + self.error.height_error(x_m, y_m)
        return out

    def gradient(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        out: FloatArray = self.nominal.gradient(x_m, y_m) + self.error.gradient_error(x_m, y_m)
        return out

    def validate(self) -> list[str]:
        return [f"nominal.{m}" for m in self.nominal.validate()] + [
            f"error.{m}" for m in self.error.validate()
        ]


# --------------------------------------------------------------------------------------------
# Penetration and force
# --------------------------------------------------------------------------------------------


def penetration_along_axis(
    surface: HeightField,
    p_base_m: npt.ArrayLike,
    axis_base: npt.ArrayLike,
    *,
    tol_m: float = PENETRATION_TOL_M,
    max_iterations: int = PENETRATION_MAX_ITERATIONS,
) -> FloatArray:
    """Signed distance along the tool axis from each tool tip to the surface.

    Newton's method on ``g(t) = h(p_xy + t·a_xy) - (p_z + t·a_z) = 0`` from ``t = 0``, all
    points at once; the penetration is ``-t``: the surface crossing lies behind a tip that is
    inside the material. The iteration stops when the last step is below ``tol_m`` for every
    point, which on smooth surfaces leaves an error far below it (the convergence is
    quadratic).

    Assumes the axis points into the material and is not parallel to the surface near the
    crossing (``g'(t) = ∇h·a_xy - a_z = -√(1 + |∇h|²)·(n·a)`` must stay away from 0), and that
    the tip is close to the surface compared with its radius of curvature, so that the
    crossing found is the one nearest the tip.

    Parameters
    ----------
    surface : HeightField
    p_base_m : array-like, shape (m, 3) or (3,)
        Tool tips in the base frame, m.
    axis_base : array-like, shape (m, 3) or (3,)
        Tool axes (tool z, into the surface) in the base frame; normalised first. One axis is
        broadcast to all tips.
    tol_m : float
        Stop when every Newton step is at most this, m.
    max_iterations : int

    Returns
    -------
    penetration_m : array, shape (m,)
        Positive inside the material, m.

    Raises
    ------
    ValueError
        On a bad shape or value, for an axis that points out of the material or grazes the
        surface (naming the first such row), or when Newton has not converged.
    """
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations}")
    p = check_positions(p_base_m, "p_base_m")
    a = check_axes(axis_base, "axis_base")
    try:
        p, a = np.broadcast_arrays(p, a)
    except ValueError:
        raise ValueError(
            Issue(
                "axis_base", f"{a.shape[0]} axes for {p.shape[0]} positions (give one or as many)"
            )
        ) from None
    t = np.zeros(p.shape[0])
    for _ in range(max_iterations):
        q = p + t[:, np.newaxis] * a
        g = surface.height(q[:, 0], q[:, 1]) - q[:, 2]
        grad = surface.gradient(q[:, 0], q[:, 1])
        dg = grad[:, 0] * a[:, 0] + grad[:, 1] * a[:, 1] - a[:, 2]
        # dg / √(1 + |∇h|²) is -(n·a): how squarely the axis meets the surface.
        cosine = dg / np.sqrt(1.0 + grad[:, 0] ** 2 + grad[:, 1] ** 2)
        bad = ~(cosine > _MIN_AXIS_NORMAL_COSINE)
        if bad.any():
            k = int(np.argmax(bad))
            how = (
                "points out of the material"
                if cosine[k] < -_MIN_AXIS_NORMAL_COSINE
                else "is (nearly) parallel to the surface"
            )
            raise ValueError(
                f"axis_base[{k}] {how} near p_base_m[{k}] (axis · normal = {-cosine[k]:.3g}); "
                "the tool axis must point into the material"
            )
        step = g / dg
        t -= step
        if np.all(np.abs(step) <= tol_m):
            out: FloatArray = -t
            return out
    worst = int(np.argmax(np.abs(step)))
    raise ValueError(
        f"p_base_m[{worst}]: penetration did not converge in {max_iterations} Newton steps "
        f"(last step {abs(step[worst]):.3g} m); is the tip far from the surface?"
    )


@overload
def spring_force(
    penetration_m: float,
    penetration_rate_m_per_s: float,
    ke_n_per_m: float,
    de_n_s_per_m: float = 0.0,
) -> float: ...


@overload
def spring_force(
    penetration_m: FloatArray,
    penetration_rate_m_per_s: FloatArray | float,
    ke_n_per_m: float,
    de_n_s_per_m: float = 0.0,
) -> FloatArray: ...


def spring_force(
    penetration_m: float | FloatArray,
    penetration_rate_m_per_s: float | FloatArray,
    ke_n_per_m: float,
    de_n_s_per_m: float = 0.0,
) -> float | FloatArray:
    """Contact force of the workpiece spring along the tool axis, N (pushing the tool out).

    ``F = K_e·pen + D_e·ṗen`` while ``pen > 0``, else 0, and never negative: the surface
    pushes, it cannot pull (a tool leaving fast would otherwise be held by the damper).

    Floats in give a float out without touching numpy (it runs every control tick); arrays
    (shape (m,)) give an array.

    Parameters
    ----------
    penetration_m : float or array, shape (m,)
        Penetration along the tool axis, m (positive inside the material).
    penetration_rate_m_per_s : float or array, shape (m,)
        Its time derivative, m/s.
    ke_n_per_m : float
        Stiffness ``K_e``, N/m.
    de_n_s_per_m : float
        Damping ``D_e``, N·s/m.
    """
    if isinstance(penetration_m, int | float) and isinstance(penetration_rate_m_per_s, int | float):
        if penetration_m <= 0.0:
            return 0.0
        force = ke_n_per_m * penetration_m + de_n_s_per_m * penetration_rate_m_per_s
        return float(force) if force > 0.0 else 0.0
    pen = np.asarray(penetration_m, dtype=np.float64)
    rate = np.asarray(penetration_rate_m_per_s, dtype=np.float64)
    f = np.where(pen > 0.0, ke_n_per_m * pen + de_n_s_per_m * rate, 0.0)
    out: FloatArray = np.maximum(f, 0.0)
    return out


# --------------------------------------------------------------------------------------------
# The surface seen along a planned path
# --------------------------------------------------------------------------------------------


def _import_trimesh() -> ModuleType:
    # import_module rather than an import statement: mypy --strict then passes whether or not
    # trimesh is installed, and trimesh stays an optional dependency of core.
    try:
        trimesh = importlib.import_module("trimesh")
        # trimesh's own ray casting does its broad phase with an r-tree.
        importlib.import_module("rtree")
    except ImportError as exc:
        raise ImportError(
            "SurfaceAlongPath.from_mesh needs trimesh and rtree: pip install trimesh rtree"
        ) from exc
    return trimesh


@dataclass(frozen=True, eq=False)
class SurfaceAlongPath:
    """Where the surface is along the tool axis, seen from each sample of a planned path.

    ``depth_m[k]`` is the depth coordinate of the surface from the reference pose ``k``: a tool
    tip at ``p_k + d·a_k`` (``d`` positive into the surface) has penetration ``d - depth_m[k]``.
    So ``depth_m > 0`` when the surface lies beyond the planned point (the reference is clear
    of the material) and ``< 0`` when the planned point is inside it; a tool on the reference
    touches a surface with ``depth_m = 0``. It is ``-penetration_along_axis(surface, p, a)``.

    Precomputed once per path so that a simulation step costs an interpolation, not a geometry
    query. Between samples the depth is interpolated linearly in time (the tool axis and the
    lateral position are the planned ones; the controller moves only along the axis); before
    the first and after the last sample it is held.

    Build with :meth:`from_surface` or :meth:`from_mesh`, from a trajectory's ``t_s``,
    ``p_base_m`` and ``tool_axis_base``.

    Attributes
    ----------
    t_s : array, shape (m,)
        Strictly increasing sample times, s.
    depth_m : array, shape (m,)
        Depth of the surface along the axis at each sample, m.
    """

    t_s: FloatArray
    depth_m: FloatArray
    _t_list: list[float] = field(init=False, repr=False)
    _d_list: list[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64)
        d = np.asarray(self.depth_m, dtype=np.float64)
        if t.ndim != 1 or t.shape[0] < 1:
            raise ValueError(f"t_s must have shape (m,) with m ≥ 1, got {t.shape}")
        if d.shape != t.shape:
            raise ValueError(f"depth_m must have the shape of t_s {t.shape}, got {d.shape}")
        for name, arr in (("t_s", t), ("depth_m", d)):
            bad = ~np.isfinite(arr)
            if bad.any():
                k = int(np.argmax(bad))
                raise ValueError(f"{name}[{k}] is not finite: {arr[k]}")
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            k = int(np.argmax(steps <= 0.0)) + 1
            raise ValueError(f"t_s must be strictly increasing, t_s[{k}] = {t[k]} ≤ {t[k - 1]}")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "depth_m", d)
        # Plain lists: the per-tick scalar look-up then runs in bisect without numpy scalars.
        object.__setattr__(self, "_t_list", t.tolist())
        object.__setattr__(self, "_d_list", d.tolist())

    @classmethod
    def from_surface(
        cls,
        surface: HeightField,
        t_s: npt.ArrayLike,
        p_base_m: npt.ArrayLike,
        axis_base: npt.ArrayLike,
    ) -> SurfaceAlongPath:
        """From an analytic surface.

        Parameters
        ----------
        surface : HeightField
            Validated first.
        t_s : array-like, shape (m,)
            Sample times, s.
        p_base_m : array-like, shape (m, 3)
            Planned (reference) tool positions, m.
        axis_base : array-like, shape (m, 3)
            Planned tool axes, into the surface.

        Raises
        ------
        ValueError
            With the surface's ``validate()`` messages, or from
            :func:`penetration_along_axis`, or for mismatched lengths.
        """
        messages = surface.validate()
        if messages:
            raise ValueError("; ".join(f"surface.{m}" for m in messages))
        t, p, a = _path_arrays(t_s, p_base_m, axis_base)
        return cls(t, -penetration_along_axis(surface, p, a))

    @classmethod
    def from_mesh(
        cls,
        mesh_vertices: npt.ArrayLike,
        mesh_faces: npt.ArrayLike,
        t_s: npt.ArrayLike,
        p_base_m: npt.ArrayLike,
        axis_base: npt.ArrayLike,
        *,
        back_off_m: float = 0.1,
        ray_spacing_m: float = 1e-3,
    ) -> SurfaceAlongPath:
        """From a triangle mesh of the workpiece, by trimesh's vectorised ray casting.

        Rays from ``p_k - back_off_m·a_k`` along ``a_k``; the first face hit is the surface.
        One ray every ``ray_spacing_m`` of path (and at both ends), linear in between: a
        500 Hz trajectory samples far more densely than any mesh is faceted. Only the faces
        whose bounding boxes meet the rays' box are indexed: building trimesh's ray index
        costs more than casting the rays (0.37 s of 0.46 s for 5,000 rays on 100,000 faces),
        and a path touches a narrow strip of the part. ``back_off_m`` must exceed the deepest
        any planned point lies inside the material (a ray that starts inside a closed mesh
        first hits its far side), and the mesh's faces need not be oriented. The depth is exact
        for the mesh, so it differs
        from the surface the mesh approximates by its discretisation error.

        Needs the optional packages ``trimesh`` and ``rtree`` (imported here only).

        Parameters
        ----------
        mesh_vertices : array-like, shape (V, 3)
            Vertices in the base frame, m.
        mesh_faces : array-like, shape (F, 3)
            Vertex indices of each triangle.
        t_s, p_base_m, axis_base
            As for :meth:`from_surface`.
        back_off_m : float
            How far behind each reference point the rays start, m; the rays are
            ``2·back_off_m`` long.
        ray_spacing_m : float
            Largest path distance between two rays, m.

        Raises
        ------
        ImportError
            If trimesh or rtree is not installed.
        ValueError
            For a bad shape or value, or naming the first sample whose ray misses the mesh.
        """
        message = positive_number_error("back_off_m", back_off_m)
        if message is not None:
            raise ValueError(message)
        vertices = check_positions(mesh_vertices, "mesh_vertices")
        faces = np.asarray(mesh_faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] < 1:
            raise ValueError(f"mesh_faces must have shape (F, 3) with F ≥ 1, got {faces.shape}")
        if not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"mesh_faces must hold integer vertex indices, got {faces.dtype}")
        if faces.min() < 0 or faces.max() >= vertices.shape[0]:
            raise ValueError(
                f"mesh_faces must index mesh_vertices (0 … {vertices.shape[0] - 1}), "
                f"got {faces.min()} … {faces.max()}"
            )
        message = positive_number_error("ray_spacing_m", ray_spacing_m)
        if message is not None:
            raise ValueError(message)
        t, p, a = _path_arrays(t_s, p_base_m, axis_base)
        trimesh = _import_trimesh()
        # Rays where the path has moved ray_spacing_m since the last one, and at both ends.
        travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        cells = np.floor(travelled / ray_spacing_m)
        keep = np.flatnonzero(np.diff(cells, prepend=-1.0) > 0)
        keep = np.union1d(keep, [0, t.shape[0] - 1])
        origins = p[keep] - back_off_m * a[keep]
        ends = p[keep] + back_off_m * a[keep]
        lo = np.minimum(origins, ends).min(axis=0)
        hi = np.maximum(origins, ends).max(axis=0)
        tri = vertices[faces]
        near = np.all((tri.max(axis=1) >= lo) & (tri.min(axis=1) <= hi), axis=1)
        depth_keep = np.full(keep.shape[0], np.nan)
        if near.any():
            # process=False: merging or dropping vertices would change nothing the rays see.
            mesh = trimesh.Trimesh(vertices=vertices, faces=faces[near], process=False)
            locations, index_ray, _ = mesh.ray.intersects_location(
                ray_origins=origins, ray_directions=a[keep], multiple_hits=False
            )
            locations = np.asarray(locations, dtype=np.float64).reshape(-1, 3)
            index_ray = np.asarray(index_ray, dtype=np.int64)
            along = np.einsum("ij,ij->i", locations - origins[index_ray], a[keep][index_ray])
            depth_keep[index_ray] = along - back_off_m
            # A hit beyond the rays' far end lies outside the faces indexed: not a hit.
            depth_keep[depth_keep > back_off_m] = np.nan
        missed = np.isnan(depth_keep)
        if missed.any():
            k = int(keep[int(np.argmax(missed))])
            raise ValueError(
                f"p_base_m[{k}]: the ray along axis_base[{k}] misses the mesh "
                f"({int(missed.sum())} of {keep.shape[0]} rays miss)"
            )
        depth = np.interp(np.arange(t.shape[0]), keep, depth_keep)
        return cls(t, depth)

    @overload
    def surface_offset_at(self, t_s: float) -> float: ...

    @overload
    def surface_offset_at(self, t_s: FloatArray) -> FloatArray: ...

    def surface_offset_at(self, t_s: float | FloatArray) -> float | FloatArray:
        """Depth of the surface along the axis at time ``t_s`` (float, or array shape (n,)), m.

        Linear in time between samples, held outside them.
        """
        if isinstance(t_s, int | float):
            ts, ds = self._t_list, self._d_list
            i = bisect.bisect_right(ts, t_s)
            if i == 0:
                return ds[0]
            if i == len(ts):
                return ds[-1]
            t0, t1 = ts[i - 1], ts[i]
            return ds[i - 1] + (ds[i] - ds[i - 1]) * ((t_s - t0) / (t1 - t0))
        out: FloatArray = np.interp(np.asarray(t_s, dtype=np.float64), self.t_s, self.depth_m)
        return out

    @overload
    def penetration_at(self, t_s: float, offset_m: float) -> float: ...

    @overload
    def penetration_at(self, t_s: FloatArray, offset_m: FloatArray | float) -> FloatArray: ...

    def penetration_at(
        self, t_s: float | FloatArray, offset_m: float | FloatArray
    ) -> float | FloatArray:
        """Penetration, m, of a tool at depth ``offset_m`` along the axis from the reference at
        time ``t_s``: ``offset_m - surface_offset_at(t_s)``."""
        if isinstance(t_s, int | float) and isinstance(offset_m, int | float):
            return offset_m - self.surface_offset_at(t_s)
        out: FloatArray = np.asarray(offset_m, dtype=np.float64) - self.surface_offset_at(
            np.asarray(t_s, dtype=np.float64)
        )
        return out


def _path_arrays(
    t_s: npt.ArrayLike, p_base_m: npt.ArrayLike, axis_base: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t_s must have shape (m,), got {t.shape}")
    p = check_positions(p_base_m, "p_base_m")
    a = check_axes(axis_base, "axis_base")
    if p.shape[0] != t.shape[0]:
        raise ValueError(Issue("p_base_m", f"{p.shape[0]} positions for {t.shape[0]} times"))
    if a.shape[0] != t.shape[0]:
        raise ValueError(Issue("axis_base", f"{a.shape[0]} axes for {t.shape[0]} times"))
    return t, p, a
