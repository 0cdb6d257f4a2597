"""Hexic speed profile along a path (Wahballa et al., *Machines* 2025, ABBIFC).

The path parameter ``s`` (arc length, m) runs from 0 to the path length ``S`` in three phases:

* acceleration on ``[0, t1]`` with ``a(t) = B t^2 (t - t1)^2``, ``B = 30 v_max / t1^5``;
* cruise at ``v_max`` on ``[t1, t2]``;
* deceleration on ``[t2, t3]`` with ``a(t) = C (t - t2)^2 (t - t3)^2``,
  ``C = -30 v_max / (t3 - t2)^5``.

Acceleration is a quartic, velocity a quintic and position a sextic per phase. Acceleration and
jerk vanish at ``0, t1, t2, t3`` and ``S = v_max (t3 + t2 - t1) / 2``. The peak acceleration of a
ramp of duration ``T`` is ``1.875 v_max / T``, reached at its midpoint.

Each ramp is written in its own normalised time ``u in [0, 1]``: velocity ``v_max h(u)`` with the
smoothstep ``h(u) = 10u^3 - 15u^4 + 6u^5`` and covered distance ``v_max T g(u)`` with
``g(u) = 2.5u^4 - 3u^5 + u^6``. The deceleration phase is the mirror image of an acceleration
ramp read backwards from ``t3``. The paper prints the deceleration velocity as an antiderivative
in absolute time without its integration constant; that expression is discontinuous at ``t2`` and
is deliberately not used here.

The planner interface follows ruckig: a :class:`ProfileInput` whose :meth:`ProfileInput.validate`
returns readable messages, and a :class:`HexicProfile` that is evaluated into a
:class:`ProfileSample`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.validation import Issue

FloatArray = npt.NDArray[np.float64]

__all__ = ["FloatArray", "HexicProfile", "ProfileInput", "ProfileSample"]

#: Peak acceleration of a hexic ramp is this factor times ``v_max / T_ramp`` (= 30/16).
PEAK_ACCELERATION_FACTOR = 1.875

#: Shortest acceleration or deceleration ramp accepted, s: far below any real one, far above
#: where 30 v / t1⁵ overflows.
MIN_RAMP_S = 1e-6

# Relative slack for feasibility comparisons, so that a path that is exactly long enough (or a
# ramp pair that exactly fills the duration) is not rejected because of one rounding error.
_REL_TOL = 1e-12

# Time resolution of time_at_length; the brief asks for 1e-12 s, bisection goes a decade finer.
_TIME_TOL_S = 1e-13


def _smoothstep(u: FloatArray) -> FloatArray:
    """Normalised ramp velocity ``h(u) = 10u^3 - 15u^4 + 6u^5`` (h(0) = 0, h(1) = 1)."""
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _ramp_distance(u: FloatArray) -> FloatArray:
    """Normalised ramp distance ``g(u) = 2.5u^4 - 3u^5 + u^6``, the integral of h (g(1) = 1/2)."""
    u2 = u * u
    return u2 * u2 * (2.5 + u * (-3.0 + u))


def _invert_ramp_distance(y: FloatArray, ramp_s: float) -> FloatArray:
    """Solve ``g(u) = y`` for ``u in [0, 1]``, elementwise, with ``y in [0, 1/2]``.

    ``ramp_s`` is the longest ramp duration in s that ``u`` will be scaled by; it sets how many
    halvings reach _TIME_TOL_S. Bisection first because ``g'(0) = 0`` makes plain Newton crawl
    near the start of a ramp and can throw it out of [0, 1]; two Newton steps kept inside the
    final bracket then take the root from the bisection tolerance to float resolution.
    """
    lo = np.zeros_like(y)
    hi = np.ones_like(y)
    # Beyond ~60 halvings the bracket is at float resolution on [0, 1] and cannot shrink further.
    n_iter = min(60, max(1, math.ceil(math.log2(ramp_s / _TIME_TOL_S))))
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        below = _ramp_distance(mid) < y
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    u = 0.5 * (lo + hi)
    for _ in range(2):
        slope = _smoothstep(u)  # g' = h, positive inside the bracket unless it touches 0
        step = np.divide(_ramp_distance(u) - y, slope, out=np.zeros_like(u), where=slope > 0.0)
        u = np.clip(u - step, lo, hi)
    # The rest points are exact so that s = 0 and s = S map to t = 0 and t = t3 exactly.
    result: FloatArray = np.where(y <= 0.0, 0.0, np.where(y >= 0.5, 1.0, u))
    return result


def _as_time_array(x: float | npt.ArrayLike, name: str) -> FloatArray:
    arr = np.atleast_1d(np.asarray(x, dtype=np.float64))
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a scalar or a 1-D array (got shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def positive_number_error(name: str, value: object) -> str | None:
    """Why ``value`` is not a positive finite number (``"name: reason"``), or None if it is.

    ``None`` as the value is not an error: optional fields check their presence elsewhere.
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        return Issue(name, f"must be a number (got {value!r})")
    if not math.isfinite(value):
        return Issue(name, f"must be finite (got {value})")
    if value <= 0.0:
        return Issue(name, f"must be positive (got {value:g})")
    return None


@dataclass(frozen=True)
class ProfileInput:
    """Request for a hexic profile, in one of two equivalent forms.

    Speed-based form: ``length_m``, ``v_max_m_per_s``, ``t_acc_s``, ``t_dec_s``; the cruise time
    follows from the length. Time-based form: ``length_m``, ``duration_s`` (= t3), ``t_acc_s``,
    ``t_dec_s``; then ``t1 = t_acc_s``, ``t2 = duration_s - t_dec_s`` and ``v_max`` follows from
    the length. Exactly one of ``v_max_m_per_s`` and ``duration_s`` must be given.

    Parameters
    ----------
    length_m : float
        Path length S in m, > 0.
    v_max_m_per_s : float, optional
        Cruise speed in m/s, > 0 (speed-based form).
    t_acc_s : float
        Duration of the acceleration ramp in s, > 0 (the hexic has no zero-length ramp).
    t_dec_s : float
        Duration of the deceleration ramp in s, > 0.
    duration_s : float, optional
        Total duration t3 in s, >= t_acc_s + t_dec_s (time-based form).
    v_limit_m_per_s : float, optional
        Speed limit in m/s of the robot or process; the cruise speed must not exceed it.
    a_limit_m_per_s2 : float, optional
        Acceleration limit in m/s^2; the peak of either ramp must not exceed it.
    """

    length_m: float
    v_max_m_per_s: float | None = None
    t_acc_s: float | None = None
    t_dec_s: float | None = None
    duration_s: float | None = None
    v_limit_m_per_s: float | None = None
    a_limit_m_per_s2: float | None = None

    def validate(self) -> list[str]:
        """Check the request.

        Returns
        -------
        messages : list of str
            One readable message per problem, each naming the offending field; empty if the
            request describes a feasible profile.
        """
        messages: list[str] = []
        for name in (
            "length_m",
            "v_max_m_per_s",
            "t_acc_s",
            "t_dec_s",
            "duration_s",
            "v_limit_m_per_s",
            "a_limit_m_per_s2",
        ):
            msg = positive_number_error(name, getattr(self, name))
            if msg is not None:
                messages.append(msg)

        if self.v_max_m_per_s is not None and self.duration_s is not None:
            messages.append(Issue(("v_max_m_per_s", "duration_s"), "give either one, not both"))
        elif self.v_max_m_per_s is None and self.duration_s is None:
            messages.append(
                Issue(
                    ("v_max_m_per_s", "duration_s"), "give one of them (speed-based or time-based)"
                )
            )
        for name in ("t_acc_s", "t_dec_s"):
            ramp = getattr(self, name)
            if isinstance(ramp, float | int) and 0 < ramp < MIN_RAMP_S:
                # The hexic's coefficient is 30 v / t1⁵: a ramp of 1e-300 s overflows it.
                messages.append(Issue(name, f"must be at least {MIN_RAMP_S:g} s (got {ramp:g})"))
        if self.t_acc_s is None:
            messages.append(Issue("t_acc_s", "required (duration of the acceleration ramp in s)"))
        if self.t_dec_s is None:
            messages.append(Issue("t_dec_s", "required (duration of the deceleration ramp in s)"))
        v_max, duration = self.v_max_m_per_s, self.duration_s
        if messages or self.t_acc_s is None or self.t_dec_s is None:
            # The feasibility checks below need every number to be present and sane.
            return messages

        S = float(self.length_m)
        t_acc = float(self.t_acc_s)
        t_dec = float(self.t_dec_s)
        if v_max is not None:
            v_max = float(v_max)
            needed = v_max * (t_acc + t_dec) / 2.0
            if needed > S * (1.0 + _REL_TOL):
                messages.append(
                    Issue(
                        ("v_max_m_per_s", "t_acc_s", "t_dec_s"),
                        f"path of {S:.3f} m is too short to reach "
                        f"{v_max:g} m/s with ramps of {t_acc:g} s and {t_dec:g} s (needs at least "
                        f"{needed:.3f} m = v_max*(t_acc+t_dec)/2): lower the speed or shorten the "
                        "ramps",
                    )
                )
                return messages
            speed_clause = f"v_max_m_per_s {v_max:g} m/s"
        else:
            assert duration is not None  # exactly one of the two forms, checked above
            duration = float(duration)
            if t_acc + t_dec > duration * (1.0 + _REL_TOL):
                messages.append(
                    Issue(
                        ("t_acc_s", "t_dec_s", "duration_s"),
                        f"ramps of {t_acc:g} s + {t_dec:g} s = "
                        f"{t_acc + t_dec:g} s exceed the duration of {duration:g} s: the phases "
                        "overlap",
                    )
                )
                return messages
            v_max = 2.0 * S / (2.0 * duration - t_acc - t_dec)
            speed_clause = f"path of {S:.3f} m needs v_max {v_max:.4g} m/s in {duration:g} s"

        if self.v_limit_m_per_s is not None and v_max > self.v_limit_m_per_s:
            if self.duration_s is None:
                messages.append(
                    Issue(
                        "v_max_m_per_s",
                        f"{speed_clause} is above v_limit_m_per_s {self.v_limit_m_per_s:g}",
                    )
                )
            else:
                messages.append(
                    Issue(
                        "duration_s",
                        f"{speed_clause}, above v_limit_m_per_s "
                        f"{self.v_limit_m_per_s:g}; lengthen duration_s",
                    )
                )
        if self.a_limit_m_per_s2 is not None:
            peak = PEAK_ACCELERATION_FACTOR * v_max / min(t_acc, t_dec)
            if peak > self.a_limit_m_per_s2:
                messages.append(
                    Issue(
                        ("t_acc_s", "t_dec_s"),
                        f"peak acceleration 1.875*v_max/min(t_acc_s, t_dec_s) = "
                        f"{peak:.4g} m/s^2 "
                        f"(v_max {v_max:.4g} m/s) is above a_limit_m_per_s2 "
                        f"{self.a_limit_m_per_s2:g}; lengthen t_acc_s/t_dec_s or lower the speed",
                    )
                )
        return messages


@dataclass(frozen=True)
class ProfileSample:
    """Hexic profile evaluated at ``m`` instants.

    Attributes
    ----------
    t_s : array, shape (m,)
        Sample times in s.
    s_m : array, shape (m,)
        Path parameter (arc length) in m, in ``[0, length_m]``.
    v_m_per_s : array, shape (m,)
        Path speed ds/dt in m/s.
    a_m_per_s2 : array, shape (m,)
        Path acceleration in m/s^2.
    jerk_m_per_s3 : array, shape (m,)
        Path jerk in m/s^3.
    """

    t_s: FloatArray
    s_m: FloatArray
    v_m_per_s: FloatArray
    a_m_per_s2: FloatArray
    jerk_m_per_s3: FloatArray


@dataclass(frozen=True)
class HexicProfile:
    """Hexic (sextic-position) accelerate-cruise-decelerate profile.

    Build it with :meth:`from_speed`, :meth:`from_times` or :meth:`from_input`, which validate;
    the plain constructor only checks that the fields are mutually consistent.

    Attributes
    ----------
    length_m : float
        Path length S in m.
    v_max_m_per_s : float
        Cruise speed in m/s.
    t1_s : float
        End of acceleration in s.
    t2_s : float
        Start of deceleration in s (``t1_s <= t2_s``).
    t3_s : float
        End of motion in s.
    """

    length_m: float
    v_max_m_per_s: float
    t1_s: float
    t2_s: float
    t3_s: float

    def __post_init__(self) -> None:
        values = (self.length_m, self.v_max_m_per_s, self.t1_s, self.t2_s, self.t3_s)
        if not all(math.isfinite(x) for x in values):
            raise ValueError(f"HexicProfile fields must be finite (got {values})")
        if not (self.length_m > 0 and self.v_max_m_per_s > 0):
            raise ValueError("HexicProfile needs length_m > 0 and v_max_m_per_s > 0")
        if not (0.0 < self.t1_s <= self.t2_s < self.t3_s):
            raise ValueError(
                f"HexicProfile needs 0 < t1_s <= t2_s < t3_s (got {self.t1_s}, {self.t2_s}, "
                f"{self.t3_s})"
            )
        implied = self.v_max_m_per_s * (self.t3_s + self.t2_s - self.t1_s) / 2.0
        if abs(implied - self.length_m) > 1e-9 * self.length_m:
            raise ValueError(
                f"HexicProfile is inconsistent: v_max*(t3+t2-t1)/2 = {implied:.12g} m but "
                f"length_m = {self.length_m:.12g} m"
            )

    @classmethod
    def from_speed(
        cls, length_m: float, v_max_m_per_s: float, t_acc_s: float, t_dec_s: float
    ) -> HexicProfile:
        """Profile that cruises at a given speed.

        Parameters
        ----------
        length_m : float
            Path length in m.
        v_max_m_per_s : float
            Cruise speed in m/s.
        t_acc_s, t_dec_s : float
            Ramp durations in s.

        Raises
        ------
        ValueError
            With the :meth:`ProfileInput.validate` messages joined by ``"; "``.
        """
        return cls.from_input(
            ProfileInput(
                length_m=length_m, v_max_m_per_s=v_max_m_per_s, t_acc_s=t_acc_s, t_dec_s=t_dec_s
            )
        )

    @classmethod
    def from_times(cls, length_m: float, t1_s: float, t2_s: float, t3_s: float) -> HexicProfile:
        """Profile with given phase boundaries; the cruise speed follows from the length.

        Validated as the time-based :class:`ProfileInput` with ``t_acc_s = t1_s``,
        ``t_dec_s = t3_s - t2_s`` and ``duration_s = t3_s``.

        Parameters
        ----------
        length_m : float
            Path length in m.
        t1_s, t2_s, t3_s : float
            End of acceleration, start of deceleration and end of motion in s.

        Raises
        ------
        ValueError
            With the validation messages joined by ``"; "``.
        """
        inp = ProfileInput(length_m=length_m, t_acc_s=t1_s, t_dec_s=t3_s - t2_s, duration_s=t3_s)
        messages = inp.validate()
        if messages:
            raise ValueError(
                "; ".join(messages) + " (from_times: t_acc_s = t1_s, t_dec_s = t3_s - t2_s, "
                "duration_s = t3_s)"
            )
        # Keep the caller's t2 rather than t3 - (t3 - t2), which may differ by a rounding error.
        t1, t2, t3 = float(t1_s), float(t2_s), float(t3_s)
        v_max = 2.0 * float(length_m) / (t3 + t2 - t1)
        return cls(length_m=float(length_m), v_max_m_per_s=v_max, t1_s=t1, t2_s=t2, t3_s=t3)

    @classmethod
    def from_input(cls, inp: ProfileInput) -> HexicProfile:
        """Profile for a validated :class:`ProfileInput` (either form).

        Raises
        ------
        ValueError
            If ``inp.validate()`` reports problems; the messages are joined by ``"; "``.
        """
        messages = inp.validate()
        if messages:
            raise ValueError("; ".join(messages))
        # validate() has ruled out the missing values; the asserts narrow the types for mypy.
        assert inp.t_acc_s is not None and inp.t_dec_s is not None
        S = float(inp.length_m)
        t_acc = float(inp.t_acc_s)
        t_dec = float(inp.t_dec_s)
        if inp.v_max_m_per_s is not None:
            v_max = float(inp.v_max_m_per_s)
            # validate() allows a shortfall of one rounding error; clamp it to no cruise.
            cruise = max(0.0, S / v_max - (t_acc + t_dec) / 2.0)
            t1 = t_acc
            t2 = t_acc + cruise
            t3 = t2 + t_dec
        else:
            assert inp.duration_s is not None
            t3 = float(inp.duration_s)
            t1 = t_acc
            t2 = max(t1, t3 - t_dec)
            v_max = 2.0 * S / (t3 + t2 - t1)
        return cls(length_m=S, v_max_m_per_s=v_max, t1_s=t1, t2_s=t2, t3_s=t3)

    @property
    def duration_s(self) -> float:
        """Total duration t3 in s."""
        return self.t3_s

    @property
    def peak_acceleration_m_per_s2(self) -> float:
        """Largest magnitude of acceleration in m/s^2: ``1.875 v_max / min(t1, t3 - t2)``."""
        return PEAK_ACCELERATION_FACTOR * self.v_max_m_per_s / min(self.t1_s, self.t3_s - self.t2_s)

    def evaluate(self, t: float | npt.ArrayLike) -> ProfileSample:
        """Evaluate the profile.

        Parameters
        ----------
        t : float or array, shape (m,)
            Times in s. Before 0 the path is at rest at ``s = 0``; after t3 at rest at
            ``s = length_m``.

        Returns
        -------
        sample : ProfileSample
            Arrays of shape (m,) (m = 1 for a scalar ``t``).
        """
        t_arr = _as_time_array(t, "t").copy()
        v = self.v_max_m_per_s
        t1, t2, t3, S = self.t1_s, self.t2_s, self.t3_s, self.length_m
        T_dec = t3 - t2

        in_acc = t_arr < t1
        in_dec = t_arr > t2
        # One ramp coordinate r in [0, 1] per sample, so each polynomial is evaluated once: t / t1
        # while accelerating, and (t3 - t) / T_dec while decelerating, i.e. the deceleration read
        # backwards from t3 as a mirrored acceleration ramp. That mirror keeps v, a and S - s
        # relatively accurate as the path comes to rest, and makes s(t3) = S exactly. Clipping
        # sends the cruise to r = 1 and the rest before 0 and after t3 to r = 0, where the ramp
        # polynomials already take the right values (h(1) = 1, h(0) = g(0) = h'(0) = h''(0) = 0,
        # h'(1) = h''(1) = 0), so no further branches are needed.
        r = np.where(in_acc, t_arr * (1.0 / t1), (t3 - t_arr) * (1.0 / T_dec))
        np.clip(r, 0.0, 1.0, out=r)
        r2 = r * r
        q = r - r2  # r (1 - r), shared by h' and h''

        vel = r2 * r
        vel *= 10.0 + r * (-15.0 + 6.0 * r)  # h(r) = 10r^3 - 15r^4 + 6r^5
        vel *= v

        g = r2 * r2
        g *= 2.5 + r * (-3.0 + r)  # g(r) = 2.5r^4 - 3r^5 + r^6, the integral of h
        s = np.where(
            in_acc,
            (v * t1) * g,
            np.where(in_dec, S - (v * T_dec) * g, v * (t_arr - 0.5 * t1)),
        )

        # a = +-(v / T) h'(r) with h'(r) = 30 q^2; the sign flips on deceleration because r runs
        # backwards there, and the jerk keeps its sign because dr/dt flips twice.
        acc = q * q
        acc *= np.where(in_acc, 30.0 * v / t1, -30.0 * v / T_dec)
        jerk = q * (1.0 - 2.0 * r)  # h''(r) = 60 q (1 - 2r)
        jerk *= np.where(in_acc, 60.0 * v / (t1 * t1), 60.0 * v / (T_dec * T_dec))
        # The negative scale turns the exact zeros of the cruise and rest into -0.0; adding +0.0
        # maps them back to +0.0 so that logs and CSV exports do not show "-0".
        acc += 0.0
        jerk += 0.0
        return ProfileSample(t_s=t_arr, s_m=s, v_m_per_s=vel, a_m_per_s2=acc, jerk_m_per_s3=jerk)

    def time_at_length(self, s: float | npt.ArrayLike) -> FloatArray:
        """Invert s(t): the time at which the path parameter reaches ``s``.

        Parameters
        ----------
        s : float or array, shape (m,)
            Path parameters in m, in ``[0, length_m]``.

        Returns
        -------
        t : array, shape (m,)
            Times in s, in ``[0, t3]``. The bisection resolves each ramp to 1e-13 s and the
            cruise is inverted in closed form. As the path comes to rest near t3 the speed, and
            with it the sensitivity of s to t, goes to zero: an ``s`` known to one rounding
            error ``eps`` then pins t down only to about ``eps / v(t)``, which the result
            cannot beat (near 0 there is no such loss, because ``s`` itself is small there).

        Raises
        ------
        ValueError
            If some ``s`` is not finite or lies outside ``[0, length_m]``.
        """
        s_arr = _as_time_array(s, "s")
        S = self.length_m
        slack = _REL_TOL * S
        if np.any(s_arr < -slack) or np.any(s_arr > S + slack):
            raise ValueError(f"s must lie in [0, length_m = {S:g}] m")
        s_arr = np.clip(s_arr, 0.0, S)

        v = self.v_max_m_per_s
        t1, t2, t3 = self.t1_s, self.t2_s, self.t3_s
        T_dec = t3 - t2
        s1 = 0.5 * v * t1
        s2 = S - 0.5 * v * T_dec

        in_acc = s_arr < s1
        in_dec = s_arr > s2
        # One bisection for both ramps: the deceleration ramp, read backwards from t3, covers the
        # remaining distance S - s with the same normalised polynomial.
        y = np.where(in_acc, s_arr / (v * t1), np.where(in_dec, (S - s_arr) / (v * T_dec), 0.0))
        r = _invert_ramp_distance(np.clip(y, 0.0, 0.5), max(t1, T_dec))
        t = np.where(in_acc, t1 * r, np.where(in_dec, t3 - T_dec * r, t1 + (s_arr - s1) / v))
        return np.clip(t, 0.0, t3).astype(np.float64, copy=False)
