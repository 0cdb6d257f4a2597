"""The safety monitor: every rule fires on the data that breaks it, and stays silent on clean
data (including data just inside each limit)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from app.worker.limits import SafetyLimits
from app.worker.safety import SafetyInput, SafetyMonitor

LIMITS = SafetyLimits()
DT = 0.002
POSE = np.array([0.4, -0.1, 0.01, 0.0, math.pi, 0.0])
COMMAND = POSE - np.array([0.0, 0.0, 0.002, 0.0, 0.0, 0.0])
AXIS = np.array([0.0, 0.0, -1.0])
_SAMPLES = itertools.count()


def clean(**changes: Any) -> SafetyInput:
    """A polishing tick with nothing wrong: 10 N on a 15 N cap, a fresh sample, the command
    2 mm below the plan along the axis (the controller's offset).

    Every call is a new sample (its time moves by a nanosecond) whose forces differ in their
    last digits, as a real sensor's noise makes them."""
    k = next(_SAMPLES) % 1000
    plan = POSE[:3].copy()
    command = COMMAND.copy()
    tick = SafetyInput(
        now_s=10.0,
        moving=True,
        period_s=DT,
        robot_connected=True,
        robot_safety="normal",
        robot_program_running=True,
        pose_act=command.copy(),
        sample_present=True,
        force_n=10.0,
        wrench_n=np.array([k * 1e-6, 0.0, -10.0, 0.0, 0.0, 0.0]),
        sample_t_s=10.0 - DT - k * 1e-9,
        sample_status=0,
        sensor_fault=None,
        missing_samples=0,
        job_force_cap_n=15.0,
        command=command,
        phase="polish",
        plan_position_m=plan,
        plan_axis=AXIS,
        plan_offset_m=0.002,
        contact_threshold_n=1.5,
    )
    return replace(tick, **changes)


@pytest.fixture
def monitor() -> SafetyMonitor:
    return SafetyMonitor(LIMITS, DT)


def test_clean_data_passes(monitor: SafetyMonitor) -> None:
    for _ in range(1000):
        assert monitor.check(clean()) is None


def test_clean_data_just_inside_every_limit_passes(monitor: SafetyMonitor) -> None:
    cmd = clean().command
    assert cmd is not None
    edge = clean(
        force_n=14.99,
        sample_t_s=10.0 - LIMITS.sensor_stale_s + 1e-6,
        missing_samples=LIMITS.max_sequence_gap,
        period_s=LIMITS.overrun_factor * DT,
        plan_offset_m=0.002 + LIMITS.max_path_deviation_m * 0.99,
        command=cmd,
    )
    assert monitor.check(edge) is None


def test_nothing_commanded_while_idle_passes_even_without_a_sensor(monitor: SafetyMonitor) -> None:
    idle = clean(
        moving=False,
        sample_present=False,
        force_n=math.nan,
        wrench_n=None,
        sensor_fault="no data",
        robot_safety="protective_stop",
        robot_program_running=False,
        command=None,
        phase=None,
        job_force_cap_n=None,
    )
    assert monitor.check(idle) is None


RULES: list[tuple[str, dict[str, Any], str]] = [
    ("disconnected", {"robot_connected": False}, "robot disconnected"),
    ("emergency stop", {"robot_safety": "emergency_stop"}, "robot emergency stop"),
    ("protective stop", {"robot_safety": "protective_stop"}, "robot protective stop"),
    ("robot fault", {"robot_safety": "fault"}, "robot fault"),
    ("program", {"robot_program_running": False}, "program not running"),
    ("actual pose nan", {"pose_act": np.array([0.4, math.nan, 0, 0, 3, 0])}, "actual pose"),
    ("sensor fault", {"sensor_fault": "status error 0x80000000"}, "force sensor fault"),
    ("no sample", {"sample_present": False, "force_n": math.nan}, "no force sample"),
    ("status", {"sample_status": 0x80000001}, "status error 0x80000001"),
    ("stale", {"sample_t_s": 10.0 - 0.051}, "stale"),
    ("gap", {"missing_samples": LIMITS.max_sequence_gap + 1}, "sequence gap"),
    ("force nan", {"force_n": math.nan}, "non-finite force"),
    ("force inf", {"force_n": math.inf}, "non-finite force"),
    ("wrench nan", {"wrench_n": np.array([0, math.nan, -10.0, 0, 0, 0])}, "non-finite force"),
    ("job cap", {"force_n": 15.5}, "above the job's cap of 15 N"),
    ("job cap, pulling", {"force_n": -15.5}, "above the job's cap"),
    ("absolute cap", {"force_n": 151.0, "job_force_cap_n": None}, "absolute cap of 150 N"),
    (
        "command nan",
        {"command": np.array([0.4, -0.1, math.nan, 0, math.pi, 0])},
        "non-finite command",
    ),
    (
        "command inf",
        {"command": np.array([0.4, -0.1, 0.0, math.inf, math.pi, 0])},
        "non-finite command",
    ),
    (
        "workspace",
        {
            "command": np.array([0.4, -0.1, -0.25, 0, math.pi, 0]),
            "pose_act": np.array([0.4, -0.1, -0.2495, 0, math.pi, 0]),
            "plan_offset_m": 0.25,
        },
        "outside the workspace box",
    ),
    ("step", {"pose_act": COMMAND + np.array([0.0015, 0, 0, 0, 0, 0])}, "jumps 1.50 mm"),
    ("turn", {"pose_act": COMMAND + np.array([0, 0, 0, 0.0, -0.01, 0])}, "turns 0.0100 rad"),
    ("path", {"plan_offset_m": 0.002 + 0.021}, "from the plan"),
]


@pytest.mark.parametrize(("name", "change", "match"), RULES, ids=[r[0] for r in RULES])
def test_each_rule_fires(
    monitor: SafetyMonitor, name: str, change: dict[str, Any], match: str
) -> None:
    assert monitor.check(clean()) is None
    reason = monitor.check(clean(**change))
    assert reason is not None and match in reason, reason


def test_the_absolute_cap_holds_outside_jobs_too(monitor: SafetyMonitor) -> None:
    idle = clean(moving=False, command=None, phase=None, job_force_cap_n=None)
    assert monitor.check(replace(idle, force_n=149.0)) is None
    reason = monitor.check(replace(idle, force_n=-151.0))
    assert reason is not None and "absolute cap" in reason


def test_a_jog_is_held_to_the_absolute_cap_not_a_job_cap(monitor: SafetyMonitor) -> None:
    jog = clean(phase=None, job_force_cap_n=None, plan_position_m=None, plan_axis=None)
    assert monitor.check(replace(jog, force_n=100.0)) is None
    assert "absolute" in (monitor.check(replace(jog, force_n=160.0)) or "")


def test_overruns_fault_only_when_consecutive(monitor: SafetyMonitor) -> None:
    late = 1.6 * DT
    n = LIMITS.max_consecutive_overruns
    for _ in range(n - 1):
        assert monitor.check(clean(period_s=late)) is None
    assert monitor.check(clean(period_s=DT)) is None  # one good period resets the count
    for _ in range(n - 1):
        assert monitor.check(clean(period_s=late)) is None
    reason = monitor.check(clean(period_s=late))
    assert reason is not None and f"overran {n} periods in a row" in reason


def test_contact_loss_faults_after_the_limit_only_while_polishing(monitor: SafetyMonitor) -> None:
    ticks = round(LIMITS.contact_loss_s / DT)
    for _ in range(ticks):
        assert monitor.check(clean(force_n=0.5)) is None
    assert monitor.check(clean(force_n=1.6)) is None  # back in contact: the clock restarts
    for _ in range(ticks):
        assert monitor.check(clean(force_n=0.0)) is None
    reason = monitor.check(clean(force_n=0.0))
    assert reason is not None and "contact lost while polishing" in reason
    other = SafetyMonitor(LIMITS, DT)
    for _ in range(3 * ticks):
        assert other.check(clean(force_n=0.0, phase="retract")) is None


def test_the_step_check_compares_with_the_last_command_sent(monitor: SafetyMonitor) -> None:
    first = clean()
    assert first.command is not None
    monitor.sent(first.command)
    # The arm lags 5 mm behind (a servo delay), but the command moved 0.2 mm: fine.
    lagging = replace(first, pose_act=first.command + np.array([0.005, 0, 0, 0, 0, 0]))
    step = first.command + np.array([0.0002, 0, 0, 0, 0, 0])
    assert (
        monitor.check(
            replace(lagging, command=step, plan_position_m=POSE[:3] + np.array([0.0002, 0, 0]))
        )
        is None
    )
    jump = first.command + np.array([0.0015, 0, 0, 0, 0, 0])
    assert "jumps" in (monitor.check(replace(lagging, command=jump)) or "")
    monitor.sent(None)  # nothing sent last tick: compare with where the arm is
    assert "jumps" in (monitor.check(replace(lagging, command=step)) or "")


def test_a_flipped_rotation_vector_near_pi_is_not_a_turn(monitor: SafetyMonitor) -> None:
    cmd = clean().command
    assert cmd is not None
    flipped = cmd.copy()
    flipped[3:] = [0.0, -math.pi, 0.0]  # the same rotation as (0, π, 0)
    assert monitor.check(clean(command=flipped)) is None


def test_the_first_rule_broken_is_the_reason(monitor: SafetyMonitor) -> None:
    reason = monitor.check(clean(robot_safety="protective_stop", force_n=200.0))
    assert reason == "robot protective stop"


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="force_cap_n"):
        SafetyMonitor(SafetyLimits(force_cap_n=-1.0), DT)
    with pytest.raises(ValueError, match="nominal_period_s"):
        SafetyMonitor(LIMITS, 0.0)


# --- the rules of issue 14: a frozen sensor, a slow one, a push past the contact point ---------


def stream(
    monitor: SafetyMonitor, n: int, every: int = 1, t0: float = 10.0, **changes: Any
) -> list[str | None]:
    """``n`` ticks on the loop's clock with a new sample every ``every`` ticks (held between):
    each new sample's forces differ unless ``changes`` fixes the wrench."""
    reasons = []
    sample_t = t0
    for i in range(n):
        now = t0 + i * DT
        if i % every == 0:
            sample_t = now
        wrench = np.array([i * 1e-6, 0.0, -10.0, 0.0, 0.0, 0.0])
        tick = clean(now_s=now, sample_t_s=sample_t, wrench_n=wrench)
        reasons.append(monitor.check(replace(tick, **changes)))
    return reasons


def test_bit_identical_forces_while_pressing_are_a_frozen_sensor(monitor: SafetyMonitor) -> None:
    frozen = np.array([0.12, -0.03, -9.0, 0.0, 0.0, 0.0])
    n = LIMITS.frozen_sensor_samples
    reasons = stream(monitor, n, wrench_n=frozen, force_n=9.0)
    assert reasons[:-1] == [None] * (n - 1)
    last = reasons[-1]
    assert last is not None and "frozen" in last and f"{n} samples in a row" in last, last
    assert monitor.last_rule == "sensor"


def test_identical_forces_out_of_contact_or_outside_a_job_are_not_frozen() -> None:
    frozen = np.array([0.0, 0.0, -0.2, 0.0, 0.0, 0.0])
    below = SafetyMonitor(LIMITS, DT)  # 0.2 N: below the 1.5 N contact threshold
    assert set(stream(below, 200, wrench_n=frozen, force_n=0.2, phase="contact")) == {None}
    jog = SafetyMonitor(LIMITS, DT)
    changes = {"phase": None, "job_force_cap_n": None, "plan_position_m": None}
    assert set(stream(jog, 200, wrench_n=frozen, force_n=10.0, **changes)) == {None}


def test_a_held_sample_of_a_slower_sensor_is_not_a_repeat() -> None:
    """A 250 Hz sensor read at 500 Hz shows each sample twice, with the same time: neither
    frozen nor slow."""
    monitor = SafetyMonitor(LIMITS, DT, sensor_rate_hz=250.0)
    assert set(stream(monitor, 1000, every=2)) == {None}
    assert monitor.sensor_rate_hz() == pytest.approx(250.0)


def test_a_sensor_slowed_to_22_hz_is_a_rate_fault() -> None:
    """22 Hz instead of 500: every sample is fresh enough for the stale rule (45 ms < 50 ms),
    but the rate rule sees it within its window."""
    monitor = SafetyMonitor(LIMITS, DT)
    window = round(LIMITS.sensor_rate_window_s / DT)
    reasons = stream(monitor, window + 50, every=23)
    fired = [r for r in reasons if r is not None]
    assert reasons[: window - 1] == [None] * (window - 1)  # nothing until the window is full
    assert fired and "rate" in fired[0] and "expected 500 Hz" in fired[0], fired[:1]
    assert all("stale" not in r for r in fired)
    rate = monitor.sensor_rate_hz()
    assert rate is not None and 15.0 < rate < 30.0


def test_the_rate_rule_expects_at_most_one_sample_a_period() -> None:
    """A 1 kHz sensor on a 500 Hz loop delivers a new sample every tick: that is its full
    rate as the loop sees it. A cell whose sensor is declared at 100 Hz is held to 100 Hz."""
    fast = SafetyMonitor(LIMITS, DT, sensor_rate_hz=1000.0)
    assert fast.expected_sensor_rate_hz == pytest.approx(500.0)
    assert set(stream(fast, 300)) == {None}
    slow = SafetyMonitor(LIMITS, DT, sensor_rate_hz=100.0)
    assert set(stream(slow, 300, every=5)) == {None}
    fired = [r for r in stream(SafetyMonitor(LIMITS, DT, 100.0), 300, every=12) if r]
    assert fired and "below 50 % of the expected 100 Hz" in fired[0]


def test_the_push_beyond_the_contact_point_is_capped(monitor: SafetyMonitor) -> None:
    contact = 0.0004
    cap = LIMITS.max_push_beyond_contact_m
    at = clean(contact_offset_m=contact, plan_offset_m=contact + cap)
    assert monitor.check(at) is None
    past = clean(contact_offset_m=contact, plan_offset_m=contact + cap + 1e-4)
    reason = monitor.check(past)
    assert reason is not None and "offset" in reason and "beyond the contact point" in reason
    assert "(limit 5 mm)" in reason
    # Before contact (the guarded move) there is no contact point to measure from.
    assert monitor.check(clean(phase="contact", plan_offset_m=0.01)) is None


def test_backing_off_checks_only_the_robot_and_the_command(monitor: SafetyMonitor) -> None:
    """The back-off ignores the force (200 N, a stale or frozen sensor): it is what faulted.
    The robot's state and the command's own checks still hold it."""
    broken = clean(
        retracting=True,
        phase=None,
        job_force_cap_n=None,
        force_n=200.0,
        sample_t_s=0.0,
        sensor_fault="status error 0x80000000",
        plan_position_m=None,
        plan_axis=None,
    )
    assert monitor.check(broken) is None
    assert monitor.check(replace(broken, robot_safety="protective_stop")) == (
        "robot protective stop"
    )
    assert monitor.last_rule == "robot"
    outside = np.array([0.4, -0.1, 1.35, 0.0, math.pi, 0.0])
    reason = monitor.check(replace(broken, command=outside, pose_act=outside))
    assert reason is not None and "outside the workspace box" in reason
    assert monitor.last_rule == "command"


def test_above_the_cap_freedrive_and_a_jog_away_are_allowed(monitor: SafetyMonitor) -> None:
    idle = clean(moving=False, command=None, phase=None, job_force_cap_n=None, force_n=160.0)
    assert "absolute cap" in (monitor.check(idle) or "")
    assert monitor.last_rule == "force"
    assert monitor.check(replace(idle, freedrive=True)) is None
    jog = clean(phase=None, job_force_cap_n=None, plan_position_m=None, force_n=160.0)
    assert "absolute cap" in (monitor.check(jog) or "")
    assert monitor.check(replace(jog, away_from_part=True)) is None


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("i", range(6))
def test_a_non_finite_value_anywhere_in_a_pose_or_wrench_is_caught(i: int, bad: float) -> None:
    """The checks run on floats, element by element: each position must count."""
    for field, match in (
        ("command", "non-finite command"),
        ("pose_act", "non-finite actual pose"),
        ("wrench_n", "non-finite force"),
    ):
        monitor = SafetyMonitor(LIMITS, DT)
        tick = clean()
        values = getattr(tick, field).copy()
        values[i] = bad
        reason = monitor.check(replace(tick, **{field: values}))
        assert reason is not None and match in reason, (field, reason)


@pytest.mark.parametrize("axis", range(3))
@pytest.mark.parametrize("side", ["min", "max"])
def test_each_face_of_the_workspace_box_holds(axis: int, side: str) -> None:
    lo, hi = np.array(LIMITS.workspace_min_m), np.array(LIMITS.workspace_max_m)
    for beyond, inside in ((1e-6, False), (-1e-6, True)):
        command = COMMAND.copy()
        face = lo[axis] - beyond if side == "min" else hi[axis] + beyond
        command[axis] = face
        # The arm already there, the plan following: only the box can object.
        tick = clean(command=command, pose_act=command.copy(), plan_position_m=None)
        reason = SafetyMonitor(LIMITS, DT).check(tick)
        if inside:
            assert reason is None, reason
        else:
            assert reason is not None and "outside the workspace box" in reason, reason
