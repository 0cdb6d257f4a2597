"""Tests for core.profile: the hexic speed profile of Wahballa et al. (Machines 2025)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import cumulative_trapezoid, quad

from core.profile import HexicProfile, ProfileInput, ProfileSample

# Paper example: t1 = 1.8 s, t2 = 8.2 s, t3 = 10 s over 0.6 m.
PAPER = {"length_m": 0.6, "t1_s": 1.8, "t2_s": 8.2, "t3_s": 10.0}

HYPOTHESIS = settings(derandomize=True, database=None, deadline=None, max_examples=60)


def paper_profile() -> HexicProfile:
    return HexicProfile.from_times(**PAPER)


# A spread of shapes: the paper's, strongly asymmetric ramps both ways, no cruise at all, and a
# long slow path, so that a bug hidden by symmetry or by one scale shows up somewhere.
PROFILES = {
    "paper": HexicProfile.from_times(0.6, 1.8, 8.2, 10.0),
    "short_acc": HexicProfile.from_speed(0.864, 0.25, 0.2, 1.3),
    "short_dec": HexicProfile.from_speed(0.864, 0.25, 1.3, 0.2),
    "no_cruise": HexicProfile.from_speed(0.5, 0.5, 1.0, 1.0),
    "long_slow": HexicProfile.from_speed(3.0, 0.01, 7.0, 11.0),
}


@pytest.fixture(params=sorted(PROFILES))
def profile(request: pytest.FixtureRequest) -> HexicProfile:
    return PROFILES[request.param]


@st.composite
def profiles(draw: st.DrawFn) -> HexicProfile:
    v = draw(st.floats(0.005, 1.0))
    t_acc = draw(st.floats(0.02, 5.0))
    t_dec = draw(st.floats(0.02, 5.0))
    cruise = draw(st.floats(0.0, 20.0))
    length = v * (0.5 * t_acc + cruise + 0.5 * t_dec)
    return HexicProfile.from_speed(length, v, t_acc, t_dec)


def limits(p: HexicProfile, t0: float) -> tuple[ProfileSample, ProfileSample]:
    """Samples one float to the left and one to the right of t0."""
    return (
        p.evaluate(np.nextafter(t0, -math.inf)),
        p.evaluate(np.nextafter(t0, math.inf)),
    )


# --- the paper example -------------------------------------------------------------------------


def test_paper_example_v_max() -> None:
    p = paper_profile()
    assert p.v_max_m_per_s == pytest.approx(0.6 * 2 / (10 + 8.2 - 1.8), rel=1e-15)
    assert round(p.v_max_m_per_s, 4) == 0.0732
    assert p.duration_s == 10.0


def test_paper_example_time_based_input() -> None:
    inp = ProfileInput(length_m=0.6, duration_s=10.0, t_acc_s=1.8, t_dec_s=1.8)
    assert inp.validate() == []
    p = HexicProfile.from_input(inp)
    ref = paper_profile()
    assert p.t1_s == pytest.approx(1.8, abs=1e-15)
    assert p.t2_s == pytest.approx(8.2, abs=1e-14)
    assert p.v_max_m_per_s == pytest.approx(ref.v_max_m_per_s, rel=1e-14)


def test_matches_paper_acceleration_polynomials(profile: HexicProfile) -> None:
    """a(t) = B t^2 (t - t1)^2 and C (t - t2)^2 (t - t3)^2, written out as in the paper."""
    p = profile
    v, t1, t2, t3 = p.v_max_m_per_s, p.t1_s, p.t2_s, p.t3_s
    B = 30 * v / t1**5
    C = -30 * v / (t3 - t2) ** 5
    t_acc = np.linspace(0, t1, 101)
    t_dec = np.linspace(t2, t3, 101)
    scale = p.peak_acceleration_m_per_s2
    np.testing.assert_allclose(
        p.evaluate(t_acc).a_m_per_s2, B * t_acc**2 * (t_acc - t1) ** 2, rtol=0, atol=1e-13 * scale
    )
    np.testing.assert_allclose(
        p.evaluate(t_dec).a_m_per_s2,
        C * (t_dec - t2) ** 2 * (t_dec - t3) ** 2,
        rtol=0,
        atol=1e-13 * scale,
    )
    t_cruise = np.linspace(t1, t2, 11)
    np.testing.assert_array_equal(p.evaluate(t_cruise).v_m_per_s, v)
    np.testing.assert_array_equal(p.evaluate(t_cruise).a_m_per_s2, 0.0)


def test_length_formula(profile: HexicProfile) -> None:
    p = profile
    assert p.v_max_m_per_s * (p.t3_s + p.t2_s - p.t1_s) / 2 == pytest.approx(p.length_m, rel=1e-13)


# --- continuity and boundary values ------------------------------------------------------------


def test_continuous_at_phase_boundaries(profile: HexicProfile) -> None:
    for t0 in (profile.t1_s, profile.t2_s):
        left, right = limits(profile, t0)
        assert abs(left.s_m[0] - right.s_m[0]) <= 1e-12
        assert abs(left.v_m_per_s[0] - right.v_m_per_s[0]) <= 1e-12
        assert abs(left.a_m_per_s2[0] - right.a_m_per_s2[0]) <= 1e-12
        assert left.v_m_per_s[0] == pytest.approx(profile.v_max_m_per_s, rel=1e-12)


@HYPOTHESIS
@given(profiles())
def test_continuous_at_phase_boundaries_property(p: HexicProfile) -> None:
    for t0 in (0.0, p.t1_s, p.t2_s, p.t3_s):
        left, right = limits(p, t0)
        assert abs(left.s_m[0] - right.s_m[0]) <= 1e-12 * max(1.0, p.length_m)
        assert abs(left.v_m_per_s[0] - right.v_m_per_s[0]) <= 1e-12
        assert abs(left.a_m_per_s2[0] - right.a_m_per_s2[0]) <= 1e-12


def test_acceleration_and_jerk_vanish_at_phase_ends(profile: HexicProfile) -> None:
    p = profile
    ends = np.array([0.0, p.t1_s, p.t2_s, p.t3_s])
    sample = p.evaluate(ends)
    np.testing.assert_allclose(sample.a_m_per_s2, 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sample.jerk_m_per_s3, 0.0, rtol=0, atol=1e-12)
    # Also the one-sided limits, so that a formula wrong only inside a phase is caught too.
    for t0 in ends:
        for side in limits(p, float(t0)):
            assert abs(side.a_m_per_s2[0]) <= 1e-12
            assert abs(side.jerk_m_per_s3[0]) <= 1e-9


def test_end_values_and_clamping(profile: HexicProfile) -> None:
    p = profile
    sample = p.evaluate(np.array([-5.0, -1e-9, 0.0, p.t3_s, p.t3_s + 1e-9, p.t3_s + 100.0]))
    np.testing.assert_array_equal(sample.s_m, [0, 0, 0, p.length_m, p.length_m, p.length_m])
    for arr in (sample.v_m_per_s, sample.a_m_per_s2, sample.jerk_m_per_s3):
        np.testing.assert_array_equal(arr, 0.0)
    assert not np.any(np.signbit(sample.a_m_per_s2))


def test_sample_shapes_and_dtypes() -> None:
    p = paper_profile()
    scalar = p.evaluate(2.0)
    assert scalar.t_s.shape == (1,)
    sample = p.evaluate(np.linspace(0, 10, 7))
    for arr in (sample.t_s, sample.s_m, sample.v_m_per_s, sample.a_m_per_s2, sample.jerk_m_per_s3):
        assert arr.shape == (7,)
        assert arr.dtype == np.float64
    ints = p.evaluate([0, 5, 10])
    np.testing.assert_array_equal(ints.s_m[[0, 2]], [0.0, 0.6])


def test_evaluate_does_not_alias_the_caller_array() -> None:
    t = np.linspace(0, 10, 5)
    sample = paper_profile().evaluate(t)
    t[:] = -1.0
    assert sample.t_s[-1] == 10.0


def test_evaluate_rejects_bad_times() -> None:
    p = paper_profile()
    with pytest.raises(ValueError, match="1-D"):
        p.evaluate(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        p.evaluate([0.0, math.nan])


# --- integrals and derivatives -----------------------------------------------------------------


def test_integral_of_velocity_is_length(profile: HexicProfile) -> None:
    p = profile

    def speed(t: float) -> float:
        return float(p.evaluate(t).v_m_per_s[0])

    integral, _ = quad(speed, 0.0, p.t3_s, points=[p.t1_s, p.t2_s], epsabs=0, epsrel=1e-13)
    assert integral == pytest.approx(p.length_m, rel=1e-10)
    assert p.evaluate(p.t3_s).s_m[0] == p.length_m


def test_each_quantity_integrates_its_derivative_quad(profile: HexicProfile) -> None:
    """s(t) = int v, v(t) = int a, a(t) = int jerk, with adaptive quadrature."""
    p = profile
    breaks = [0.0, p.t1_s, p.t2_s, p.t3_s]
    # Quantity, its rate, and the size of the quantity for an absolute tolerance: several of
    # these integrals are exactly 0 (a over a whole ramp, jerk over a phase).
    chain = [
        ("s_m", "v_m_per_s", p.length_m),
        ("v_m_per_s", "a_m_per_s2", p.v_max_m_per_s),
        ("a_m_per_s2", "jerk_m_per_s3", p.peak_acceleration_m_per_s2),
    ]
    for t_end in np.linspace(0.0, p.t3_s, 13)[1:]:
        # Integrating piece by piece keeps quad on polynomials, which it integrates exactly.
        edges = [b for b in breaks if b < t_end] + [float(t_end)]
        for value, rate, scale in chain:

            def f(t: float, rate: str = rate) -> float:
                return float(getattr(p.evaluate(t), rate)[0])

            integral = sum(
                quad(f, lo, hi, epsabs=1e-13 * scale, epsrel=1e-13)[0]
                for lo, hi in itertools.pairwise(edges)
                if hi > lo
            )
            expected = getattr(p.evaluate(t_end), value)[0]
            assert integral == pytest.approx(expected, abs=1e-11 * scale), (value, t_end)


def test_cumulative_trapezoid_and_numerical_derivatives(profile: HexicProfile) -> None:
    p = profile
    t = np.linspace(0.0, p.t3_s, 400_001)
    sample = p.evaluate(t)
    dt = t[1] - t[0]
    chain = [sample.s_m, sample.v_m_per_s, sample.a_m_per_s2, sample.jerk_m_per_s3]
    for value, rate in itertools.pairwise(chain):
        scale = np.max(np.abs(value))
        integrated = value[0] + cumulative_trapezoid(rate, t, initial=0.0)
        np.testing.assert_allclose(integrated, value, rtol=0, atol=1e-7 * scale)
        # Central differences inside the phases (the jerk is only piecewise smooth).
        derivative = np.gradient(value, dt)
        rate_scale = np.max(np.abs(rate))
        interior = np.ones_like(t, dtype=bool)
        for b in (0.0, p.t1_s, p.t2_s, p.t3_s):
            interior &= np.abs(t - b) > 2 * dt
        np.testing.assert_allclose(
            derivative[interior], rate[interior], rtol=0, atol=1e-5 * rate_scale
        )


# --- shape of the profile ----------------------------------------------------------------------


def test_peak_acceleration_symmetric() -> None:
    p = paper_profile()
    expected = 1.875 * p.v_max_m_per_s / p.t1_s
    assert p.peak_acceleration_m_per_s2 == pytest.approx(expected, rel=1e-15)
    assert p.evaluate(p.t1_s / 2).a_m_per_s2[0] == pytest.approx(expected, rel=1e-14)
    assert p.evaluate((p.t2_s + p.t3_s) / 2).a_m_per_s2[0] == pytest.approx(-expected, rel=1e-14)
    a = p.evaluate(np.linspace(0, p.t3_s, 100_001)).a_m_per_s2
    assert np.max(np.abs(a)) <= expected * (1 + 1e-12)
    assert np.max(a) == pytest.approx(expected, rel=1e-6)


def test_asymmetric_ramps() -> None:
    t_acc, t_dec, v, length = 0.4, 1.6, 0.2, 0.9
    p = HexicProfile.from_speed(length, v, t_acc, t_dec)
    assert p.t1_s == t_acc
    assert p.t3_s - p.t2_s == pytest.approx(t_dec, rel=1e-14)
    assert p.evaluate(p.t3_s).s_m[0] == length
    # The shorter ramp sets the peak; each ramp peaks at 1.875 v / T at its own midpoint.
    assert p.peak_acceleration_m_per_s2 == pytest.approx(1.875 * v / t_acc, rel=1e-15)
    assert p.evaluate(t_acc / 2).a_m_per_s2[0] == pytest.approx(1.875 * v / t_acc, rel=1e-14)
    mid_dec = p.t2_s + t_dec / 2
    assert p.evaluate(mid_dec).a_m_per_s2[0] == pytest.approx(-1.875 * v / t_dec, rel=1e-13)
    # The distance covered by a ramp is v T / 2, whatever the other ramp does.
    assert p.evaluate(p.t1_s).s_m[0] == pytest.approx(v * t_acc / 2, rel=1e-14)
    assert length - p.evaluate(p.t2_s).s_m[0] == pytest.approx(v * t_dec / 2, rel=1e-12)
    mirrored = HexicProfile.from_speed(length, v, t_dec, t_acc)
    tt = np.linspace(0, p.t3_s, 1001)
    np.testing.assert_allclose(
        mirrored.evaluate(p.t3_s - tt).v_m_per_s, p.evaluate(tt).v_m_per_s, rtol=0, atol=1e-14
    )


@HYPOTHESIS
@given(profiles())
def test_s_is_monotone_and_v_nonnegative(p: HexicProfile) -> None:
    t = np.linspace(-0.1 * p.t3_s, 1.1 * p.t3_s, 20_001)
    sample = p.evaluate(t)
    assert np.all(np.diff(sample.s_m) >= 0.0)
    assert np.all(sample.v_m_per_s >= 0.0)
    assert np.all(sample.v_m_per_s <= p.v_max_m_per_s * (1 + 1e-15))
    assert np.all(np.abs(sample.a_m_per_s2) <= p.peak_acceleration_m_per_s2 * (1 + 1e-12))
    assert sample.s_m[0] == 0.0
    assert sample.s_m[-1] == p.length_m


@HYPOTHESIS
@given(profiles())
def test_from_speed_and_from_times_agree(p: HexicProfile) -> None:
    q = HexicProfile.from_times(p.length_m, p.t1_s, p.t2_s, p.t3_s)
    assert q.v_max_m_per_s == pytest.approx(p.v_max_m_per_s, rel=1e-12)
    t = np.linspace(0, p.t3_s, 257)
    a, b = p.evaluate(t), q.evaluate(t)
    np.testing.assert_allclose(b.s_m, a.s_m, rtol=0, atol=1e-12 * p.length_m)
    np.testing.assert_allclose(b.v_m_per_s, a.v_m_per_s, rtol=0, atol=1e-12 * p.v_max_m_per_s)
    scale = p.peak_acceleration_m_per_s2
    np.testing.assert_allclose(b.a_m_per_s2, a.a_m_per_s2, rtol=0, atol=1e-10 * scale)
    # And back: the time-based input with the same ramps reproduces the same schedule.
    r = HexicProfile.from_input(
        ProfileInput(
            length_m=p.length_m, duration_s=p.t3_s, t_acc_s=p.t1_s, t_dec_s=p.t3_s - p.t2_s
        )
    )
    assert r.v_max_m_per_s == pytest.approx(p.v_max_m_per_s, rel=1e-12)
    assert r.t2_s == pytest.approx(p.t2_s, rel=1e-12)


# --- time_at_length ----------------------------------------------------------------------------


def test_time_at_length_inverts_s(profile: HexicProfile) -> None:
    p = profile
    t = np.linspace(0.0, p.t3_s, 20_001)
    sample = p.evaluate(t)
    t_back = p.time_at_length(sample.s_m)
    # A rounding error eps in s only fixes t to about eps / v: unbounded as the path comes to
    # rest at t3, tight everywhere else and on the whole acceleration ramp (s small there).
    eps = 2 * np.spacing(p.length_m)
    bound = 1e-12 + eps / np.maximum(sample.v_m_per_s, 1e-300)
    assert np.all(np.abs(t_back - t) <= bound)
    acc = t < p.t1_s
    assert np.max(np.abs(t_back[acc] - t[acc])) <= 1e-12
    assert np.max(np.abs(t_back[t <= p.t2_s] - t[t <= p.t2_s])) <= 1e-12
    # From the s side the round trip is exact to rounding everywhere.
    np.testing.assert_allclose(p.evaluate(t_back).s_m, sample.s_m, rtol=0, atol=4 * eps)


@HYPOTHESIS
@given(profiles(), st.floats(0.0, 1.0))
def test_time_at_length_round_trip_property(p: HexicProfile, fraction: float) -> None:
    s = fraction * p.length_m
    t = p.time_at_length(s)
    assert t.shape == (1,)
    assert 0.0 <= t[0] <= p.t3_s
    assert p.evaluate(t).s_m[0] == pytest.approx(s, abs=8 * np.spacing(p.length_m))


def test_time_at_length_ends_and_errors() -> None:
    p = paper_profile()
    np.testing.assert_array_equal(p.time_at_length([0.0, p.length_m]), [0.0, p.t3_s])
    assert p.time_at_length(p.evaluate(p.t1_s).s_m)[0] == pytest.approx(p.t1_s, abs=1e-12)
    with pytest.raises(ValueError, match="length_m"):
        p.time_at_length(0.7)
    with pytest.raises(ValueError, match="length_m"):
        p.time_at_length(-0.01)
    with pytest.raises(ValueError, match="finite"):
        p.time_at_length(math.nan)


# --- validation --------------------------------------------------------------------------------

_SPEED = {"length_m": 0.6, "v_max_m_per_s": 0.1, "t_acc_s": 1.0, "t_dec_s": 1.0}
_TIME = {"length_m": 0.6, "duration_s": 10.0, "t_acc_s": 1.8, "t_dec_s": 1.8}


def _with(base: dict[str, float | None], **changes: float | None) -> ProfileInput:
    fields = dict(base)
    fields.update(changes)
    length = fields.pop("length_m")
    assert length is not None
    return ProfileInput(length_m=length, **fields)


def test_valid_inputs_have_no_messages() -> None:
    assert _with(_SPEED).validate() == []
    assert _with(_TIME).validate() == []
    assert _with(_SPEED, v_limit_m_per_s=0.1, a_limit_m_per_s2=0.1875).validate() == []


def test_boundary_cases_are_feasible() -> None:
    # Exactly long enough: no cruise at all.
    exact = _with(_SPEED, length_m=0.1)
    assert exact.validate() == []
    p = HexicProfile.from_input(exact)
    assert p.t2_s == p.t1_s
    # Ramps exactly filling the duration.
    fill = _with(_TIME, t_acc_s=4.0, t_dec_s=6.0)
    assert fill.validate() == []
    q = HexicProfile.from_input(fill)
    assert q.t1_s == q.t2_s == 4.0
    assert q.v_max_m_per_s == pytest.approx(2 * 0.6 / 10.0, rel=1e-15)


INVALID = {
    "both_forms": (
        _with(_SPEED, duration_s=10.0),
        ["v_max_m_per_s", "duration_s", "not both"],
    ),
    "neither_form": (_with(_SPEED, v_max_m_per_s=None), ["v_max_m_per_s", "duration_s"]),
    "negative_speed": (_with(_SPEED, v_max_m_per_s=-1.0), ["v_max_m_per_s: must be positive"]),
    "zero_speed": (_with(_SPEED, v_max_m_per_s=0.0), ["v_max_m_per_s: must be positive"]),
    "zero_length": (_with(_SPEED, length_m=0.0), ["length_m: must be positive"]),
    "negative_length": (_with(_TIME, length_m=-0.6), ["length_m: must be positive"]),
    "zero_t_acc": (_with(_SPEED, t_acc_s=0.0), ["t_acc_s: must be positive"]),
    "negative_t_dec": (_with(_TIME, t_dec_s=-1.0), ["t_dec_s: must be positive"]),
    "zero_duration": (_with(_TIME, duration_s=0.0), ["duration_s: must be positive"]),
    "missing_t_acc": (_with(_SPEED, t_acc_s=None), ["t_acc_s: required"]),
    "missing_t_dec": (_with(_TIME, t_dec_s=None), ["t_dec_s: required"]),
    "nan_length": (_with(_SPEED, length_m=math.nan), ["length_m: must be finite"]),
    "inf_speed": (_with(_SPEED, v_max_m_per_s=math.inf), ["v_max_m_per_s: must be finite"]),
    "nan_t_acc": (_with(_SPEED, t_acc_s=math.nan), ["t_acc_s: must be finite"]),
    "inf_t_dec": (_with(_TIME, t_dec_s=-math.inf), ["t_dec_s: must be finite"]),
    "nan_duration": (_with(_TIME, duration_s=math.nan), ["duration_s: must be finite"]),
    "nan_v_limit": (_with(_SPEED, v_limit_m_per_s=math.nan), ["v_limit_m_per_s: must be finite"]),
    "zero_a_limit": (_with(_SPEED, a_limit_m_per_s2=0.0), ["a_limit_m_per_s2: must be positive"]),
    "overlap": (
        _with(_TIME, duration_s=2.0, t_acc_s=1.5, t_dec_s=1.5),
        [
            "t_acc_s, t_dec_s, duration_s: ramps of 1.5 s + 1.5 s = 3 s exceed the duration of 2 s",
            "overlap",
        ],
    ),
    "too_short": (
        _with(_SPEED, length_m=0.6, v_max_m_per_s=0.5, t_acc_s=1.0, t_dec_s=1.5),
        ["v_max_m_per_s, t_acc_s, t_dec_s:", "too short", "0.625 m"],
    ),
    "speed_above_v_limit": (
        _with(_SPEED, v_max_m_per_s=0.3, v_limit_m_per_s=0.25),
        ["v_max_m_per_s 0.3", "above v_limit_m_per_s 0.25"],
    ),
    "duration_needs_speed_above_v_limit": (
        _with(
            _TIME, length_m=0.864, duration_s=3.0, t_acc_s=0.3, t_dec_s=0.3, v_limit_m_per_s=0.25
        ),
        ["duration_s", "path of 0.864 m needs v_max 0.32 m/s in 3 s", "v_limit_m_per_s 0.25"],
    ),
    "speed_above_a_limit": (
        _with(_SPEED, v_max_m_per_s=0.1, t_acc_s=0.5, a_limit_m_per_s2=0.3),
        ["peak acceleration", "0.375 m/s^2", "a_limit_m_per_s2 0.3", "t_acc_s"],
    ),
    "duration_above_a_limit": (
        _with(_TIME, t_dec_s=0.1, a_limit_m_per_s2=0.5),
        ["peak acceleration", "a_limit_m_per_s2 0.5", "t_dec_s"],
    ),
    "not_a_number": (
        ProfileInput(length_m="0.6", v_max_m_per_s=0.1, t_acc_s=1.0, t_dec_s=1.0),  # type: ignore[arg-type]
        ["length_m: must be a number"],
    ),
}


@pytest.mark.parametrize("case", sorted(INVALID))
def test_validate_messages(case: str) -> None:
    inp, phrases = INVALID[case]
    messages = inp.validate()
    assert messages, case
    assert any(all(phrase in m for phrase in phrases) for m in messages), messages
    with pytest.raises(ValueError) as excinfo:
        HexicProfile.from_input(inp)
    assert str(excinfo.value) == "; ".join(messages)


def test_validate_reports_every_problem_at_once() -> None:
    messages = ProfileInput(length_m=-1.0, v_max_m_per_s=math.nan, t_acc_s=0.0).validate()
    joined = "\n".join(messages)
    for field in ("length_m", "v_max_m_per_s", "t_acc_s", "t_dec_s"):
        assert field in joined


def test_limits_are_inclusive() -> None:
    inp = _with(_SPEED, v_max_m_per_s=0.1, v_limit_m_per_s=0.1, a_limit_m_per_s2=0.1875)
    assert inp.validate() == []


def test_from_speed_validates() -> None:
    with pytest.raises(ValueError, match="v_max_m_per_s: must be positive"):
        HexicProfile.from_speed(0.6, -0.1, 1.0, 1.0)
    with pytest.raises(ValueError, match="too short"):
        HexicProfile.from_speed(0.1, 0.5, 1.0, 1.0)
    with pytest.raises(ValueError, match="t_dec_s: must be positive"):
        HexicProfile.from_speed(0.6, 0.1, 1.0, 0.0)


def test_from_times_validates() -> None:
    with pytest.raises(ValueError, match=r"t_dec_s: must be positive.*t3_s - t2_s"):
        HexicProfile.from_times(0.6, 1.8, 10.0, 10.0)
    with pytest.raises(ValueError, match="t_acc_s: must be positive"):
        HexicProfile.from_times(0.6, 0.0, 8.2, 10.0)
    with pytest.raises(ValueError, match="overlap"):
        HexicProfile.from_times(0.6, 5.0, 4.0, 10.0)
    with pytest.raises(ValueError, match="length_m: must be finite"):
        HexicProfile.from_times(math.inf, 1.8, 8.2, 10.0)


def test_constructor_rejects_inconsistent_fields() -> None:
    with pytest.raises(ValueError, match="inconsistent"):
        HexicProfile(length_m=1.0, v_max_m_per_s=0.0732, t1_s=1.8, t2_s=8.2, t3_s=10.0)
    with pytest.raises(ValueError, match="t1_s <= t2_s"):
        HexicProfile(length_m=0.6, v_max_m_per_s=0.1, t1_s=2.0, t2_s=1.0, t3_s=7.0)
    ok = HexicProfile(length_m=0.6, v_max_m_per_s=1.2 / 16.4, t1_s=1.8, t2_s=8.2, t3_s=10.0)
    assert ok == paper_profile()


@pytest.mark.parametrize("field", ["t_acc_s", "t_dec_s"])
def test_a_vanishing_ramp_is_refused_before_it_overflows(field: str) -> None:
    kwargs = {"length_m": 0.6, "v_max_m_per_s": 0.05, "t_acc_s": 1.0, "t_dec_s": 1.0}
    kwargs[field] = 5e-324
    messages = ProfileInput(**kwargs).validate()
    assert any(m.startswith(f"{field}: must be at least") for m in messages)
