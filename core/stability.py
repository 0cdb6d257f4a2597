"""Stability of the position-based impedance (admittance) force loop on a lagging robot.

One axis, the tool axis, in a depth coordinate ``x`` (positive = into the surface). The
controller is the paper's admittance law (eqs. 15 and 28) integrated by semi-implicit Euler at
the sample time ``Ts``. With the offset ``e = x_t - x_d`` and the force error
``δF[k] = F_d - F_m[k]``::

    a[k] = (δF[k] - C v[k-1] - K e[k-1]) / M
    v[k] = v[k-1] + a[k] Ts
    e[k] = e[k-1] + v[k] Ts
    x_t[k] = x_d + e[k]

The robot servo is a transport delay of ``d = round(delay_s / Ts)`` whole samples followed by a
first-order lag discretised exactly (zero-order hold), ``α = exp(-Ts / lag_s)``::

    x_a[k+1] = α x_a[k] + (1 - α) x_t[k-d]

so even an ideal robot (``d = 0``, ``lag_s = 0``) reaches the commanded depth one sample later.
The surface is a spring ``F[k] = K_e (x_a[k] - x_s) + D_e (x_a[k] - x_a[k-1]) / Ts`` (contact
assumed kept) and the controller sees ``F_m[k] = F[k - s]`` after ``s`` samples of sensor delay.

Everything is linear, so the closed loop is ``z[k+1] = A z[k]`` plus constant inputs (``F_d``,
``x_d``, ``x_s``) that move the equilibrium but not its stability; the loop is stable iff the
spectral radius ``ρ(A) < 1``. The state at the start of tick ``k`` is::

    z = [e[k-1], v[k-1], x_t[k-1], …, x_t[k-d], x_a[k], x_a[k-1], F[k-1], …, F[k-s]]

``x_t[k-1]`` duplicates ``e[k-1]`` (up to the constant ``x_d``), and ``x_a[k-1]`` only matters
with environment damping; both only add eigenvalues at zero, which leave ``ρ`` unchanged, and
keep the layout identical to the buffers a real controller holds.

The ``"absolute"`` damping variant damps the commanded velocity ``v + ẋ_d`` instead of ``v``.
For a constant ``ẋ_d`` that is the constant input ``-C ẋ_d / M`` on the acceleration: the
matrix ``A`` is the same, and :func:`simulate_closed_loop` (static ``x_d``, ``ẋ_d = 0``) gives
the same trace for both.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from core.control import PolishcellGains
from core.validation import Issue, is_one_of, spoken_choices

FloatArray = npt.NDArray[np.float64]

DampingMode = Literal["relative", "absolute"]

#: ``ke_limit`` is searched from ``ke_min`` up to this multiple of ``ke_max``.
KE_SEARCH_FACTOR = 1e3
#: Scan points per decade above ``ke_max`` before bisecting: fine enough that a stable window
#: between two unstable ones is unlikely to be jumped over.
KE_SCAN_PER_DECADE = 16
#: Bisection stops when the bracket ``[stable, unstable]`` is this narrow (ratio - 1).
KE_REL_TOL = 1e-6
#: Dominant poles with a damping ratio below this ring visibly on every contact transient.
LOW_DAMPING_RATIO = 0.1
#: Total delay samples (servo + sensor) above which the state matrix gets too large to
#: eigen-decompose on every grid point in reasonable time.
MAX_DELAY_SAMPLES = 2000


@dataclass(frozen=True)
class StabilityInput:
    """Gains, robot servo and environment range of one force-controlled axis.

    Attributes
    ----------
    mass_kg : float
        Admittance mass ``M`` (kg), > 0.
    damping_n_s_per_m : float
        Admittance damping ``C`` (N·s/m), ≥ 0.
    stiffness_n_per_m : float
        Admittance stiffness ``K`` (N/m), ≥ 0. ``K = 0`` gives zero steady-state force error.
    ke_min_n_per_m, ke_max_n_per_m : float
        Range of environment stiffness ``K_e`` (N/m) to check, ``0 < min ≤ max``.
    sample_time_s : float
        Controller sample time ``Ts`` (s), > 0.
    delay_s : float
        Servo transport delay (s), ≥ 0, rounded to whole samples.
    lag_s : float
        Servo first-order time constant (s), ≥ 0; 0 means the robot reaches the (delayed)
        command in one sample.
    env_damping_n_s_per_m : float
        Environment damping ``D_e`` (N·s/m), ≥ 0.
    sensor_delay_samples : int
        Samples between the force acting and the controller seeing it, ≥ 0.
    damping : {"relative", "absolute"}
        Damp the offset velocity ``v`` or the commanded velocity ``v + ẋ_d``; the same matrix
        for a constant ``ẋ_d``.
    """

    mass_kg: float
    damping_n_s_per_m: float
    stiffness_n_per_m: float
    ke_min_n_per_m: float
    ke_max_n_per_m: float
    sample_time_s: float
    delay_s: float = 0.0
    lag_s: float = 0.0
    env_damping_n_s_per_m: float = 0.0
    sensor_delay_samples: int = 0
    damping: DampingMode = "relative"

    def validate(self) -> list[str]:
        """Readable problems, each starting with the field name; empty when valid."""
        errors: list[str] = []
        for name in ("mass_kg", "ke_min_n_per_m", "ke_max_n_per_m", "sample_time_s"):
            message = _number_error(name, getattr(self, name), allow_zero=False)
            if message is not None:
                errors.append(message)
        for name in (
            "damping_n_s_per_m",
            "stiffness_n_per_m",
            "delay_s",
            "lag_s",
            "env_damping_n_s_per_m",
        ):
            message = _number_error(name, getattr(self, name), allow_zero=True)
            if message is not None:
                errors.append(message)
        s = self.sensor_delay_samples
        if isinstance(s, bool) or not isinstance(s, int | np.integer):
            errors.append(Issue("sensor_delay_samples", f"must be an integer (got {s!r})"))
        elif s < 0:
            errors.append(Issue("sensor_delay_samples", f"must be non-negative (got {s})"))
        if not is_one_of(self.damping, get_args(DampingMode)):
            choices = spoken_choices(get_args(DampingMode))
            errors.append(Issue("damping", f"must be {choices} (got {self.damping!r})"))
        if errors:
            return errors
        if self.ke_min_n_per_m > self.ke_max_n_per_m:
            errors.append(
                Issue(
                    "ke_min_n_per_m",
                    f"must not exceed ke_max_n_per_m "
                    f"(got {self.ke_min_n_per_m:g} > {self.ke_max_n_per_m:g})",
                )
            )
        d = _delay_samples(self)
        if d + int(s) > MAX_DELAY_SAMPLES:
            errors.append(
                Issue(
                    "delay_s",
                    f"{d} servo + {int(s)} sensor delay samples at Ts = "
                    f"{self.sample_time_s:g} s exceed the supported {MAX_DELAY_SAMPLES}",
                )
            )
        return errors


@dataclass(frozen=True)
class StabilityReport:
    """Outcome of :func:`check_stability`.

    Attributes
    ----------
    stable : bool
        Stable for every ``K_e`` in the range.
    spectral_radius : float
        Worst (largest) ``ρ(A)`` over the ``K_e`` grid.
    worst_ke_n_per_m : float
        ``K_e`` (N/m) where the worst ``ρ`` occurs.
    ke_limit_n_per_m : float
        Largest ``K_e`` (N/m, ≥ ``ke_min``) up to which the loop stays stable; ``inf`` if stable
        up to ``KE_SEARCH_FACTOR · ke_max``, 0.0 if already unstable at ``ke_min``.
    ke_margin : float
        ``ke_limit / ke_max``: the gain margin in ``K_e`` (> 1 means margin).
    damping_ratio : float
        Smallest damping ratio of the dominant closed-loop poles over the grid, from the
        z-plane poles mapped by ``s = ln(z) / Ts``; negative when unstable.
    messages : tuple of str
        One readable line per finding.
    """

    stable: bool
    spectral_radius: float
    worst_ke_n_per_m: float
    ke_limit_n_per_m: float
    ke_margin: float
    damping_ratio: float
    messages: tuple[str, ...]


def closed_loop_matrix(inp: StabilityInput, ke_n_per_m: float) -> FloatArray:
    """State matrix ``A`` of the closed loop at one environment stiffness.

    Parameters
    ----------
    inp : StabilityInput
    ke_n_per_m : float
        Environment stiffness ``K_e`` (N/m), ≥ 0.

    Returns
    -------
    A : array, shape (4 + d + s, 4 + d + s)
        ``z[k+1] = A z[k]`` for the state laid out in the module docstring, with ``d`` servo and
        ``s`` sensor delay samples.

    Raises
    ------
    ValueError
        If ``inp`` is invalid or ``ke_n_per_m`` is negative or not finite.
    """
    _raise_if_invalid(inp)
    message = _number_error("ke_n_per_m", ke_n_per_m, allow_zero=True)
    if message is not None:
        raise ValueError(message)
    return _matrix(inp, float(ke_n_per_m))


def check_stability(inp: StabilityInput, n_grid: int = 64) -> StabilityReport:
    """Check the loop over a log-spaced grid of ``K_e`` and find where it goes unstable.

    Parameters
    ----------
    inp : StabilityInput
    n_grid : int
        Number of log-spaced ``K_e`` values in ``[ke_min, ke_max]``, ≥ 2.

    Returns
    -------
    StabilityReport

    Raises
    ------
    ValueError
        ``"; ".join(inp.validate())`` on bad input, or a bad ``n_grid``.
    """
    _raise_if_invalid(inp)
    if isinstance(n_grid, bool) or not isinstance(n_grid, int) or n_grid < 2:
        raise ValueError(Issue("n_grid", f"must be an integer of at least 2 (got {n_grid!r})"))
    ke_min, ke_max = float(inp.ke_min_n_per_m), float(inp.ke_max_n_per_m)
    ts = float(inp.sample_time_s)

    scan = scan_ke(
        lambda ke: np.linalg.eigvals(_matrix(inp, ke)).astype(np.complex128),
        ke_min,
        ke_max,
        ts,
        n_grid,
    )
    grid, radii, zetas = scan.grid_n_per_m, scan.radii, scan.damping_ratios
    worst = int(np.argmax(radii))
    rho_worst = scan.spectral_radius
    ke_limit = scan.ke_limit_n_per_m
    stable = scan.stable
    margin = ke_limit / ke_max
    zeta = scan.damping_ratio

    messages: list[str] = []
    d = _delay_samples(inp)
    if not math.isclose(d * ts, inp.delay_s, rel_tol=1e-9, abs_tol=1e-12):
        messages.append(
            f"delay_s = {inp.delay_s:g} s rounded to {d} samples ({d * ts:g} s) at Ts = {ts:g} s"
        )
    range_text = f"{_fmt(ke_min)}–{_fmt(ke_max)} N/m"
    if ke_limit == 0.0:
        messages.append(f"unstable already at K_e = {_fmt(ke_min)} N/m (ρ = {radii[0]:.4g})")
    elif not stable:
        messages.append(
            f"unstable above K_e = {_fmt(ke_limit)} N/m (range up to {_fmt(ke_max)} N/m), "
            f"worst ρ = {rho_worst:.4g} at K_e = {_fmt(float(grid[worst]))} N/m"
        )
    elif math.isinf(ke_limit):
        messages.append(
            f"stable over {range_text} and up to at least "
            f"{_fmt(KE_SEARCH_FACTOR * ke_max)} N/m, worst ρ = {rho_worst:.4g}"
        )
    else:
        messages.append(
            f"stable over {range_text} with K_e margin {margin:.3g}, worst ρ = {rho_worst:.4g}"
        )
    if stable and zeta < LOW_DAMPING_RATIO:
        ke_zeta = float(grid[int(np.argmin(zetas))])
        messages.append(
            f"lightly damped: dominant poles have ζ = {zeta:.3g} at K_e = {_fmt(ke_zeta)} N/m "
            f"(below {LOW_DAMPING_RATIO:g}, expect force ringing)"
        )
    return StabilityReport(
        stable=stable,
        spectral_radius=rho_worst,
        worst_ke_n_per_m=float(grid[worst]),
        ke_limit_n_per_m=ke_limit,
        ke_margin=margin,
        damping_ratio=zeta,
        messages=tuple(messages),
    )


@dataclass(frozen=True)
class KeScan:
    """A closed loop checked over ``K_e``: :func:`scan_ke`'s result.

    Attributes
    ----------
    grid_n_per_m, radii, damping_ratios : array, shape (g,)
        The log-spaced ``K_e`` grid (N/m), the spectral radius and the dominant poles' damping
        ratio at each.
    stable : bool
        ``ρ < 1`` on the whole grid and no crossing below its top.
    ke_limit_n_per_m : float
        The first stable-to-unstable crossing (0: unstable at the bottom; inf: none up to
        :data:`KE_SEARCH_FACTOR` times the top).
    spectral_radius, worst_ke_n_per_m : float
        The largest ``ρ`` on the grid, and where.
    damping_ratio : float
        The smallest dominant ``ζ`` on the grid.
    """

    grid_n_per_m: FloatArray
    radii: FloatArray
    damping_ratios: FloatArray
    stable: bool
    ke_limit_n_per_m: float
    spectral_radius: float
    worst_ke_n_per_m: float
    damping_ratio: float


def scan_ke(
    poles_at: Callable[[float], npt.NDArray[np.complex128]],
    ke_min_n_per_m: float,
    ke_max_n_per_m: float,
    sample_time_s: float,
    n_grid: int = 64,
) -> KeScan:
    """Check a discrete closed loop whose poles at contact stiffness ``K_e`` are
    ``poles_at(K_e)`` over ``[ke_min, ke_max]`` (N/m) and find where it goes unstable: the one
    search every stability model here uses."""
    grid = np.unique(np.geomspace(ke_min_n_per_m, ke_max_n_per_m, n_grid))
    radii = np.empty(grid.size)
    zetas = np.empty(grid.size)
    for i, ke in enumerate(grid):
        poles = poles_at(float(ke))
        radii[i] = float(np.max(np.abs(poles)))
        zetas[i] = _dominant_damping_ratio(poles, radii[i], sample_time_s)
    worst = int(np.argmax(radii))
    limit = _ke_limit(lambda ke: float(np.max(np.abs(poles_at(ke)))), grid, radii)
    return KeScan(
        grid_n_per_m=grid,
        radii=radii,
        damping_ratios=zetas,
        stable=bool(np.all(radii < 1.0)) and limit >= ke_max_n_per_m,
        ke_limit_n_per_m=limit,
        spectral_radius=float(radii[worst]),
        worst_ke_n_per_m=float(grid[worst]),
        damping_ratio=float(np.min(zetas)),
    )


def polishcell_loop_matrix(
    gains: PolishcellGains,
    ke_n_per_m: float,
    ke_hat_n_per_m: float,
    sample_time_s: float,
    delay_s: float,
    lag_s: float,
) -> FloatArray:
    """Closed loop of :class:`core.control.PolishcellController` at a frozen ``K̂``,
    linearised in contact, behind the servo of this module (``d`` samples of delay, an exact
    first-order lag).

    State ``[e, ŝ_obs, v̂_s, x_t[k-1] … x_t[k-d], x_a]`` as the controller's step computes it
    (surface at rest, ``s = 0``): ``ŝ = (1 - K_e/K̂) x_a``, the tracking observer, the target
    ``ŝ + v̂_s τ``, ``ė = ω (target - e) + v̂_s``. The rate bound is left out (it only acts on
    large errors).

    Returns
    -------
    array, shape (4 + d, 4 + d)
    """
    ts = sample_time_s
    d = math.floor(delay_s / ts + 0.5)
    alpha = 0.0 if lag_s == 0 else math.exp(-ts / lag_s)
    i_e, i_so, i_vs, i_q = 0, 1, 2, 3
    i_xa = i_q + d
    n = i_xa + 1
    eye = np.eye(n)
    r = ke_n_per_m / ke_hat_n_per_m
    w = 2.0 * math.pi * gains.surface_filter_hz
    s_new = (1.0 - r) * eye[i_xa]
    innov = s_new - eye[i_so]
    so_new = eye[i_so] + ts * (eye[i_vs] + 2.0 * w * innov)
    vs_new = eye[i_vs] + ts * w * w * innov
    target = s_new + gains.delay_s * vs_new
    e_new = eye[i_e] + ts * (gains.bandwidth_rad_s * (target - eye[i_e]) + vs_new)
    A = np.zeros((n, n))
    A[i_e], A[i_so], A[i_vs] = e_new, so_new, vs_new
    if d:
        A[i_q] = e_new
        for j in range(1, d):
            A[i_q + j] = eye[i_q + j - 1]
    A[i_xa] = alpha * eye[i_xa] + (1.0 - alpha) * (eye[i_q + d - 1] if d else e_new)
    return A


def polishcell_k_hats(gains: PolishcellGains, ke_n_per_m: float) -> tuple[float, float]:
    """The two ``K̂`` the controller runs with on a part of ``K_e`` (N/m): its start (the top
    of its range) and what it identifies (``K_e`` times its margin, within range)."""
    identified = min(max(ke_n_per_m * gains.ke_margin, gains.ke_min_n_per_m), gains.ke_max_n_per_m)
    return gains.ke_max_n_per_m, identified


def scan_polishcell(
    gains: PolishcellGains,
    ke_min_n_per_m: float,
    ke_max_n_per_m: float,
    sample_time_s: float,
    delay_s: float,
    lag_s: float,
    n_grid: int = 64,
) -> KeScan:
    """:func:`scan_ke` of polishcell's loop, at each ``K_e`` the worse of its two ``K̂``."""

    def poles_at(ke: float) -> npt.NDArray[np.complex128]:
        worst: npt.NDArray[np.complex128] | None = None
        for k_hat in polishcell_k_hats(gains, ke):
            A = polishcell_loop_matrix(gains, ke, k_hat, sample_time_s, delay_s, lag_s)
            poles = np.linalg.eigvals(A).astype(np.complex128)
            if worst is None or np.max(np.abs(poles)) > np.max(np.abs(worst)):
                worst = poles
        assert worst is not None
        return worst

    return scan_ke(poles_at, ke_min_n_per_m, ke_max_n_per_m, sample_time_s, n_grid)


def simulate_closed_loop(
    inp: StabilityInput,
    ke_n_per_m: float,
    force_desired_n: float,
    steps: int,
    surface_m: float = 0.0,
) -> FloatArray:
    """Time simulation of the same difference equations as :func:`closed_loop_matrix`.

    Written as a plain loop over the controller, servo, surface and sensor, independent of the
    matrix, so that the two can check each other. The reference depth lies on a static, flat
    surface (``x_d = x_s``, ``ẋ_d = 0``) and the loop starts at rest touching it: ``e = v = 0``,
    every buffered command at ``x_s``, ``x_a = x_s`` and every buffered force 0.

    Parameters
    ----------
    inp : StabilityInput
    ke_n_per_m : float
        Environment stiffness ``K_e`` (N/m), ≥ 0.
    force_desired_n : float
        Desired contact force ``F_d`` (N).
    steps : int
        Number of controller ticks, ≥ 1.
    surface_m : float
        Surface depth ``x_s`` (m).

    Returns
    -------
    F : array, shape (steps,)
        Contact force ``F[k]`` (N) at each tick.
    """
    _raise_if_invalid(inp)
    problems = [
        message
        for message in (
            _number_error("ke_n_per_m", ke_n_per_m, allow_zero=True),
            _finite_error("force_desired_n", force_desired_n),
            _finite_error("surface_m", surface_m),
        )
        if message is not None
    ]
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        problems.append(Issue("steps", f"must be a positive integer (got {steps!r})"))
    if problems:
        raise ValueError("; ".join(problems))

    m, c, k_r = float(inp.mass_kg), float(inp.damping_n_s_per_m), float(inp.stiffness_n_per_m)
    ts, ke, de = float(inp.sample_time_s), float(ke_n_per_m), float(inp.env_damping_n_s_per_m)
    f_d, x_s = float(force_desired_n), float(surface_m)
    x_d = x_s
    xd_dot = 0.0
    alpha = _lag_pole(inp)
    d = _delay_samples(inp)
    s = int(inp.sensor_delay_samples)

    e, v = 0.0, 0.0
    commands: deque[float] = deque([x_d] * d)
    forces: deque[float] = deque([0.0] * s)
    x_a, x_a_prev = x_s, x_s
    out = np.empty(steps)
    for k in range(steps):
        force = ke * (x_a - x_s) + de * (x_a - x_a_prev) / ts
        out[k] = force
        if s:
            forces.append(force)
            f_m = forces.popleft()
        else:
            f_m = force
        damped_velocity = v + xd_dot if inp.damping == "absolute" else v
        a = (f_d - f_m - c * damped_velocity - k_r * e) / m
        v = v + a * ts
        e = e + v * ts
        x_t = x_d + e
        if d:
            commands.append(x_t)
            x_servo = commands.popleft()
        else:
            x_servo = x_t
        x_a, x_a_prev = alpha * x_a + (1.0 - alpha) * x_servo, x_a
    return out


def _matrix(inp: StabilityInput, ke: float) -> FloatArray:
    m, c, k_r = float(inp.mass_kg), float(inp.damping_n_s_per_m), float(inp.stiffness_n_per_m)
    ts, de = float(inp.sample_time_s), float(inp.env_damping_n_s_per_m)
    alpha = _lag_pole(inp)
    d = _delay_samples(inp)
    s = int(inp.sensor_delay_samples)
    i_e, i_v, i_q = 0, 1, 2
    i_xa = i_q + d
    i_xp = i_xa + 1
    i_f = i_xp + 1
    n = i_f + s
    eye = np.eye(n)

    force_now = np.zeros(n)
    force_now[i_xa] = ke + de / ts
    force_now[i_xp] = -de / ts
    force_seen = eye[i_f + s - 1] if s else force_now
    # Constant inputs (F_d, x_d, x_s, C·ẋ_d) are left out: they shift the equilibrium only.
    accel = (-force_seen - c * eye[i_v] - k_r * eye[i_e]) / m
    v_new = eye[i_v] + ts * accel
    e_new = eye[i_e] + ts * v_new
    x_servo = eye[i_q + d - 1] if d else e_new

    A = np.zeros((n, n))
    A[i_e] = e_new
    A[i_v] = v_new
    if d:
        A[i_q] = e_new
        for j in range(1, d):
            A[i_q + j] = eye[i_q + j - 1]
    A[i_xa] = alpha * eye[i_xa] + (1.0 - alpha) * x_servo
    A[i_xp] = eye[i_xa]
    if s:
        A[i_f] = force_now
        for j in range(1, s):
            A[i_f + j] = eye[i_f + j - 1]
    return A


def _ke_limit(radius: Callable[[float], float], grid: FloatArray, radii: FloatArray) -> float:
    """First stable-to-unstable crossing in ``K_e``, bisected on a log scale; ``radius(K_e)``
    is the loop's spectral radius, ``radii`` its values on ``grid``."""
    if radii[0] >= 1.0:
        return 0.0
    unstable = np.flatnonzero(radii >= 1.0)
    if unstable.size:
        lo, hi = float(grid[unstable[0] - 1]), float(grid[unstable[0]])
    else:
        ke_max = float(grid[-1])
        decades = math.log10(KE_SEARCH_FACTOR)
        n_scan = max(2, math.ceil(decades * KE_SCAN_PER_DECADE) + 1)
        lo, hi = ke_max, math.inf
        for ke in np.geomspace(ke_max, KE_SEARCH_FACTOR * ke_max, n_scan)[1:]:
            if radius(float(ke)) >= 1.0:
                hi = float(ke)
                break
            lo = float(ke)
        if math.isinf(hi):
            return math.inf
    while hi / lo - 1.0 > KE_REL_TOL:
        mid = math.sqrt(lo * hi)
        if radius(mid) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def _dominant_damping_ratio(poles: npt.NDArray[np.complex128], rho: float, ts: float) -> float:
    """Smallest ``ζ = -Re(s)/|s|`` among the poles of largest magnitude, ``s = ln(z)/Ts``."""
    dominant = poles[np.abs(poles) >= rho * (1.0 - 1e-9)]
    zetas = []
    for z in dominant:
        if z == 0:
            continue
        s_pole = np.log(complex(z)) / ts
        # A pole exactly at z = 1 neither decays nor oscillates: call it undamped.
        zetas.append(0.0 if abs(s_pole) == 0.0 else -s_pole.real / abs(s_pole))
    return min(zetas) if zetas else 1.0


def _lag_pole(inp: StabilityInput) -> float:
    if inp.lag_s == 0.0:
        return 0.0
    return math.exp(-inp.sample_time_s / inp.lag_s)


def _delay_samples(inp: StabilityInput) -> int:
    # Half-up rounding: Python's round() would send 2.5 samples to 2 but 3.5 to 4.
    return math.floor(inp.delay_s / inp.sample_time_s + 0.5)


def _raise_if_invalid(inp: StabilityInput) -> None:
    errors = inp.validate()
    if errors:
        raise ValueError("; ".join(errors))


def _number_error(name: str, value: object, *, allow_zero: bool) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return Issue(name, f"must be a number (got {value!r})")
    if not math.isfinite(value):
        return Issue(name, f"must be finite (got {value})")
    if allow_zero and value < 0.0:
        return Issue(name, f"must be non-negative (got {value:g})")
    if not allow_zero and value <= 0.0:
        return Issue(name, f"must be positive (got {value:g})")
    return None


def _finite_error(name: str, value: object) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return Issue(name, f"must be a number (got {value!r})")
    if not math.isfinite(value):
        return Issue(name, f"must be finite (got {value})")
    return None


def _fmt(value: float) -> str:
    """Three significant digits without a trailing exponent for everyday magnitudes."""
    return f"{float(f'{value:.3g}'):g}"
