"""Run metrics from the per-tick telemetry of a polishing pass (force, path, speed, loop timing).

Every run, whether simulated or on the real cell, is scored by the same numbers under the same
names (:data:`METRIC_NAMES`), so they can be compared. The phases come from the cell's state
machine, :data:`PHASES`. Each metric uses these ticks:

``force_rms_error_n``, ``force_max_abs_error_n``
    RMS and max of ``|F - F_d|`` over the polish phase. This is a plain mean over ticks, not
    weighted by time: the ticks are the controller's samples, and a late tick is still one
    sample.
``force_peak_n``, ``force_overshoot_pct``
    The largest ``F`` over the contact transition: the contact and ramp ticks, plus the polish
    ticks in the first ``settle_window_s`` after the first polish tick. Overshoot is
    ``max(0, (peak - F_p) / F_p · 100)``, where ``F_p`` is the plateau desired force: ``F_d`` at
    the last ramp tick, or at the first polish tick if the run has no ramp.
``settling_time_s``
    The time from first contact until ``|F - F_p| ≤ 2 % · F_p`` holds on every tick up to the
    last polish tick. First contact is the first tick of the contact phase if the run has one,
    otherwise the first tick with ``F > contact_threshold_n``. The error is taken against the
    plateau ``F_p``, not the ramping ``F_d``, as in a classical step response. Otherwise a ramp
    that tracks well would count as settled the moment it touched, and the time the ramp takes
    would be hidden. The result is the time of a tick, so it is late by less than one tick.
    It is NaN if the force is still outside the band at the last polish tick.
``contact_lost_s``
    The total time of the polish ticks with ``F ≤ 0``. Each tick lasts until the next one
    (zero-order hold), and the last tick lasts as long as the step before it.
``path_rms_error_mm``, ``path_max_error_mm``
    RMS and max over the polish ticks of the tangent-plane part of ``d = p_act - p_plan``, that
    is ``d - (d·a) a`` with ``a`` the planned tool axis, in millimetres. Force control moves the
    tool along ``a`` on purpose, so motion along the axis is not a path error.
``speed_rms_error_pct``
    The RMS of ``(v_act - v_plan) / v_plan · 100`` over the cruise intervals of the polish
    phase. ``v_act = |Δp_t| / Δt`` is the chord speed between consecutive ticks, where ``Δp_t``
    is ``Δp_act`` with its component along ``a`` (taken at the start of the interval) removed.
    ``v_plan`` is the mean of the two ticks' planned speeds. An interval counts as cruise if
    both ticks are in the polish phase and both planned speeds are within 0.5 % of the largest
    planned speed in the polish phase. That maximum comes from the polish phase alone because
    the approach can be planned faster than the polish. The chord is shorter than the arc by a
    relative ``(κ v Δt)² / 24``, about 1e-9 for a 5 mm radius at 50 mm/s and 1 kHz. The tangent
    plane part is only the tool's speed along the path while the path direction is
    perpendicular to the tool axis, which holds when the tool is held normal to the surface.
``loop_period_p50_us``, ``loop_period_p99_us``, ``loop_period_max_us``, ``overruns``
    Statistics of the measured loop periods, in µs. The percentiles interpolate linearly
    between order statistics (numpy's default). ``overruns`` counts the periods longer than
    ``1.5 ×`` the nominal period (:data:`OVERRUN_FACTOR`), that is, those that nearly cost a
    whole extra tick. Periods that only jitter are not counted.
``samples``
    The number of ticks ``m``.

A metric whose ticks or arrays are missing, for example no polish phase or no positions
recorded, is NaN. :func:`metrics_to_jsonable` turns NaN into ``None`` (JSON ``null``) for the
run record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Phases of the cell's state machine, in order. An integer phase ``k`` means ``PHASES[k]``.
PHASES = ("approach", "contact", "ramp", "polish", "retract")
APPROACH, CONTACT, RAMP, POLISH, RETRACT = range(len(PHASES))

#: The half-width of the settling band, as a fraction of the plateau desired force.
SETTLING_BAND = 0.02
#: The width of the cruise band, as a fraction of the largest planned speed in the polish phase.
CRUISE_TOLERANCE = 0.005
#: A loop period longer than this many nominal periods counts as an overrun.
OVERRUN_FACTOR = 1.5

FORCE_NAMES = (
    "force_rms_error_n",
    "force_max_abs_error_n",
    "force_peak_n",
    "force_overshoot_pct",
    "settling_time_s",
    "contact_lost_s",
)
PATH_NAMES = ("path_rms_error_mm", "path_max_error_mm")
SPEED_NAMES = ("speed_rms_error_pct",)
LOOP_NAMES = ("loop_period_p50_us", "loop_period_p99_us", "loop_period_max_us", "overruns")
#: The metrics that are counts. :func:`metrics_to_jsonable` writes them as integers.
COUNT_NAMES = ("samples", "overruns")

#: Every key that :func:`all_metrics` returns, in this order.
METRIC_NAMES: tuple[str, ...] = ("samples", *FORCE_NAMES, *PATH_NAMES, *SPEED_NAMES, *LOOP_NAMES)

NAN = float("nan")


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------


def _as_float(value: object, name: str) -> FloatArray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric: {exc}") from exc


def _check_finite(a: FloatArray, name: str) -> None:
    finite = np.isfinite(a)
    bad = ~(finite if finite.ndim == 1 else finite.all(axis=1))
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"{name}[{k}] is not finite: {a[k]}")


def check_series(value: npt.ArrayLike, name: str, m: int | None = None) -> FloatArray:
    """Check a finite series of shape (m,), or of any length if ``m`` is None.

    Raises
    ------
    ValueError
        Naming ``name`` and the shape or the first element that is not finite.
    """
    a = _as_float(value, name)
    if a.ndim != 1 or (m is not None and a.shape[0] != m):
        expected = "(k,)" if m is None else f"({m},)"
        raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
    _check_finite(a, name)
    return a


def check_rows3(value: npt.ArrayLike, name: str, m: int) -> FloatArray:
    """Check finite vectors of shape (m, 3). A single (3,) vector is repeated to (m, 3).

    Raises
    ------
    ValueError
        Naming ``name`` and the shape or the first row that is not finite.
    """
    a = _as_float(value, name)
    if a.shape == (3,):
        a = np.tile(a, (m, 1))
    if a.shape != (m, 3):
        raise ValueError(f"{name} must have shape ({m}, 3) or (3,), got {np.shape(value)}")
    _check_finite(a, name)
    return a


def check_phases(phase: object, m: int) -> IntArray:
    """Check phase labels of shape (m,) and return their indices into :data:`PHASES`.

    Parameters
    ----------
    phase : array-like, shape (m,)
        Names from :data:`PHASES`, or integers ``k`` that stand for ``PHASES[k]``. The two can
        be mixed in a list.
    m : int
        The number of ticks.

    Returns
    -------
    code : array of int, shape (m,)

    Raises
    ------
    ValueError
        Naming ``phase`` and the shape or the first label that is unknown.
    """
    # A list goes element by element: numpy would turn ["polish", 3] into the strings
    # "polish" and "3".
    p = np.asarray(phase, dtype=object) if isinstance(phase, list | tuple) else np.asarray(phase)
    if p.ndim != 1 or p.shape[0] != m:
        raise ValueError(f"phase must have shape ({m},), got {p.shape}")
    expected = f"expected one of {', '.join(PHASES)} or 0–{len(PHASES) - 1}"
    code = np.full(m, -1, dtype=np.int64)
    if p.dtype.kind in "iu":
        known = (p >= 0) & (p < len(PHASES))
        code[known] = p[known]
    elif p.dtype.kind == "U":
        for k, name in enumerate(PHASES):
            code[p == name] = k
    elif p.dtype.kind == "O":
        for k, label in enumerate(p.tolist()):
            # bool is an int, but True for "contact" would be an accident, not a label.
            if isinstance(label, int | np.integer) and not isinstance(label, bool | np.bool_):
                code[k] = label if 0 <= label < len(PHASES) else -1
            elif isinstance(label, str) and label in PHASES:
                code[k] = PHASES.index(label)
    elif m:
        raise ValueError(f"phase must hold phase names or integers, got dtype {p.dtype}")
    bad = code < 0
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"phase[{k}]: unknown phase {p[k]!r}, {expected}")
    return code


# --------------------------------------------------------------------------------------------
# Telemetry
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Telemetry:
    """Per-tick record of one run. The arrays are checked and converted on construction.

    Attributes
    ----------
    t_s : array, shape (m,)
        Tick times, strictly increasing, s.
    phase : array of str, shape (m,)
        State-machine phase of each tick, one of :data:`PHASES`. Integers ``k`` are accepted
        for ``PHASES[k]`` and stored as names.
    force_desired_n : array, shape (m,)
        Desired contact force ``F_d`` along the tool axis, N.
    force_n : array, shape (m,)
        True (simulation) or measured contact force ``F``, N. It is positive when the tool
        presses on the part.
    p_plan_m, p_act_m : array, shape (m, 3), optional
        Planned and actual TCP position in the robot base frame, m.
    tool_axis : array, shape (m, 3) or (3,), optional
        Planned tool axis in the base frame. Normalised on construction, and a (3,) vector is
        repeated to (m, 3).
    v_plan_m_per_s : array, shape (m,), optional
        Planned path speed, m/s, ≥ 0.
    loop_period_s : array, shape (k,), optional
        Measured control-loop periods, s, > 0. ``k`` need not equal ``m``, so ``diff(t_s)``
        (k = m - 1) can be used.
    nominal_period_s : float, optional
        Nominal loop period, s, > 0.

    Raises
    ------
    ValueError
        Naming the field whose shape or value is wrong.
    """

    t_s: FloatArray
    phase: npt.NDArray[np.str_] | list[str]
    force_desired_n: FloatArray
    force_n: FloatArray
    p_plan_m: FloatArray | None = None
    p_act_m: FloatArray | None = None
    tool_axis: FloatArray | None = None
    v_plan_m_per_s: FloatArray | None = None
    loop_period_s: FloatArray | None = None
    nominal_period_s: float | None = None
    _code: IntArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = check_series(self.t_s, "t_s")
        m = t.shape[0]
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            k = int(np.argmax(steps <= 0.0)) + 1
            raise ValueError(f"t_s must be strictly increasing, t_s[{k}] = {t[k]} ≤ {t[k - 1]}")
        code = check_phases(self.phase, m)
        set_ = object.__setattr__
        set_(self, "t_s", t)
        set_(self, "_code", code)
        set_(self, "phase", np.asarray(PHASES)[code])
        set_(self, "force_desired_n", check_series(self.force_desired_n, "force_desired_n", m))
        set_(self, "force_n", check_series(self.force_n, "force_n", m))
        for name in ("p_plan_m", "p_act_m"):
            value = getattr(self, name)
            if value is not None:
                set_(self, name, check_rows3(value, name, m))
        if self.tool_axis is not None:
            a = check_rows3(self.tool_axis, "tool_axis", m)
            norm = np.linalg.norm(a, axis=1)
            zero = norm == 0.0
            if zero.any():
                raise ValueError(f"tool_axis[{int(np.argmax(zero))}] must be non-zero")
            set_(self, "tool_axis", a / norm[:, np.newaxis])
        if self.v_plan_m_per_s is not None:
            v = check_series(self.v_plan_m_per_s, "v_plan_m_per_s", m)
            if np.any(v < 0.0):
                k = int(np.argmax(v < 0.0))
                raise ValueError(f"v_plan_m_per_s[{k}] must be ≥ 0, got {v[k]}")
            set_(self, "v_plan_m_per_s", v)
        if self.loop_period_s is not None:
            lp = check_series(self.loop_period_s, "loop_period_s")
            if np.any(lp <= 0.0):
                k = int(np.argmax(lp <= 0.0))
                raise ValueError(f"loop_period_s[{k}] must be > 0, got {lp[k]}")
            set_(self, "loop_period_s", lp)
        if self.nominal_period_s is not None:
            nominal = self.nominal_period_s
            ok = isinstance(nominal, int | float) and not isinstance(nominal, bool)
            if not ok or not math.isfinite(nominal) or nominal <= 0:
                raise ValueError(f"nominal_period_s must be a finite number > 0, got {nominal!r}")
            set_(self, "nominal_period_s", float(nominal))

    @property
    def samples(self) -> int:
        """The number of ticks ``m``."""
        return int(self.t_s.shape[0])

    def in_phase(self, *names: str) -> npt.NDArray[np.bool_]:
        """Mask of shape (m,) that is True on the ticks of any of the named phases."""
        unknown = [n for n in names if n not in PHASES]
        if unknown:
            raise ValueError(f"names: unknown phase {unknown[0]!r}, expected one of {PHASES}")
        return np.isin(self._code, [PHASES.index(n) for n in names])

    def tick_durations_s(self) -> FloatArray:
        """How long each tick lasts, shape (m,), s: until the next tick, the last one as the step
        before it (0 for a single tick)."""
        t = self.t_s
        if t.shape[0] < 2:
            return np.zeros_like(t)
        steps = np.diff(t)
        return np.append(steps, steps[-1])


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else NAN


def _max(x: FloatArray) -> float:
    return float(np.max(x)) if x.size else NAN


def plateau_force_n(tel: Telemetry) -> float:
    """Plateau desired force ``F_p``, N: ``F_d`` at the last ramp tick, or at the first polish
    tick if the run has no ramp; NaN if it has neither."""
    ramp = np.flatnonzero(tel.in_phase("ramp"))
    if ramp.size:
        return float(tel.force_desired_n[ramp[-1]])
    polish = np.flatnonzero(tel.in_phase("polish"))
    if polish.size:
        return float(tel.force_desired_n[polish[0]])
    return NAN


def first_contact_index(tel: Telemetry, contact_threshold_n: float = 0.5) -> int | None:
    """Tick of first contact: the first tick of the contact phase if the run has one, otherwise
    the first tick with ``F > contact_threshold_n``; None if there is none."""
    contact = np.flatnonzero(tel.in_phase("contact"))
    if contact.size:
        return int(contact[0])
    above = np.flatnonzero(tel.force_n > contact_threshold_n)
    return int(above[0]) if above.size else None


def _settling_time_s(tel: Telemetry, plateau_n: float, contact_threshold_n: float) -> float:
    polish = np.flatnonzero(tel.in_phase("polish"))
    start = first_contact_index(tel, contact_threshold_n)
    if start is None or not polish.size or not plateau_n > 0.0 or start > polish[-1]:
        return NAN
    end = int(polish[-1])
    error = np.abs(tel.force_n[start : end + 1] - plateau_n)
    outside = np.flatnonzero(error > SETTLING_BAND * plateau_n)
    if not outside.size:
        return 0.0
    settled = start + int(outside[-1]) + 1
    if settled > end:
        return NAN
    return float(tel.t_s[settled] - tel.t_s[start])


def force_metrics(
    tel: Telemetry, contact_threshold_n: float = 0.5, settle_window_s: float = 1.0
) -> dict[str, float]:
    """Force-tracking metrics. The module docstring defines each one.

    Parameters
    ----------
    tel : Telemetry
    contact_threshold_n : float
        A force above this, in N, is contact. It is used only if the run has no contact phase.
    settle_window_s : float
        How much of the start of the polish phase, in s, belongs to the contact transition
        when looking for the peak force.

    Returns
    -------
    metrics : dict
        ``force_rms_error_n``, ``force_max_abs_error_n`` (N), ``force_peak_n`` (N),
        ``force_overshoot_pct`` (%), ``settling_time_s`` (s), ``contact_lost_s`` (s). A metric is
        NaN when the ticks it needs are missing.

    Raises
    ------
    ValueError
        If ``contact_threshold_n`` is not finite or ``settle_window_s`` is negative or not
        finite.
    """
    if not math.isfinite(contact_threshold_n):
        raise ValueError(f"contact_threshold_n must be finite, got {contact_threshold_n}")
    if not (math.isfinite(settle_window_s) and settle_window_s >= 0.0):
        raise ValueError(f"settle_window_s must be finite and ≥ 0, got {settle_window_s}")
    polish = tel.in_phase("polish")
    error = (tel.force_n - tel.force_desired_n)[polish]

    transition = tel.in_phase("contact", "ramp")
    polish_ticks = np.flatnonzero(polish)
    if polish_ticks.size:
        t0 = tel.t_s[polish_ticks[0]]
        transition |= polish & (tel.t_s < t0 + settle_window_s)
    peak = _max(tel.force_n[transition])
    plateau = plateau_force_n(tel)
    # Written out because max(0.0, nan) is 0.0: a missing peak must stay NaN.
    if plateau > 0.0 and not math.isnan(peak):
        overshoot = max(0.0, (peak - plateau) / plateau * 100.0)
    else:
        overshoot = NAN

    lost = polish & (tel.force_n <= 0.0)
    return {
        "force_rms_error_n": _rms(error),
        "force_max_abs_error_n": _max(np.abs(error)),
        "force_peak_n": peak,
        "force_overshoot_pct": overshoot,
        "settling_time_s": _settling_time_s(tel, plateau, contact_threshold_n),
        "contact_lost_s": float(np.sum(tel.tick_durations_s()[lost])) if polish.any() else NAN,
    }


def tangential(d: FloatArray, axis: FloatArray) -> FloatArray:
    """Part of vectors ``d`` in the plane normal to unit ``axis``, ``d - (d·a) a``, shape (m, 3)."""
    along = np.einsum("ij,ij->i", d, axis)
    out: FloatArray = d - along[:, np.newaxis] * axis
    return out


def path_metrics(tel: Telemetry) -> dict[str, float]:
    """Tangent-plane TCP position error over the polish phase, mm.

    Returns
    -------
    metrics : dict
        ``path_rms_error_mm``, ``path_max_error_mm``. They are NaN if ``p_plan_m``, ``p_act_m`` or
        ``tool_axis`` is missing, or if the run has no polish phase.
    """
    if tel.p_plan_m is None or tel.p_act_m is None or tel.tool_axis is None:
        return dict.fromkeys(PATH_NAMES, NAN)
    polish = tel.in_phase("polish")
    d = tangential(tel.p_act_m[polish] - tel.p_plan_m[polish], tel.tool_axis[polish])
    error_mm = np.linalg.norm(d, axis=1) * 1e3
    return {"path_rms_error_mm": _rms(error_mm), "path_max_error_mm": _max(error_mm)}


def speed_metrics(tel: Telemetry) -> dict[str, float]:
    """Tangential speed error against the planned speed in the cruise part of the polish phase.

    Returns
    -------
    metrics : dict
        ``speed_rms_error_pct``, %. It is NaN if ``p_act_m``, ``tool_axis`` or
        ``v_plan_m_per_s`` is missing, or if there is no cruise interval or no positive
        planned speed in the polish phase.
    """
    if tel.p_act_m is None or tel.tool_axis is None or tel.v_plan_m_per_s is None:
        return {"speed_rms_error_pct": NAN}
    polish = tel.in_phase("polish")
    v = tel.v_plan_m_per_s
    v_max = _max(v[polish])
    if not v_max > 0.0:
        return {"speed_rms_error_pct": NAN}
    cruise_tick = polish & (v >= (1.0 - CRUISE_TOLERANCE) * v_max)
    cruise = cruise_tick[:-1] & cruise_tick[1:]
    dp = np.diff(tel.p_act_m, axis=0)[cruise]
    dt = np.diff(tel.t_s)[cruise]
    v_act = np.linalg.norm(tangential(dp, tel.tool_axis[:-1][cruise]), axis=1) / dt
    v_plan = 0.5 * (v[:-1] + v[1:])[cruise]
    return {"speed_rms_error_pct": _rms((v_act - v_plan) / v_plan * 100.0)}


def loop_metrics(tel: Telemetry) -> dict[str, float]:
    """Control-loop timing statistics, µs, and the number of overruns.

    Returns
    -------
    metrics : dict
        ``loop_period_p50_us``, ``loop_period_p99_us``, ``loop_period_max_us`` and ``overruns``,
        the number of periods longer than ``OVERRUN_FACTOR`` times the nominal period. They are
        NaN without loop periods, and ``overruns`` is also NaN without a nominal period.
    """
    periods = tel.loop_period_s
    if periods is None or not periods.size:
        return dict.fromkeys(LOOP_NAMES, NAN)
    p50, p99 = np.percentile(periods, [50.0, 99.0]) * 1e6
    nominal = tel.nominal_period_s
    overruns = NAN if nominal is None else float(np.sum(periods > OVERRUN_FACTOR * nominal))
    return {
        "loop_period_p50_us": float(p50),
        "loop_period_p99_us": float(p99),
        "loop_period_max_us": float(np.max(periods) * 1e6),
        "overruns": overruns,
    }


def all_metrics(tel: Telemetry, **kw: Any) -> dict[str, float]:
    """Every metric in :data:`METRIC_NAMES`, in that order.

    Parameters
    ----------
    tel : Telemetry
    **kw
        ``contact_threshold_n`` and ``settle_window_s``, which are passed to
        :func:`force_metrics`.

    Raises
    ------
    ValueError
        For any other keyword.
    """
    unknown = sorted(set(kw) - {"contact_threshold_n", "settle_window_s"})
    if unknown:
        raise ValueError(f"kw: unknown option {unknown[0]!r}")
    found: dict[str, float] = {"samples": float(tel.samples)}
    found |= force_metrics(tel, **kw)
    found |= path_metrics(tel)
    found |= speed_metrics(tel)
    found |= loop_metrics(tel)
    return {name: found[name] for name in METRIC_NAMES}


def metrics_to_jsonable(m: dict[str, float]) -> dict[str, float | None]:
    """Metrics ready for ``json.dumps(..., allow_nan=False)``.

    NaN and ±inf become ``None`` (JSON ``null``), because JSON has no number for them. Counts
    (:data:`COUNT_NAMES`) become ``int``, and every other value becomes a plain ``float``.
    """
    out: dict[str, float | None] = {}
    for name, value in m.items():
        x = float(value)
        if not math.isfinite(x):
            out[name] = None
        elif name in COUNT_NAMES and x.is_integer():
            out[name] = int(x)
        else:
            out[name] = x
    return out
