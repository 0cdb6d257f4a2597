"""Force controllers along the tool axis: the paper's baselines, ABBIFC, Duan's, and polishcell's.

All controllers work on one axis, the tool axis, in a **depth** coordinate: positive is into
the surface (the paper's ``B`` points the other way, ``B = -x``). Each returns the commanded
offset ``e = x_t - x_d`` along the tool axis that the worker adds to the planned pose.

One interface (polymetis-style): ``reset(sample_time_s, offset_m)`` then
``step(inp) -> offset_m`` every control tick, on plain floats — no numpy, no containers, no
exceptions in the cycle. A non-finite input latches ``faulted`` and returns the last good
offset (a hold); only ``reset`` clears it, so nothing resumes by itself.

Laws in the depth frame, with ``δF = F_d - F_m`` and semi-implicit Euler at ``T_s`` (eq. 28):

- ``ConstantImpedance`` (eq. 15): ``M ë + C ė + K e = δF`` (``damping="relative"``, on
  ``Ḃ_t - Ḃ_d``), or ``M ë + C (ė + ẋ_d) + K e = δF`` (``"absolute"``, on ``Ḃ_t`` alone). The
  paper does not say which its baseline was.
- ``Abbifc`` (eqs. 22–24, 29 as published): ``M ë + C (ė - ẋ_d) + K̂ e = δF`` — eq. 29's
  ``-C(Ḃ_t - 2Ḃ_d)`` is relative damping plus a push ``C ẋ_d``. Eq. 26 rearranged gives
  ``M ë + C (ė + ẋ_d) + K̂ e = δF`` instead (absolute damping): ``variant="eq26"``.
  ``K̂ = F_d K_e / (F_ref - 2 F_d)`` from eqs. 22–23, ``F_ref = K_e (x_d - x_s)`` the force at
  the reference, estimated as ``F_m - K_e e`` (the paper's ideal robot, ``B_a = B_t``).
- ``AdaptiveVariableImpedance`` (Duan et al. 2018): ``M ë + (C + ΔC) ė = δF``,
  ``ΔC = C Φ / (ė + ε)``, ``Φ_k = Φ_{k-1} + σ (F_m - F_d)_{k-1} / C``.
- ``PolishcellController``: see its docstring.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from functools import partial
from typing import Literal, Protocol

from core.profile import positive_number_error
from core.validation import Issue


class AxisInput:
    """What a controller reads each tick; one instance is reused (no allocation per tick).

    Attributes
    ----------
    force_measured_n : float
        Contact force along the tool axis, compressive positive, gravity-compensated (N).
    force_desired_n : float
        Desired contact force this tick (N), ramps included.
    ref_velocity_m_per_s : float
        ``ẋ_d``: rate of the planned reference along the tool axis, depth positive (m/s).
    actual_offset_m : float
        ``x_a - x_d``: the robot's actual TCP offset from the reference along the axis (m).
    """

    __slots__ = ("actual_offset_m", "force_desired_n", "force_measured_n", "ref_velocity_m_per_s")

    def __init__(
        self,
        force_measured_n: float = 0.0,
        force_desired_n: float = 0.0,
        ref_velocity_m_per_s: float = 0.0,
        actual_offset_m: float = 0.0,
    ) -> None:
        self.force_measured_n = force_measured_n
        self.force_desired_n = force_desired_n
        self.ref_velocity_m_per_s = ref_velocity_m_per_s
        self.actual_offset_m = actual_offset_m


class ForceController(Protocol):
    """The interface every controller implements."""

    name: str
    faulted: bool
    fault_reason: str

    def reset(self, sample_time_s: float, offset_m: float = 0.0) -> None: ...

    def step(self, inp: AxisInput) -> float: ...


def _finite(inp: AxisInput) -> bool:
    return (
        math.isfinite(inp.force_measured_n)
        and math.isfinite(inp.force_desired_n)
        and math.isfinite(inp.ref_velocity_m_per_s)
        and math.isfinite(inp.actual_offset_m)
    )


def _check_reset(sample_time_s: float, offset_m: float) -> None:
    """``reset`` runs before a job, not in the cycle: bad arguments raise."""
    if not (math.isfinite(sample_time_s) and sample_time_s > 0):
        raise ValueError(
            Issue("sample_time_s", f"must be positive and finite (got {sample_time_s})")
        )
    if not math.isfinite(offset_m):
        raise ValueError(Issue("offset_m", f"must be finite (got {offset_m})"))


class _Admittance:
    """Shared state and integration: offset ``e``, its rate ``v``, fault latch."""

    name = "admittance"

    def __init__(self) -> None:
        self.faulted = False
        self.fault_reason = ""
        self.dt = 0.002
        self.e = 0.0
        self.v = 0.0

    def reset(self, sample_time_s: float, offset_m: float = 0.0) -> None:
        _check_reset(sample_time_s, offset_m)
        self.dt = sample_time_s
        self.e = offset_m
        self.v = 0.0
        self.faulted = False
        self.fault_reason = ""
        self._reset_extra()

    def _reset_extra(self) -> None:
        """Controller-specific state."""

    def _fault(self, reason: str) -> float:
        if not self.faulted:
            self.faulted = True
            self.fault_reason = reason
        self.v = 0.0
        return self.e

    def _integrate(self, accel: float) -> float:
        """Semi-implicit Euler (eq. 28); a non-finite result faults instead of leaving."""
        v = self.v + accel * self.dt
        e = self.e + v * self.dt
        if not (math.isfinite(v) and math.isfinite(e)):
            return self._fault("controller state became non-finite")
        self.v = v
        self.e = e
        return e


def _check_gains(**gains: float) -> None:
    for name, value in gains.items():
        if not math.isfinite(value) or value < 0:
            raise ValueError(Issue(name, f"must be finite and ≥ 0 (got {value})"))


def _check_positive(**params: float) -> None:
    for name, value in params.items():
        message = positive_number_error(name, value)
        if message is not None:
            raise ValueError(message)


class ConstantImpedance(_Admittance):
    """The paper's baseline, eq. 15, with fixed ``M_r, C_r, K_r``.

    Parameters
    ----------
    mass_kg, damping_n_s_per_m, stiffness_n_per_m : float
        ``M_r > 0``, ``C_r ≥ 0``, ``K_r ≥ 0``.
    damping : {"relative", "absolute"}
        Damping on ``ė = ẋ_t - ẋ_d`` or on the commanded rate ``ẋ_t`` alone.
    """

    def __init__(
        self,
        mass_kg: float = 1.0,
        damping_n_s_per_m: float = 40.0,
        stiffness_n_per_m: float = 0.0,
        damping: Literal["relative", "absolute"] = "relative",
    ) -> None:
        super().__init__()
        _check_gains(damping_n_s_per_m=damping_n_s_per_m, stiffness_n_per_m=stiffness_n_per_m)
        _check_positive(mass_kg=mass_kg)
        if damping not in ("relative", "absolute"):
            raise ValueError(
                Issue("damping", f"must be 'relative' or 'absolute' (got {damping!r})")
            )
        self.m = mass_kg
        self.c = damping_n_s_per_m
        self.k = stiffness_n_per_m
        self.absolute = damping == "absolute"
        self.name = f"constant-{damping}"

    def step(self, inp: AxisInput) -> float:
        if self.faulted:
            return self.e
        if not _finite(inp):
            return self._fault("non-finite controller input")
        rate = self.v + inp.ref_velocity_m_per_s if self.absolute else self.v
        df = inp.force_desired_n - inp.force_measured_n
        return self._integrate((df - self.c * rate - self.k * self.e) / self.m)


class Abbifc(_Admittance):
    """ABBIFC as published: eq. 29 with the adaptive stiffness of eqs. 22–24.

    ``K̂ = F_d K_e / (F_ref - 2 F_d)`` crosses zero at ``F_ref = 2 F_d`` and is negative below
    it. Guarded here: where the denominator is below ``denominator_floor_n`` (or negative) the
    stiffness is 0 (pure damping, the baseline's ``K_r = 0``); elsewhere it is clipped to
    ``[0, stiffness_max_n_per_m]``. ``K_e`` is the recipe's nominal stiffness: the paper assumes
    it known.

    Parameters
    ----------
    variant : {"eq29", "eq26"}
        The published law (eq. 29: damping ``C (ė - ẋ_d)``) or eq. 26 rearranged
        (``C (ė + ẋ_d)``): the two disagree in the corrector's sign.
    """

    def __init__(
        self,
        mass_kg: float = 1.0,
        damping_n_s_per_m: float = 40.0,
        ke_nominal_n_per_m: float = 5000.0,
        stiffness_max_n_per_m: float = 20000.0,
        denominator_floor_n: float = 0.5,
        variant: Literal["eq29", "eq26"] = "eq29",
    ) -> None:
        super().__init__()
        _check_gains(
            damping_n_s_per_m=damping_n_s_per_m,
            stiffness_max_n_per_m=stiffness_max_n_per_m,
            denominator_floor_n=denominator_floor_n,
        )
        _check_positive(mass_kg=mass_kg, ke_nominal_n_per_m=ke_nominal_n_per_m)
        if variant not in ("eq29", "eq26"):
            raise ValueError(Issue("variant", f"must be 'eq29' or 'eq26' (got {variant!r})"))
        self.m = mass_kg
        self.c = damping_n_s_per_m
        self.ke = ke_nominal_n_per_m
        self.k_max = stiffness_max_n_per_m
        self.floor = denominator_floor_n
        self.sign = -1.0 if variant == "eq29" else 1.0
        self.name = "abbifc" if variant == "eq29" else "abbifc-eq26"
        self.k_hat = 0.0

    def _reset_extra(self) -> None:
        self.k_hat = 0.0

    def adaptive_stiffness(self, force_measured_n: float, force_desired_n: float) -> float:
        """``K̂`` for this tick (eqs. 22–24, guarded and bounded), N/m."""
        f_ref = force_measured_n - self.ke * self.e
        den = f_ref - 2.0 * force_desired_n
        if den <= self.floor:
            return 0.0
        return min(force_desired_n * self.ke / den, self.k_max) if force_desired_n > 0 else 0.0

    def step(self, inp: AxisInput) -> float:
        if self.faulted:
            return self.e
        if not _finite(inp):
            return self._fault("non-finite controller input")
        self.k_hat = self.adaptive_stiffness(inp.force_measured_n, inp.force_desired_n)
        df = inp.force_desired_n - inp.force_measured_n
        rate = self.v + self.sign * inp.ref_velocity_m_per_s
        return self._integrate((df - self.c * rate - self.k_hat * self.e) / self.m)


class AdaptiveVariableImpedance(_Admittance):
    """Duan et al. (2018): damping adapted from the integrated force error, ``K = 0``.

    ``ΔC ė = C Φ ė / (ė + ε)`` acts like integral action while the tool moves and fades as
    ``ė → 0``. Guards: ``ε`` takes the sign of ``ė`` so the denominator never crosses zero,
    and ``C + ΔC`` is kept at or above ``min_damping_ratio · C`` (negative damping would be
    unstable by itself).
    """

    def __init__(
        self,
        mass_kg: float = 1.0,
        damping_n_s_per_m: float = 60.0,
        sigma: float = 0.02,
        epsilon_m_per_s: float = 1e-4,
        min_damping_ratio: float = 0.1,
    ) -> None:
        super().__init__()
        _check_gains(sigma=sigma, min_damping_ratio=min_damping_ratio)
        _check_positive(
            mass_kg=mass_kg, damping_n_s_per_m=damping_n_s_per_m, epsilon_m_per_s=epsilon_m_per_s
        )
        self.m = mass_kg
        self.c = damping_n_s_per_m
        self.sigma = sigma
        self.eps = epsilon_m_per_s
        self.c_min = min_damping_ratio * damping_n_s_per_m
        self.name = "adaptive"
        self.phi = 0.0
        self.prev_error_n = 0.0

    def _reset_extra(self) -> None:
        self.phi = 0.0
        self.prev_error_n = 0.0

    def step(self, inp: AxisInput) -> float:
        if self.faulted:
            return self.e
        if not _finite(inp):
            return self._fault("non-finite controller input")
        # Φ(t) = Φ(t-λ) + σ (f_e - f_d)(t-λ) / b, with λ one sample.
        self.phi += self.sigma * self.prev_error_n / self.c
        self.prev_error_n = inp.force_measured_n - inp.force_desired_n
        den = self.v + (self.eps if self.v >= 0 else -self.eps)
        c_total = max(self.c + self.c * self.phi / den, self.c_min)
        df = inp.force_desired_n - inp.force_measured_n
        return self._integrate((df - c_total * self.v) / self.m)


@dataclass(frozen=True)
class PolishcellGains:
    """Parameters of :class:`PolishcellController` (SI units).

    Attributes
    ----------
    bandwidth_rad_s : float
        Rate at which the commanded offset converges on its target.
    ke_min_n_per_m, ke_max_n_per_m : float
        The range the environment stiffness is known to lie in (the recipe's); the estimate
        starts at the maximum, the safe side.
    ke_margin : float
        The stiffness used is the estimate times this (≥ 1): it keeps ``K̂ > K_e / 2`` with room.
    delay_s : float
        The robot's command-to-motion delay the target is predicted over.
    surface_filter_hz : float
        Bandwidth of the critically damped observer that estimates the surface's position and
        rate along the axis (noise against lag).
    max_rate_m_per_s : float
        Bound on the commanded offset rate: 50 mm/s, a fifth of a UR's jog limit, enough for
        a soft part compressed by centimetres along a turning axis (20 mm/s was not, at
        500 N/m and 50 N); on a stiff part the rate stays small because it scales with the
        force error over K̂.
    """

    bandwidth_rad_s: float = 12.0
    ke_min_n_per_m: float = 500.0
    ke_max_n_per_m: float = 20000.0
    ke_margin: float = 1.2
    delay_s: float = 0.034
    surface_filter_hz: float = 0.5
    max_rate_m_per_s: float = 0.05

    def validate(self) -> list[str]:
        errors = []
        for name in (
            "bandwidth_rad_s",
            "ke_min_n_per_m",
            "ke_max_n_per_m",
            "surface_filter_hz",
            "max_rate_m_per_s",
        ):
            message = positive_number_error(name, getattr(self, name))
            if message is not None:
                errors.append(message)
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            errors.append(Issue("delay_s", f"must be ≥ 0 (got {self.delay_s})"))
        if not (math.isfinite(self.ke_margin) and self.ke_margin >= 1):
            errors.append(Issue("ke_margin", f"must be ≥ 1 (got {self.ke_margin})"))
        if not errors and self.ke_min_n_per_m > self.ke_max_n_per_m:
            errors.append(
                Issue(
                    "ke_min_n_per_m",
                    f"{self.ke_min_n_per_m:g} is above ke_max_n_per_m {self.ke_max_n_per_m:g}",
                )
            )
        return errors


class PolishcellController:
    """polishcell's default: target-offset control with the environment estimated online.

    The force and the robot's actual position along the axis are both measured, so the
    surface's position along the axis is observable: ``ŝ = e_a - F_m / K̂``. The offset that
    would give the desired force when the present command takes effect is
    ``e* = ŝ + v̂_s τ + F_d / K̂`` (``v̂_s`` the surface's rate along the axis, ``τ`` the robot's
    delay), and the command moves towards it with feed-forward:
    ``ė = ω (e* - e) + v̂_s + Ḟ_d / K̂``.

    Why: with ``K̂ = K_e`` the estimate ``ŝ`` is the surface itself, independent of the robot,
    so the loop ``ė = ω (e* - e)`` contains no delay at all — the robot's 34 ms no longer limit
    the gain. With ``r = K_e / K̂ ≠ 1`` the delayed robot feeds back with gain ``1 - r``:
    ``ė = ω ((1 - r) e_a + r s + F_d/K̂ - e)``; since ``|ω / (jω' + ω)| ≤ 1`` the loop is stable
    for any delay and any ω while ``|1 - r| < 1`` (small gain), i.e. ``K̂ > K_e / 2``. Past
    ``r = 2`` it is negative feedback with gain ``r - 1``, stable while the delay margin lasts:
    with ω = 12 rad/s behind a UR servo (34 ms + 10 ms) up to ``r ≈ 4`` (tested). At rest
    ``F = F_d`` whatever ``K̂`` is. Feeding ``v̂_s`` and ``Ḟ_d`` forward removes the steady error a
    moving surface (``C·v`` for an impedance law) or a force ramp would leave.

    ``K̂`` starts at the top of the known range (``r ≤ 1``, stable but slow on soft parts) and
    is identified from the contact itself: least squares of ``F = K e_a + b`` over the ramp-up,
    accepted once its standard error is below 10 %; the value used is the estimate times
    ``ke_margin``, within range.
    Contact loss (``F_m ≤ 0``) makes ``e*`` lie ``F_d/K̂`` beyond the actual position, so the
    tool is pushed back onto the surface at the bounded rate.
    """

    name = "polishcell"

    def __init__(self, gains: PolishcellGains | None = None) -> None:
        self.gains = gains or PolishcellGains()
        errors = self.gains.validate()
        if errors:
            # One issue as itself: a caller reads its field and reason.
            raise ValueError(errors[0] if len(errors) == 1 else "; ".join(errors))
        self.faulted = False
        self.fault_reason = ""
        self.dt = 0.002
        self.e = 0.0
        self.ke_hat = self.gains.ke_max_n_per_m
        self.s_hat = 0.0
        self.s_obs = 0.0
        self.v_s = 0.0
        self.fd_prev = 0.0
        self._started = False
        self._init_rls()

    def _init_rls(self) -> None:
        # Least squares of F = K·e_a + b (e_a in mm) over the ramp-up: the sums of the normal
        # equations, plain floats.
        self._n = 0
        self._n_ticks = 0  # the first tick has no desired-force rate yet
        self._arrived = False
        self._sxx = self._sx = self._s1 = self._sxf = self._sf = self._sff = 0.0

    def reset(self, sample_time_s: float, offset_m: float = 0.0) -> None:
        _check_reset(sample_time_s, offset_m)
        self.dt = sample_time_s
        self.e = offset_m
        self.ke_hat = self.gains.ke_max_n_per_m
        self.s_hat = offset_m
        self.s_obs = offset_m
        self.v_s = 0.0
        self.fd_prev = 0.0
        self._started = False
        self.faulted = False
        self.fault_reason = ""
        self._init_rls()

    def _update_stiffness(self, e_a: float, force_n: float, fd: float, fd_rate: float) -> None:
        g = self.gains
        self._n_ticks += 1
        # Only the ramp-up, until the desired force stops rising and the force has reached 90 %
        # of it, makes the depth move for a reason the model knows: later the offset drifts
        # with the surface at a constant force and would read as a softer part. A surface
        # drifting during the ramp-up biases the estimate by (drift)/(F_d/K_e); the loop
        # tolerates K̂ down to about K_e/4 (see the class docstring), so that bias is survivable
        # where a drift term in the fit is not (it is confounded with the stiffness whenever
        # the depth grows steadily).
        if self._n_ticks > 1 and fd_rate <= 0.0 and force_n >= 0.9 * fd:
            self._arrived = True
        if self._arrived or force_n < 0.1 * max(fd, 1e-9):
            return
        x = e_a * 1e3
        self._sxx += x * x
        self._sx += x
        self._s1 += 1.0
        self._sxf += x * force_n
        self._sf += force_n
        self._sff += force_n * force_n
        self._n += 1
        if self._n < 50:
            return
        det = self._sxx * self._s1 - self._sx * self._sx
        if not (math.isfinite(det) and det > 0):
            return
        slope = (self._sxf * self._s1 - self._sx * self._sf) / det  # N/mm
        intercept = (self._sxx * self._sf - self._sx * self._sxf) / det
        # Trust the slope only once its standard error is below 10 %: early in the ramp the
        # force is a few noise widths and the slope can come out anywhere.
        sse = self._sff - slope * self._sxf - intercept * self._sf
        var_slope = max(sse, 0.0) / (self._n - 2) * self._s1 / det
        if not (math.isfinite(slope) and slope > 0 and var_slope < (0.1 * slope) ** 2):
            return
        self.ke_hat = min(max(slope * 1e3 * g.ke_margin, g.ke_min_n_per_m), g.ke_max_n_per_m)

    def step(self, inp: AxisInput) -> float:
        if self.faulted:
            return self.e
        f = inp.force_measured_n
        fd = inp.force_desired_n
        e_a = inp.actual_offset_m
        isfinite = math.isfinite
        if not (
            isfinite(f) and isfinite(fd) and isfinite(inp.ref_velocity_m_per_s) and isfinite(e_a)
        ):
            self.faulted = True
            self.fault_reason = "non-finite controller input"
            return self.e
        g = self.gains
        if not self._started:
            self.fd_prev = fd
            self.s_obs = e_a - max(f, 0.0) / self.ke_hat
            self._started = True
        fd_rate = (fd - self.fd_prev) / self.dt
        self.fd_prev = fd
        self._update_stiffness(e_a, f, fd, fd_rate)
        k = self.ke_hat
        s_new = e_a - max(f, 0.0) / k
        # A critically damped tracking observer (position, rate) on ŝ: a differentiated ŝ
        # would carry the force noise divided by Ts straight into the feed-forward. Out of
        # firm contact the surface is not observable (ŝ would follow the tool itself), so the
        # observer restarts from ŝ and forgets its rate.
        if f > 0.2 * fd and f > 0.0:
            w = 2.0 * math.pi * g.surface_filter_hz
            innov = s_new - self.s_obs
            self.s_obs += (self.v_s + 2.0 * w * innov) * self.dt
            self.v_s += w * w * innov * self.dt
        else:
            self.s_obs = s_new
            self.v_s = 0.0
        self.s_hat = s_new
        target = s_new + self.v_s * g.delay_s + fd / k
        rate = g.bandwidth_rad_s * (target - self.e) + self.v_s + fd_rate / k
        rate = min(max(rate, -g.max_rate_m_per_s), g.max_rate_m_per_s)
        e = self.e + rate * self.dt
        if not math.isfinite(e):
            self.faulted = True
            self.fault_reason = "controller state became non-finite"
            return self.e
        self.e = e
        return e


def _polishcell(**gains: float) -> PolishcellController:
    return PolishcellController(PolishcellGains(**gains))


#: Every controller by name: a factory taking that controller's gains as keywords (none for
#: its defaults).
CONTROLLERS: dict[str, Callable[..., ForceController]] = {
    "constant-relative": partial(ConstantImpedance, damping="relative"),
    "constant-absolute": partial(ConstantImpedance, damping="absolute"),
    "abbifc": partial(Abbifc, variant="eq29"),
    "abbifc-eq26": partial(Abbifc, variant="eq26"),
    "adaptive": AdaptiveVariableImpedance,
    "polishcell": _polishcell,
}


def _gain_names(factory: Callable[..., ForceController]) -> tuple[str, ...]:
    if factory is _polishcell:
        return tuple(f.name for f in fields(PolishcellGains))
    fixed = factory.keywords if isinstance(factory, partial) else {}
    target = factory.func if isinstance(factory, partial) else factory
    return tuple(p for p in inspect.signature(target).parameters if p not in fixed)


#: The gains each factory in :data:`CONTROLLERS` accepts.
GAIN_NAMES: dict[str, tuple[str, ...]] = {n: _gain_names(f) for n, f in CONTROLLERS.items()}


def _default_gains(factory: Callable[..., ForceController]) -> dict[str, float]:
    if factory is _polishcell:
        defaults = {f.name: f.default for f in fields(PolishcellGains)}
    else:
        target = factory.func if isinstance(factory, partial) else factory
        defaults = {name: p.default for name, p in inspect.signature(target).parameters.items()}
    names = _gain_names(factory)
    return {
        name: float(value)
        for name, value in defaults.items()
        if name in names and isinstance(value, int | float) and not isinstance(value, bool)
    }


#: The default value of every numeric gain of each controller: a stored recipe completes its
#: gains with these, so a later change of a default cannot change what a used recipe does.
DEFAULT_GAINS: dict[str, dict[str, float]] = {n: _default_gains(f) for n, f in CONTROLLERS.items()}


def build_controller(name: str, gains: Mapping[str, float] | None = None) -> ForceController:
    """The controller ``name`` of :data:`CONTROLLERS` with ``gains`` (the others at their
    defaults): the one way a recipe, a scenario and the worker build one.

    Raises
    ------
    ValueError
        Its first argument an :class:`core.validation.Issue`: on ``controller`` for an unknown
        name, on the gain for an unknown or refused gain (the gain's own name).
    """
    factory = CONTROLLERS.get(name)
    if factory is None:
        raise ValueError(
            Issue("controller", f"unknown controller {name!r} (one of {', '.join(CONTROLLERS)})")
        )
    given = dict(gains or {})
    unknown = [g for g in given if g not in GAIN_NAMES[name]]
    if unknown:
        raise ValueError(
            Issue(
                unknown[0],
                f"not a gain of {name} (its gains: {', '.join(GAIN_NAMES[name]) or 'none'})",
            )
        )
    try:
        return factory(**given)
    except ValueError as exc:
        raise ValueError(controller_issue(exc)) from None


def controller_issue(exc: ValueError) -> Issue:
    """The :class:`core.validation.Issue` a :func:`build_controller` error carries."""
    first = exc.args[0] if exc.args else str(exc)
    return first if isinstance(first, Issue) else Issue((), str(first))
