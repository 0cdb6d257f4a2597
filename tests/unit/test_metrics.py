"""Run metrics on synthetic telemetry with known answers."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import metrics as mt

DT = 1e-3
F_PLATEAU = 10.0


def timeline(
    dt: float = DT, **seconds: float
) -> tuple[np.ndarray, np.ndarray, dict[str, tuple[int, int]]]:
    """Ticks ``t`` and phase labels for consecutive phases of the given lengths.

    Returns the tick range ``[start, stop)`` of each phase as well.
    """
    labels: list[str] = []
    ranges: dict[str, tuple[int, int]] = {}
    for name, length in seconds.items():
        n = round(length / dt)
        ranges[name] = (len(labels), len(labels) + n)
        labels += [name] * n
    return np.arange(len(labels)) * dt, np.array(labels), ranges


def standard_run() -> tuple[np.ndarray, np.ndarray, dict[str, tuple[int, int]], np.ndarray]:
    """Approach, contact, a 0.5 s ramp to 10 N, 3 s of polish, retract; returns ``F_d`` too."""
    t, phase, r = timeline(approach=0.2, contact=0.05, ramp=0.5, polish=3.0, retract=0.2)
    fd = np.zeros_like(t)
    r0, r1 = r["ramp"]
    fd[r0:r1] = F_PLATEAU * np.arange(1, r1 - r0 + 1) / (r1 - r0)
    fd[r["polish"][0] : r["polish"][1]] = F_PLATEAU
    return t, phase, r, fd


# --------------------------------------------------------------------------------------------
# Force
# --------------------------------------------------------------------------------------------


def test_force_error_of_a_known_sine_in_polish() -> None:
    t, phase, r, fd = standard_run()
    p0, p1 = r["polish"]
    amp = 0.7
    f = fd.copy()
    # 5 Hz over 3 s is 15 whole periods of 200 ticks, so the sampled mean of sin² is exactly ½
    # and a sample falls on each crest.
    f[p0:p1] += amp * np.sin(2 * np.pi * 5.0 * (t[p0:p1] - t[p0]))
    # Large errors outside the polish phase must not count.
    f[: r["ramp"][1]] = 0.0
    f[r["retract"][0] :] = 40.0
    m = mt.force_metrics(mt.Telemetry(t, phase, fd, f))
    assert m["force_rms_error_n"] == pytest.approx(amp / math.sqrt(2), rel=1e-9)
    assert m["force_max_abs_error_n"] == pytest.approx(amp, rel=1e-12)


def test_overshoot_peak_in_the_ramp() -> None:
    t, phase, r, fd = standard_run()
    f = fd.copy()
    f[r["ramp"][0] + 300] = 12.5
    f[r["approach"][0] + 10] = 30.0  # before contact: not part of the transition
    f[r["polish"][0] + 1500] = 14.0  # 1.5 s into polish: after the 1 s settle window
    f[r["retract"][0] + 5] = 50.0
    tel = mt.Telemetry(t, phase, fd, f)
    m = mt.force_metrics(tel)
    assert m["force_peak_n"] == 12.5
    assert m["force_overshoot_pct"] == pytest.approx(25.0, rel=1e-12)
    # The same spike 0.5 s into polish is inside the window; with no window it is not.
    f[r["polish"][0] + 500] = 13.0
    tel = mt.Telemetry(t, phase, fd, f)
    assert mt.force_metrics(tel)["force_peak_n"] == 13.0
    assert mt.force_metrics(tel, settle_window_s=0.0)["force_peak_n"] == 12.5


def test_overshoot_is_against_the_plateau_and_never_negative() -> None:
    t, phase, r, fd = standard_run()
    m = mt.force_metrics(mt.Telemetry(t, phase, fd, 0.9 * fd))
    assert m["force_peak_n"] == pytest.approx(9.0)
    assert m["force_overshoot_pct"] == 0.0
    # The plateau is F_d at the end of the ramp, even if polish later asks for more.
    fd2 = fd.copy()
    fd2[r["polish"][0] :] = 20.0
    f = fd.copy()
    f[r["ramp"][1] - 1] = 11.0
    m = mt.force_metrics(mt.Telemetry(t, phase, fd2, np.minimum(f, 11.0)))
    assert m["force_overshoot_pct"] == pytest.approx(10.0, rel=1e-12)


def first_order(t: np.ndarray, t0: float, tau: float) -> np.ndarray:
    return np.where(t >= t0, F_PLATEAU * (1.0 - np.exp(-(t - t0) / tau)), 0.0)


@pytest.mark.parametrize("tau", [0.02, 0.1, 0.35])
def test_first_order_settling_from_the_contact_phase(tau: float) -> None:
    t, phase, r = timeline(approach=0.2, contact=0.05, polish=3.0)
    t0 = t[r["contact"][0]]
    fd = np.where(t >= t0, F_PLATEAU, 0.0)
    tel = mt.Telemetry(t, phase, fd, first_order(t, t0, tau))
    ts = mt.force_metrics(tel)["settling_time_s"]
    expected = math.log(1 / 0.02) * tau
    # The first tick inside the band: late by less than one tick, never early.
    assert expected <= ts < expected + DT


def test_first_order_settling_from_the_contact_threshold() -> None:
    tau = 0.1
    t, phase, r = timeline(approach=0.2, polish=3.0)
    t0 = t[r["polish"][0]]
    fd = np.where(t >= t0, F_PLATEAU, 0.0)
    codes = [mt.PHASES.index(p) for p in phase]
    tel = mt.Telemetry(t, codes, fd, first_order(t, t0, tau))
    # No contact phase: contact starts when F first exceeds 0.5 N, at τ ln(10/9.5) after t0.
    expected = tau * (math.log(50.0) - math.log(10.0 / 9.5))
    assert mt.force_metrics(tel)["settling_time_s"] == pytest.approx(expected, abs=DT)
    expected = tau * (math.log(50.0) - math.log(10.0 / 8.0))
    ts = mt.force_metrics(tel, contact_threshold_n=2.0)["settling_time_s"]
    assert ts == pytest.approx(expected, abs=DT)


def test_settling_waits_for_the_last_excursion() -> None:
    t, phase, r = timeline(contact=0.1, polish=2.0)
    f = np.full_like(t, F_PLATEAU)
    f[r["polish"][0] + 700] = 10.5  # 5 % out, once, 0.8 s after contact
    ts = mt.force_metrics(mt.Telemetry(t, phase, np.full_like(t, F_PLATEAU), f))
    assert ts["settling_time_s"] == pytest.approx(0.801, abs=1e-12)


def test_never_settling_is_nan_and_null_in_json() -> None:
    t, phase, r, fd = standard_run()
    p0, p1 = r["polish"]
    f = fd.copy()
    f[p0:p1] += 0.3  # a 3 % steady-state error: never inside the 2 % band
    tel = mt.Telemetry(t, phase, fd, f)
    m = mt.all_metrics(tel)
    assert math.isnan(m["settling_time_s"])
    j = mt.metrics_to_jsonable(m)
    assert j["settling_time_s"] is None
    assert j["path_rms_error_mm"] is None  # no positions recorded
    text = json.dumps(j, allow_nan=False)
    assert '"settling_time_s": null' in text
    # Settled all through polish except the very last tick: still not settled.
    f = fd.copy()
    f[p1 - 1] = 11.0
    assert math.isnan(mt.force_metrics(mt.Telemetry(t, phase, fd, f))["settling_time_s"])


def test_contact_loss_time_counted_in_polish_only() -> None:
    t, phase, r, fd = standard_run()
    p0, _ = r["polish"]
    f = fd.copy()
    f[p0 + 100 : p0 + 120] = 0.0
    f[p0 + 2000 : p0 + 2017] = -0.3
    f[p0 + 500] = 1e-3  # light contact is still contact
    f[r["retract"][0] :] = 0.0  # off the part on purpose
    m = mt.force_metrics(mt.Telemetry(t, phase, fd, f))
    assert m["contact_lost_s"] == pytest.approx(37 * DT, rel=1e-9)
    m = mt.force_metrics(mt.Telemetry(t, phase, fd, fd))
    assert m["contact_lost_s"] == 0.0


def test_force_metrics_without_polish_are_nan() -> None:
    t, phase, _ = timeline(approach=0.1, retract=0.1)
    m = mt.force_metrics(mt.Telemetry(t, phase, np.zeros_like(t), np.zeros_like(t)))
    assert all(math.isnan(v) for v in m.values())


# --------------------------------------------------------------------------------------------
# Path and speed
# --------------------------------------------------------------------------------------------

THETA = math.radians(30.0)
AXIS = np.array([0.0, math.sin(THETA), math.cos(THETA)])
# Two unit vectors perpendicular to AXIS, written out rather than computed.
U1 = np.array([1.0, 0.0, 0.0])
U2 = np.array([0.0, math.cos(THETA), -math.sin(THETA)])


def path_run(offset: np.ndarray) -> tuple[mt.Telemetry, dict[str, tuple[int, int]]]:
    """A straight line along x at 50 mm/s; actual = planned + ``offset`` (shape (m, 3))."""
    t, phase, r, fd = standard_run()
    p_plan = np.zeros((t.size, 3))
    p_plan[:, 0] = 0.05 * t
    tel = mt.Telemetry(t, phase, fd, fd, p_plan_m=p_plan, p_act_m=p_plan + offset, tool_axis=AXIS)
    return tel, r


def test_offset_along_the_tool_axis_is_no_path_error() -> None:
    t, _, _, _ = standard_run()
    offset = 3e-3 * np.sin(7.0 * t)[:, None] * AXIS
    tel, _ = path_run(offset)
    m = mt.path_metrics(tel)
    assert m["path_rms_error_mm"] < 1e-12
    assert m["path_max_error_mm"] < 1e-12


def test_offset_in_the_tangent_plane_is_path_error_in_mm() -> None:
    t, _, r, _ = standard_run()
    p0, p1 = r["polish"]
    offset = np.tile(0.2e-3 * U1 + 3e-3 * AXIS, (t.size, 1))
    offset[p0 + 10] += 0.5e-3 * U2
    offset[: r["ramp"][1]] += 50e-3 * U2  # off the path before polish: not counted
    tel, _ = path_run(offset)
    m = mt.path_metrics(tel)
    n = p1 - p0
    assert m["path_max_error_mm"] == pytest.approx(math.hypot(0.2, 0.5), rel=1e-9)
    expected_rms = math.sqrt(((n - 1) * 0.2**2 + (0.2**2 + 0.5**2)) / n)
    assert m["path_rms_error_mm"] == pytest.approx(expected_rms, rel=1e-9)


unit_components = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(
    axis=st.tuples(unit_components, unit_components, unit_components).filter(
        lambda v: np.linalg.norm(v) > 0.1
    ),
    r=st.tuples(unit_components, unit_components, unit_components),
    along_mm=st.floats(-5.0, 5.0),
)
def test_path_error_is_the_part_normal_to_any_axis(
    axis: tuple[float, float, float], r: tuple[float, float, float], along_mm: float
) -> None:
    a = np.asarray(axis) / np.linalg.norm(axis)
    tangent = np.cross(a, r) * 1e-3  # perpendicular to a by construction, in m
    t, phase, _ = timeline(polish=0.01)
    p_plan = np.zeros((t.size, 3))
    p_act = p_plan + tangent + along_mm * 1e-3 * a
    ones = np.ones_like(t)
    tel = mt.Telemetry(t, phase, ones, ones, p_plan_m=p_plan, p_act_m=p_act, tool_axis=3.0 * a)
    m = mt.path_metrics(tel)
    assert m["path_max_error_mm"] == pytest.approx(np.linalg.norm(tangent) * 1e3, abs=1e-9)


def speed_run(scale: float) -> mt.Telemetry:
    """Polish at 50 mm/s after a 0.3 s speed-up, the actual ``scale`` × planned in cruise.

    The speed-up ends at 99 % of the cruise speed and is followed by 0.1 s at 99.7 %, which is
    inside the 0.5 % cruise band. The approach is planned faster. The actual tool stands still
    outside cruise and bobs along the tool axis throughout: none of that may count.
    """
    t, phase, r, fd = standard_run()
    p0, p1 = r["polish"]
    v = np.zeros_like(t)
    v[: r["approach"][1]] = 0.2
    v[p0:p1] = 0.05
    v[p0 : p0 + 300] = 0.99 * 0.05 * np.arange(300) / 299
    v[p0 + 300 : p0 + 400] = 0.997 * 0.05
    cruise = np.zeros(t.size - 1, dtype=bool)
    cruise[p0 + 300 : p1 - 1] = True
    step = np.where(cruise, scale * 0.5 * (v[:-1] + v[1:]) * DT, 0.0)
    p_act = np.zeros((t.size, 3))
    p_act[1:] = np.cumsum(step)[:, None] * U1
    p_act += 0.2e-3 * np.sin(2 * np.pi * 3.0 * t)[:, None] * AXIS
    return mt.Telemetry(t, phase, fd, fd, p_act_m=p_act, tool_axis=AXIS, v_plan_m_per_s=v)


def test_one_percent_fast_in_cruise() -> None:
    assert mt.speed_metrics(speed_run(1.01))["speed_rms_error_pct"] == pytest.approx(1.0, rel=1e-6)
    assert mt.speed_metrics(speed_run(0.98))["speed_rms_error_pct"] == pytest.approx(2.0, rel=1e-6)
    assert mt.speed_metrics(speed_run(1.0))["speed_rms_error_pct"] < 1e-6


def test_path_and_speed_are_nan_without_their_arrays() -> None:
    t, phase, _, fd = standard_run()
    tel = mt.Telemetry(t, phase, fd, fd)
    assert all(math.isnan(v) for v in mt.path_metrics(tel).values())
    assert math.isnan(mt.speed_metrics(tel)["speed_rms_error_pct"])
    tel = replace(speed_run(1.01), v_plan_m_per_s=np.zeros_like(t))
    assert math.isnan(mt.speed_metrics(tel)["speed_rms_error_pct"])


# --------------------------------------------------------------------------------------------
# Loop timing
# --------------------------------------------------------------------------------------------


def loop_run(periods_s: np.ndarray | None, nominal_s: float | None) -> mt.Telemetry:
    t, phase, _ = timeline(polish=0.01)
    ones = np.ones_like(t)
    return mt.Telemetry(t, phase, ones, ones, loop_period_s=periods_s, nominal_period_s=nominal_s)


def test_loop_periods_with_known_percentiles() -> None:
    periods = np.full(100, 1e-3)
    periods[37] = 5e-3
    m = mt.loop_metrics(loop_run(periods, 1e-3))
    assert m["loop_period_p50_us"] == pytest.approx(1000.0)
    # Linear between order statistics: rank 0.99 · 99 = 98.01, between 1000 µs and 5000 µs.
    assert m["loop_period_p99_us"] == pytest.approx(1040.0)
    assert m["loop_period_max_us"] == pytest.approx(5000.0)
    assert m["overruns"] == 1.0


def test_overruns_are_periods_over_one_and_a_half_nominal() -> None:
    rng = np.random.default_rng(7)
    periods = rng.permutation(500.5 + np.arange(1000)) * 1e-6  # 500.5 … 1499.5 µs
    m = mt.loop_metrics(loop_run(periods, 0.9e-3))
    assert m["loop_period_p50_us"] == pytest.approx(1000.0)
    assert m["loop_period_p99_us"] == pytest.approx(500.5 + 0.99 * 999)
    assert m["loop_period_max_us"] == pytest.approx(1499.5)
    assert m["overruns"] == 150.0  # 1350.5 … 1499.5 µs exceed 1350 µs
    assert mt.loop_metrics(loop_run(periods, 1e-3))["overruns"] == 0.0
    assert math.isnan(mt.loop_metrics(loop_run(periods, None))["overruns"])
    assert all(math.isnan(v) for v in mt.loop_metrics(loop_run(None, 1e-3)).values())
    assert all(math.isnan(v) for v in mt.loop_metrics(loop_run(np.array([]), 1e-3)).values())


# --------------------------------------------------------------------------------------------
# all_metrics, JSON
# --------------------------------------------------------------------------------------------


def test_all_metrics_has_every_name_in_order() -> None:
    tel = replace(speed_run(1.01), loop_period_s=np.full(10, 1e-3), nominal_period_s=1e-3)
    m = mt.all_metrics(tel, settle_window_s=0.5)
    assert tuple(m) == mt.METRIC_NAMES
    assert m["samples"] == tel.t_s.size
    assert m["speed_rms_error_pct"] == pytest.approx(1.0, rel=1e-6)
    minimal = mt.all_metrics(mt.Telemetry([0.0], ["approach"], [0.0], [0.0]))
    assert tuple(minimal) == mt.METRIC_NAMES
    assert len(set(mt.METRIC_NAMES)) == len(mt.METRIC_NAMES) == 14
    with pytest.raises(ValueError, match="settle_window"):
        mt.all_metrics(tel, settle_windows_s=1.0)


def test_jsonable_maps_non_finite_to_none_and_counts_to_int() -> None:
    j = mt.metrics_to_jsonable(
        {"samples": 12.0, "overruns": float("nan"), "a": float("inf"), "b": -float("inf"), "c": 1.5}
    )
    assert j == {"samples": 12, "overruns": None, "a": None, "b": None, "c": 1.5}
    assert isinstance(j["samples"], int)
    assert json.dumps(j, allow_nan=False)


def test_integer_phases_give_the_same_metrics() -> None:
    t, phase, _, fd = standard_run()
    f = fd + 0.1 * np.sin(t)
    by_name = mt.all_metrics(mt.Telemetry(t, phase, fd, f))
    codes = np.array([mt.PHASES.index(p) for p in phase])
    by_code = mt.all_metrics(mt.Telemetry(t, codes, fd, f))
    assert mt.metrics_to_jsonable(by_name) == mt.metrics_to_jsonable(by_code)
    assert list(mt.Telemetry(t, codes, fd, f).phase) == list(phase)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def valid_fields() -> dict[str, Any]:
    n = 5
    return {
        "t_s": np.arange(n) * DT,
        "phase": ["contact", "ramp", "polish", "polish", "retract"],
        "force_desired_n": np.ones(n),
        "force_n": np.ones(n),
        "p_plan_m": np.zeros((n, 3)),
        "p_act_m": np.zeros((n, 3)),
        "tool_axis": np.tile([0.0, 0.0, 1.0], (n, 1)),
        "v_plan_m_per_s": np.ones(n),
        "loop_period_s": np.full(n - 1, DT),
        "nominal_period_s": DT,
    }


def test_valid_fields_are_accepted() -> None:
    tel = mt.Telemetry(**valid_fields())
    assert tel.samples == 5


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("t_s", np.zeros((5, 1))),
        ("t_s", np.array([0.0, 1e-3, 1e-3, 3e-3, 4e-3])),
        ("t_s", np.array([0.0, 1e-3, np.nan, 3e-3, 4e-3])),
        ("phase", ["contact", "ramp", "polishing", "polish", "retract"]),
        ("phase", [1, 2, 3, 3, 7]),
        ("phase", np.array([1, 2, 3, 3, -1])),
        ("phase", ["contact", "ramp", "polish", "polish"]),
        ("phase", [True, 2, 3, 3, 4]),
        ("phase", np.array([1.0, 2.0, 3.0, 3.0, 4.0])),
        ("force_desired_n", np.ones(4)),
        ("force_n", np.ones((5, 1))),
        ("force_n", np.array([1.0, np.inf, 1.0, 1.0, 1.0])),
        ("force_n", ["a", "b", "c", "d", "e"]),
        ("p_plan_m", np.zeros((5, 2))),
        ("p_act_m", np.zeros((4, 3))),
        ("tool_axis", np.zeros((5, 3))),
        ("tool_axis", np.zeros((3, 5))),
        ("v_plan_m_per_s", -np.ones(5)),
        ("loop_period_s", np.zeros((4, 1))),
        ("loop_period_s", np.zeros(4)),
        ("nominal_period_s", 0.0),
        ("nominal_period_s", float("nan")),
    ],
)
def test_bad_field_raises_naming_it(name: str, value: object) -> None:
    fields = valid_fields()
    fields[name] = value
    with pytest.raises(ValueError, match=name):
        mt.Telemetry(**fields)


def test_bad_options_raise() -> None:
    tel = mt.Telemetry(**valid_fields())
    with pytest.raises(ValueError, match="settle_window_s"):
        mt.force_metrics(tel, settle_window_s=-1.0)
    with pytest.raises(ValueError, match="contact_threshold_n"):
        mt.force_metrics(tel, contact_threshold_n=float("nan"))
    with pytest.raises(ValueError, match="unknown phase"):
        tel.in_phase("polishing")
