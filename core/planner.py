"""Trajectory planner: taught poses → smooth, constant-speed, orientation-continuous samples.

The paper's Algorithm 1 in four steps, each in its own module:

1. position: a Bézier through (or near) the taught points (:mod:`core.bezier`);
2. arc length of every span (:mod:`core.arclength`) and a timing law ``u(s)`` (:mod:`core.timing`);
3. a hexic speed profile ``s(t)`` over the path length (:mod:`core.profile`);
4. orientation by SQUAD in arc length through the taught orientations (:mod:`core.orientation`).

``plan_path`` does the geometry once; ``sample_trajectory`` samples it on any time grid (the
simulator runs faster than real time), and ``plan_trajectory`` does both at a control rate.
``plan_summary`` reports what ``plan_trajectory`` would (length, duration, samples, peak
speeds, warnings) without evaluating a pose.

Everything here is SI: metres, seconds, radians; quaternions wxyz in the robot base frame.
Messages name taught points counted from 1, as the teach page and the 3D view number them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from core.arclength import (
    ArcLengthTable,
    CurveStopsError,
    adaptive_arc_length,
    simpson_span_lengths,
)
from core.bezier import (
    DEFAULT_MAX_CONDITION,
    BezierFit,
    Parametrization,
    approximate,
    chord_length_parameters,
    composite,
    interpolate,
)
from core.orientation import SquadSpline, respin_minimal
from core.poses import (
    check_quaternion,
    quat_angle_between,
    rotvec_from_quat,
    tool_axis_from_quat,
)
from core.profile import HexicProfile, ProfileInput, ProfileSample, positive_number_error
from core.timing import QuinticTiming, TimingLaw, TimingMethod, build_timing
from core.validation import Issue, is_one_of, spoken_choices

FloatArray = npt.NDArray[np.float64]

FitMethod = Literal["interpolate", "approximate", "composite"]
SpinMode = Literal["fixed", "free"]

#: Degree of an approximation when none is given: high enough for a smooth curved path,
#: low enough to stay well conditioned.
DEFAULT_APPROXIMATION_DEGREE = 7

#: More samples than this is a typo in the rate or the duration, not a trajectory.
MAX_SAMPLES = 5_000_000


class PlanningError(ValueError):
    """Input a planner cannot turn into a trajectory; ``errors`` holds one message per problem."""

    def __init__(self, errors: list[str]) -> None:
        super().__init__("; ".join(errors))
        self.errors = errors


@dataclass(frozen=True)
class PlanWarning:
    """Something the planned trajectory does that its user should know about.

    Attributes
    ----------
    code : str
        ``fit_deviation``, ``curve_excursion``, ``tight_curvature``, ``orientation_jump``,
        ``angular_speed`` or ``timing_not_monotone``.
    message : str
        One line for a person, with units.
    value : float
        The measured quantity in SI units (m, rad, rad/s).
    """

    code: str
    message: str
    value: float


@dataclass(frozen=True)
class PlannerOptions:
    """How to build the path, and when to warn.

    Attributes
    ----------
    fit : {"interpolate", "approximate", "composite"}
        ``interpolate``: one Bézier of degree n through all n+1 points (the paper's method).
        ``approximate``: one least-squares Bézier of ``degree`` (for many points).
        ``composite``: a C2 chain of cubic Béziers through every point.
    degree : int, optional
        Degree for ``approximate``; default ``min(7, n-1)``.
    parametrization : {"chord", "centripetal"}
    timing : {"accurate", "quintic"}
        ``u(s)`` law: dense table (default) or the paper's quintic fit.
    spin : {"fixed", "free"}
        ``fixed`` keeps the taught orientations; ``free`` keeps only the tool axes and picks the
        spin about them that rotates least (for a pad that is symmetric about its axis).
    """

    fit: FitMethod = "interpolate"
    degree: int | None = None
    parametrization: Parametrization = "chord"
    timing: TimingMethod = "accurate"
    spin: SpinMode = "fixed"
    arc_length_rel_tol: float = 1e-10
    max_condition: float = DEFAULT_MAX_CONDITION
    fit_deviation_warn_m: float = 0.5e-3
    excursion_warn_m: float = 10e-3
    min_radius_warn_m: float = 10e-3
    orientation_jump_warn_rad: float = math.pi / 2
    angular_speed_warn_rad_per_s: float = 1.0

    def validate(self, n_points: int | None = None) -> list[str]:
        errors: list[str] = []
        for name, choices in (
            ("fit", get_args(FitMethod)),
            ("timing", get_args(TimingMethod)),
            ("spin", get_args(SpinMode)),
            ("parametrization", get_args(Parametrization)),
        ):
            value = getattr(self, name)
            if not is_one_of(value, choices):
                errors.append(Issue(name, f"must be {spoken_choices(choices)}, got {value!r}"))
        if self.degree is not None:
            if self.fit != "approximate":
                errors.append(Issue("degree", "only applies to fit 'approximate'"))
            elif self.degree < 1:
                errors.append(Issue("degree", f"must be at least 1, got {self.degree}"))
            elif n_points is not None and self.degree > n_points - 1:
                errors.append(
                    Issue(
                        "degree",
                        f"{self.degree} needs at least {self.degree + 1} points, got {n_points}",
                    )
                )
        for name in (
            "arc_length_rel_tol",
            "max_condition",
            "fit_deviation_warn_m",
            "excursion_warn_m",
            "min_radius_warn_m",
            "orientation_jump_warn_rad",
            "angular_speed_warn_rad_per_s",
        ):
            message = positive_number_error(name, getattr(self, name))
            if message is not None:
                errors.append(message)
        return errors


@dataclass(frozen=True)
class PlannerInput:
    """Taught poses and how to move through them.

    Attributes
    ----------
    p_base_m : array, shape (n, 3)
        Taught TCP positions in the robot base frame, metres.
    q_base_tcp : array, shape (n, 4)
        Taught TCP orientations, unit quaternions wxyz.
    v_max_m_per_s, duration_s : float
        Exactly one: cruise speed, or total time of the move.
    t_acc_s, t_dec_s : float
        Acceleration and deceleration times (both > 0: the hexic needs a ramp).
    rate_hz : float
        Sample (control) rate.
    v_limit_m_per_s, a_limit_m_per_s2 : float, optional
        Limits the profile must respect.
    max_samples : int
        Most samples the time grid at ``rate_hz`` may have (at most :data:`MAX_SAMPLES`).
    """

    p_base_m: FloatArray
    q_base_tcp: FloatArray
    v_max_m_per_s: float | None = None
    duration_s: float | None = None
    t_acc_s: float = 1.0
    t_dec_s: float = 1.0
    rate_hz: float = 500.0
    v_limit_m_per_s: float | None = None
    a_limit_m_per_s2: float | None = None
    options: PlannerOptions = field(default_factory=PlannerOptions)
    max_samples: int = MAX_SAMPLES

    def validate(self) -> list[str]:
        """Everything that can be checked before the path exists; empty when valid."""
        errors: list[str] = []
        p = np.asarray(self.p_base_m, dtype=np.float64)
        q = np.asarray(self.q_base_tcp, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            errors.append(Issue("p_base_m", f"must have shape (n, 3), got {p.shape}"))
        if q.ndim != 2 or q.shape[1] != 4:
            errors.append(Issue("q_base_tcp", f"must have shape (n, 4), got {q.shape}"))
        if errors:
            return errors
        if p.shape[0] != q.shape[0]:
            errors.append(
                Issue("q_base_tcp", f"{q.shape[0]} orientations for {p.shape[0]} positions")
            )
        n = p.shape[0]
        if n < 2:
            errors.append(Issue("p_base_m", f"a path needs at least 2 taught points, got {n}"))
        for name, arr in (("p_base_m", p), ("q_base_tcp", q)):
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                errors.append(Issue(name, f"point {int(np.argmax(bad))} is not finite"))
        if not errors:
            norms = np.linalg.norm(q, axis=1)
            if np.any(norms < 1e-9):
                errors.append(Issue("q_base_tcp", f"point {int(np.argmax(norms < 1e-9))} is zero"))
            try:
                chord_length_parameters(p)
            except ValueError as exc:
                errors.append(Issue("p_base_m", f"{exc}"))
        errors += self.options.validate(n)
        if (self.v_max_m_per_s is None) == (self.duration_s is None):
            errors.append(Issue(("v_max_m_per_s", "duration_s"), "give exactly one of them"))
        numbers_ok = True
        for name in ("v_max_m_per_s", "duration_s", "t_acc_s", "t_dec_s", "rate_hz"):
            message = positive_number_error(name, getattr(self, name))
            if message is not None:
                errors.append(message)
                numbers_ok = False
        cap = self.max_samples
        if isinstance(cap, bool) or not isinstance(cap, int) or not 1 <= cap <= MAX_SAMPLES:
            errors.append(
                Issue("max_samples", f"must be a whole number from 1 to {MAX_SAMPLES}, got {cap}")
            )
        elif numbers_ok and self.duration_s is not None:
            # Known from the request alone: refused before any geometry is built.
            message = samples_error(self.duration_s, self.rate_hz, cap, given="duration_s")
            if message is not None:
                errors.append(message)
        return errors


@dataclass(frozen=True)
class PlannedPath:
    """The geometry of a path, independent of time.

    Attributes
    ----------
    fit : BezierFit
        The position curve and where each taught point sits on it.
    table : ArcLengthTable
        Dense adaptive-Simpson arc-length table of the curve.
    timing : TimingLaw
        ``u(s)``.
    orientation : SquadSpline
        Orientation as a function of arc length, knots at the taught points.
    knots_s_m : array, shape (n,)
        Arc length at each taught point.
    warnings : tuple of PlanWarning
        Geometric warnings (fit deviation, excursion, curvature, orientation jumps, timing law).
    angular_rate_table : (array (K,), array (K,))
        Arc length and the tool's rotation per metre there (rad/m): angular speed is this
        times the path speed, so sampling a trajectory needs no second orientation pass.
    """

    fit: BezierFit
    table: ArcLengthTable
    timing: TimingLaw
    orientation: SquadSpline
    knots_s_m: FloatArray
    options: PlannerOptions
    warnings: tuple[PlanWarning, ...]
    angular_rate_table: tuple[FloatArray, FloatArray]

    @property
    def length_m(self) -> float:
        return self.table.length_m

    @cached_property
    def paper_span_lengths_m(self) -> FloatArray:
        """The paper's five-point Simpson ``L_i`` (n-1,), beside ``table.span_lengths``."""
        return simpson_span_lengths(self.fit.curve, self.fit.u_data)

    def angular_rate(self, s_m: npt.ArrayLike) -> FloatArray:
        """Tool rotation per metre of path, rad/m, shape (m,), from the precomputed table."""
        s_tab, rate_tab = self.angular_rate_table
        s = np.asarray(s_m, dtype=np.float64)
        return np.asarray(np.interp(s, s_tab, rate_tab), dtype=np.float64)

    def sample(self, s_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Curve parameter, position (m, 3) and orientation (m, 4) at arc lengths ``s_m``."""
        u, p, q, _, _ = self.sample_with_arc(s_m)
        return u, p, q

    def sample_with_arc(
        self, s_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """As :meth:`sample`, plus where the samples really are along the curve.

        Returns ``u, p, q, s_geom, ds_geom_ds``: the arc length the position reaches and its
        rate per metre of requested arc. Both are ``s`` and 1 with the accurate timing law; the
        quintic law lands elsewhere, and pose, orientation and angular speed must follow the
        position, not the request.
        """
        u, s_geom, ratio = self.locate(s_m)
        p = self.fit.curve.evaluate(u)
        return u, p, self.orientation.evaluate(s_geom), s_geom, ratio

    def locate(self, s_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Where requested arc lengths ``s_m`` (m,) land: ``u, s_geom, ds_geom_ds``, as in
        :meth:`sample_with_arc`, without evaluating a pose."""
        s = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        u = self.timing.u_from_s(s)
        if isinstance(self.timing, QuinticTiming):
            s_geom = self.table.s_from_u(u)
            ratio = self.fit.curve.speed(u) * self.timing.du_ds(s)
        else:
            s_geom, ratio = s, np.ones_like(s)
        return u, s_geom, ratio


def _distance_to_polyline(
    points: FloatArray, span: npt.NDArray[np.intp], poly: FloatArray
) -> FloatArray:
    """Distance of each curve point (m, 3) to the taught polyline ``poly`` (n, 3).

    Point k belongs to span ``span[k]``; only that span's chord and its two neighbours are
    searched, which keeps this O(m) for hundreds of taught points. It can only overstate the
    distance to the whole polyline where a far part of the path folds back within reach.
    """
    n_seg = poly.shape[0] - 1
    best = np.full(points.shape[0], np.inf)
    for offset in (-1, 0, 1):
        j = np.clip(span + offset, 0, n_seg - 1)
        a = poly[j]
        ab = poly[j + 1] - a
        t = np.clip(np.einsum("ij,ij->i", points - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


def _fit_curve(p: FloatArray, options: PlannerOptions) -> BezierFit:
    if options.fit == "interpolate":
        return interpolate(
            p, parametrization=options.parametrization, max_condition=options.max_condition
        )
    if options.fit == "composite":
        return composite(p, parametrization=options.parametrization)
    degree = options.degree or min(DEFAULT_APPROXIMATION_DEGREE, p.shape[0] - 1)
    return approximate(
        p, degree, parametrization=options.parametrization, max_condition=options.max_condition
    )


def plan_path(
    p_base_m: npt.ArrayLike, q_base_tcp: npt.ArrayLike, options: PlannerOptions | None = None
) -> PlannedPath:
    """Geometry of the path through taught poses.

    Parameters
    ----------
    p_base_m : array-like, shape (n, 3)
        Taught positions, metres.
    q_base_tcp : array-like, shape (n, 4)
        Taught orientations, wxyz.
    options : PlannerOptions, optional

    Raises
    ------
    PlanningError
        For input no path can be built from (the messages name the field and the reason).
    """
    opts = options or PlannerOptions()
    p = np.asarray(p_base_m, dtype=np.float64)
    errors = opts.validate(p.shape[0] if p.ndim == 2 else None)
    if errors:
        raise PlanningError(errors)
    try:
        fit = _fit_curve(p, opts)
    except ValueError as exc:
        raise PlanningError([Issue("p_base_m", str(exc))]) from exc
    q = check_quaternion(q_base_tcp)
    try:
        table = adaptive_arc_length(fit.curve, fit.u_data, rel_tol=opts.arc_length_rel_tol)
    except CurveStopsError as exc:
        near = int(np.argmin(np.abs(fit.u_data - exc.u)))
        raise PlanningError(
            [
                Issue(
                    "p_base_m",
                    f"the path comes to a stop and turns back at taught point {near + 1}: it "
                    "cannot be run at constant speed; split it into one stroke per direction",
                )
            ]
        ) from exc
    except ValueError as exc:
        # The integration's own limit (a curve too wild to measure to the tolerance): an
        # input the planner refuses, not a crash of the caller.
        raise PlanningError(
            [Issue("p_base_m", f"the path's length cannot be measured: {exc}")]
        ) from exc
    knots_s = table.s_from_u(fit.u_data)
    knots_s[0], knots_s[-1] = 0.0, table.length_m
    if opts.spin == "free":
        q = respin_minimal(q)
    orientation = SquadSpline.fit(knots_s, q)
    timing = build_timing(table, fit.u_data, opts.timing)
    warnings = _geometry_warnings(fit, table, orientation, p, timing, opts)
    s_rate = _rate_grid(knots_s)
    return PlannedPath(
        fit=fit,
        table=table,
        timing=timing,
        orientation=orientation,
        knots_s_m=knots_s,
        options=opts,
        warnings=tuple(warnings),
        angular_rate_table=(s_rate, orientation.angular_rate(s_rate)),
    )


#: Rate-table samples in all, and per span at least and at most: SQUAD's rate is a smooth
#: function inside each span, so a few dozen samples a span interpolate it well.
RATE_SAMPLES = 1024
RATE_SAMPLES_PER_SPAN = (4, 64)


def _rate_grid(knots_s: FloatArray) -> FloatArray:
    lo, hi = RATE_SAMPLES_PER_SPAN
    per_span = int(np.clip(RATE_SAMPLES // (knots_s.shape[0] - 1), lo, hi))
    t = np.linspace(0.0, 1.0, per_span + 1)[:-1]
    inner = (knots_s[:-1, None] + np.diff(knots_s)[:, None] * t[None, :]).ravel()
    return np.asarray(np.concatenate([inner, knots_s[-1:]]), dtype=np.float64)


def _geometry_warnings(
    fit: BezierFit,
    table: ArcLengthTable,
    orientation: SquadSpline,
    p: FloatArray,
    timing: TimingLaw,
    opts: PlannerOptions,
) -> list[PlanWarning]:
    out: list[PlanWarning] = []
    if fit.max_deviation > opts.fit_deviation_warn_m:
        j = int(np.argmax(fit.deviation))
        out.append(
            PlanWarning(
                "fit_deviation",
                f"the curve misses taught point {j + 1} by {fit.max_deviation * 1e3:.2f} mm "
                f"(fit deviation above {opts.fit_deviation_warn_m * 1e3:.2f} mm)",
                fit.max_deviation,
            )
        )
    curve_pts, d1, d2 = fit.curve.derivatives(table.u, 2)
    if p.shape[0] > 2:
        spans = np.clip(np.searchsorted(fit.u_data, table.u, side="right") - 1, 0, len(p) - 2)
        dist = _distance_to_polyline(curve_pts, spans, p)
        k = int(np.argmax(dist))
        if dist[k] > opts.excursion_warn_m:
            span = int(spans[k])
            advice = (
                "teach another point where the path turns sharply"
                if fit.method == "composite"
                else "one Bézier through many points swings between them; use fit 'composite'"
            )
            out.append(
                PlanWarning(
                    "curve_excursion",
                    f"the curve strays {dist[k] * 1e3:.1f} mm from the taught polyline between "
                    f"points {span + 1} and {span + 2}: {advice}",
                    float(dist[k]),
                )
            )
    bend = np.linalg.norm(np.cross(d1, d2), axis=1)
    speed3 = np.linalg.norm(d1, axis=1) ** 3
    # A straight stretch does not bend at all: its radius is infinite, not zero.
    radius = np.where(bend > 1e-12 * speed3, speed3 / np.where(bend > 0, bend, 1.0), np.inf)
    k = int(np.argmin(radius))
    if radius[k] < opts.min_radius_warn_m:
        near = int(np.argmin(np.abs(fit.u_data - table.u[k])))
        out.append(
            PlanWarning(
                "tight_curvature",
                f"the curve turns with a radius of {radius[k] * 1e3:.1f} mm near taught point "
                f"{near + 1} (below {opts.min_radius_warn_m * 1e3:.0f} mm): the tool cannot follow "
                "it at constant speed and contact; teach more points there or use fit "
                "'composite'",
                float(radius[k]),
            )
        )
    q = orientation.q
    angles = quat_angle_between(q[:-1], q[1:])
    for j in (int(i) for i in np.flatnonzero(angles > opts.orientation_jump_warn_rad)):
        out.append(
            PlanWarning(
                "orientation_jump",
                f"taught orientations of points {j + 1} and {j + 2} are "
                f"{math.degrees(float(angles[j])):.1f}° apart (more than "
                f"{math.degrees(opts.orientation_jump_warn_rad):.0f}°): check the teach",
                float(angles[j]),
            )
        )
    if isinstance(timing, QuinticTiming) and not timing.is_monotone:
        back = -timing.min_du_ds
        out.append(
            PlanWarning(
                "timing_not_monotone",
                f"the quintic u(s) fit turns back along the path (du/ds down to "
                f"-{back:.3g} per m): the tool would stall or reverse; use timing 'accurate'",
                back,
            )
        )
    return out


class _PlanFacts:
    """What a trajectory and its summary both know from their path and profile."""

    path: PlannedPath
    profile: HexicProfile

    @property
    def duration_s(self) -> float:
        return self.profile.duration_s

    @property
    def length_m(self) -> float:
        return self.path.length_m

    @property
    def fit_max_deviation_m(self) -> float:
        return self.path.fit.max_deviation


@dataclass(frozen=True)
class Trajectory(_PlanFacts):
    """Samples of a planned trajectory.

    Attributes (m = number of samples)
    ----------------------------------
    t_s : (m,) time, s
    p_base_m : (m, 3) TCP position in the base frame, m
    q_base_tcp : (m, 4) TCP orientation, wxyz, hemisphere-continuous
    rotvec_base_tcp : (m, 3) the same as UR rotation vectors (angle in [0, π]), rad
    s_m : (m,) arc length, m
    v_m_per_s : (m,) planned path speed
    a_m_per_s2 : (m,) planned tangential acceleration
    u : (m,) Bézier parameter
    tool_axis_base : (m, 3) tool z axis in the base frame (the force axis)
    omega_rad_per_s : (m,) tool angular speed
    """

    t_s: FloatArray
    p_base_m: FloatArray
    q_base_tcp: FloatArray
    rotvec_base_tcp: FloatArray
    s_m: FloatArray
    v_m_per_s: FloatArray
    a_m_per_s2: FloatArray
    u: FloatArray
    tool_axis_base: FloatArray
    omega_rad_per_s: FloatArray
    path: PlannedPath
    profile: HexicProfile
    warnings: tuple[PlanWarning, ...]

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def peak_angular_speed_rad_per_s(self) -> float:
        return float(np.max(self.omega_rad_per_s))

    def resample(self, t_s: npt.ArrayLike) -> Trajectory:
        """The same trajectory on another time grid."""
        return sample_trajectory(self.path, self.profile, t_s)


def sample_count(duration_s: float, rate_hz: float) -> int:
    """Samples on :func:`time_grid`: ``ceil(duration · rate) + 1``."""
    return math.ceil(duration_s * rate_hz - 1e-9) + 1


def time_grid(duration_s: float, rate_hz: float) -> FloatArray:
    """``t_k = k / rate`` for k = 0 … ceil(duration · rate): the last one is at or past the end."""
    return time_window(rate_hz, 0, sample_count(duration_s, rate_hz))


def time_window(rate_hz: float, start: int, stop: int) -> FloatArray:
    """``t_k = k / rate`` for k = start … stop - 1: a slice of :func:`time_grid`, bit for bit
    (each ``k`` is an exact float and the division rounds the same way)."""
    return np.arange(start, stop, dtype=np.float64) / rate_hz


def samples_error(duration_s: float, rate_hz: float, max_samples: int, *, given: str) -> str | None:
    """Why ``duration_s`` at ``rate_hz`` is too many samples, else None.

    ``given`` names what set the duration (``duration_s``, or ``v_max_m_per_s`` through the
    path length): the message names it beside ``rate_hz``.
    """
    n = sample_count(duration_s, rate_hz)
    if n <= max_samples:
        return None
    return Issue(
        ("rate_hz", given),
        f"{duration_s:.1f} s at {rate_hz:g} Hz is {n:,} samples, more than the limit of "
        f"{max_samples:,}; lower the rate or shorten the move",
    )


def sample_trajectory(path: PlannedPath, profile: HexicProfile, t_s: npt.ArrayLike) -> Trajectory:
    """Sample a planned path moving with ``profile`` at times ``t_s`` (shape (m,), any grid)."""
    t, prof, u, s_geom, omega = _motion(path, profile, t_s)
    p = path.fit.curve.evaluate(u)
    q = path.orientation.evaluate(s_geom)
    traj = Trajectory(
        t_s=t,
        p_base_m=p,
        q_base_tcp=q,
        rotvec_base_tcp=rotvec_from_quat(q),
        s_m=prof.s_m,
        v_m_per_s=prof.v_m_per_s,
        a_m_per_s2=prof.a_m_per_s2,
        u=u,
        tool_axis_base=tool_axis_from_quat(q),
        omega_rad_per_s=omega,
        path=path,
        profile=profile,
        warnings=path.warnings,
    )
    # Nothing non-finite may leave the planner: its samples become robot commands.
    _check_finite(
        (name, getattr(traj, name))
        for name in ("p_base_m", "q_base_tcp", "rotvec_base_tcp", "s_m", "v_m_per_s", "u")
    )
    return replace(traj, warnings=path.warnings + tuple(_motion_warnings(path, t, omega)))


@dataclass(frozen=True)
class TrajectorySummary(_PlanFacts):
    """What a :class:`Trajectory` reports about itself, without its poses.

    Attributes
    ----------
    path, profile : the planned geometry and speed profile
    n_samples : int, samples on the time grid
    peak_speed_m_per_s : float, largest planned path speed over the samples (0 if none)
    peak_angular_speed_rad_per_s : float, largest tool angular speed over the samples
    warnings : tuple of PlanWarning, the same as the trajectory's
    """

    path: PlannedPath
    profile: HexicProfile
    n_samples: int
    peak_speed_m_per_s: float
    peak_angular_speed_rad_per_s: float
    warnings: tuple[PlanWarning, ...]


def summarize_trajectory(
    path: PlannedPath, profile: HexicProfile, t_s: npt.ArrayLike
) -> TrajectorySummary:
    """:func:`sample_trajectory`'s numbers and warnings, without evaluating a pose.

    For a plan that is reported, not run (the API's plan summary, a recipe's check, a job's
    draft): the positions, orientations and rotation vectors of every sample are half of a
    plan's time and none of its summary. Speed, angular speed and warnings are computed on the
    same samples as :func:`sample_trajectory` does, so they are equal to its, bit for bit.
    What it cannot check is that every pose is finite; it checks the curve at the taught
    points, its length and the orientation spline's quaternions instead, and a run samples
    the poses, with the full check, before it moves.
    """
    t, prof, u, _, omega = _motion(path, profile, t_s)
    _check_finite(
        (
            ("p_base_m", path.fit.curve.evaluate(path.fit.u_data)),
            ("p_base_m", np.asarray(path.length_m)),
            ("q_base_tcp", path.orientation.q),
            ("q_base_tcp", path.orientation.a),
            ("q_base_tcp", path.orientation.b),
            ("s_m", prof.s_m),
            ("v_m_per_s", prof.v_m_per_s),
            ("u", u),
        )
    )
    n = int(t.shape[0])
    return TrajectorySummary(
        path=path,
        profile=profile,
        n_samples=n,
        peak_speed_m_per_s=float(np.max(prof.v_m_per_s)) if n else 0.0,
        peak_angular_speed_rad_per_s=float(np.max(omega)) if n else 0.0,
        warnings=path.warnings + tuple(_motion_warnings(path, t, omega)),
    )


def _motion(
    path: PlannedPath, profile: HexicProfile, t_s: npt.ArrayLike
) -> tuple[FloatArray, ProfileSample, FloatArray, FloatArray, FloatArray]:
    """Times, the profile there, and where the samples land: ``t, prof, u, s_geom, omega``."""
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    if t.ndim != 1 or not np.isfinite(t).all():
        raise ValueError(f"t_s must be a finite 1-d array, got shape {t.shape}")
    prof = profile.evaluate(t)
    u, s_geom, ratio = path.locate(prof.s_m)
    omega = path.angular_rate(s_geom) * np.abs(ratio * prof.v_m_per_s)
    return t, prof, u, s_geom, np.asarray(omega, dtype=np.float64)


def _check_finite(named: Iterable[tuple[str, FloatArray]]) -> None:
    for name, values in named:
        if not np.isfinite(values).all():
            raise PlanningError([Issue(name, "the planner produced a non-finite sample")])


def _motion_warnings(path: PlannedPath, t_s: FloatArray, omega: FloatArray) -> list[PlanWarning]:
    limit = path.options.angular_speed_warn_rad_per_s
    if omega.shape[0] == 0:
        return []
    k = int(np.argmax(omega))
    peak = float(omega[k])
    if peak <= limit:
        return []
    return [
        PlanWarning(
            "angular_speed",
            f"peak tool angular speed {peak:.2f} rad/s at t = {t_s[k]:.2f} s exceeds "
            f"{limit:.2f} rad/s: slow down or smooth the taught orientations",
            peak,
        )
    ]


def plan_trajectory(inp: PlannerInput, t_s: npt.ArrayLike | None = None) -> Trajectory:
    """Plan through the taught poses and sample at ``inp.rate_hz`` (or on the grid ``t_s``).

    Raises
    ------
    PlanningError
        Invalid input or an infeasible profile; ``errors`` names each field and reason.
    """
    return sample_trajectory(*_plan_for_grid(inp, t_s))


def plan_summary(inp: PlannerInput, t_s: npt.ArrayLike | None = None) -> TrajectorySummary:
    """:func:`plan_trajectory`'s summary (:func:`summarize_trajectory`), without its poses.

    Raises
    ------
    PlanningError
        As :func:`plan_trajectory` does for the same input.
    """
    return summarize_trajectory(*_plan_for_grid(inp, t_s))


def _plan_for_grid(
    inp: PlannerInput, t_s: npt.ArrayLike | None
) -> tuple[PlannedPath, HexicProfile, npt.ArrayLike]:
    path, profile = _plan_profile(inp)
    if t_s is None:
        _check_samples(inp, profile)
        t_s = time_grid(profile.duration_s, inp.rate_hz)
    return path, profile, t_s


def _plan_profile(inp: PlannerInput) -> tuple[PlannedPath, HexicProfile]:
    errors = inp.validate()
    if errors:
        raise PlanningError(errors)
    path = plan_path(inp.p_base_m, inp.q_base_tcp, inp.options)
    pin = ProfileInput(
        length_m=path.length_m,
        v_max_m_per_s=inp.v_max_m_per_s,
        t_acc_s=inp.t_acc_s,
        t_dec_s=inp.t_dec_s,
        duration_s=inp.duration_s,
        v_limit_m_per_s=inp.v_limit_m_per_s,
        a_limit_m_per_s2=inp.a_limit_m_per_s2,
    )
    errors = pin.validate()
    if errors:
        raise PlanningError(errors)
    return path, HexicProfile.from_input(pin)


def _check_samples(inp: PlannerInput, profile: HexicProfile) -> None:
    given = "duration_s" if inp.duration_s is not None else "v_max_m_per_s"
    message = samples_error(profile.duration_s, inp.rate_hz, inp.max_samples, given=given)
    if message is not None:
        raise PlanningError([message])


@dataclass(frozen=True)
class PlannedMotion:
    """A planned path and its speed profile on the time grid at ``rate_hz``, not yet sampled.

    Attributes
    ----------
    path, profile : the geometry and the speed profile
    rate_hz : float, the sample rate
    n_samples : int, samples on ``time_grid(profile.duration_s, rate_hz)``
    """

    path: PlannedPath
    profile: HexicProfile
    rate_hz: float
    n_samples: int


def plan_motion(inp: PlannerInput) -> PlannedMotion:
    """What :func:`plan_trajectory` does before it samples: for a trajectory sampled a window
    at a time (:func:`sample_window`), whose memory does not grow with its length.

    Raises
    ------
    PlanningError
        As :func:`plan_trajectory` does for the same input.
    """
    path, profile = _plan_profile(inp)
    _check_samples(inp, profile)
    n = sample_count(profile.duration_s, inp.rate_hz)
    return PlannedMotion(path=path, profile=profile, rate_hz=inp.rate_hz, n_samples=n)


def sample_window(motion: PlannedMotion, start: int, stop: int) -> Trajectory:
    """Samples ``start … stop - 1`` of the motion's time grid: the same numbers, bit for bit,
    as those rows of :func:`plan_trajectory`'s (every step of sampling is per sample).

    Its warnings are the path's and this window's; ``n_samples`` is the window's.
    """
    if not 0 <= start <= stop <= motion.n_samples:
        raise ValueError(f"window {start}…{stop} is outside 0…{motion.n_samples}")
    return sample_trajectory(motion.path, motion.profile, time_window(motion.rate_hz, start, stop))
