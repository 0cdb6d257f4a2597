"""Issue 14 §2 and §3 against the simulated cell, in virtual time: a frozen, a slow and an
under-reading sensor are faults; every fault in motion backs the tool off and frees the part;
above the force cap the tool can still be freed by a jog away from the part or by freedrive;
a shutdown ramps a job down and retracts."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from app.worker.commands import (
    Abort,
    CommandRefused,
    Fault,
    Freedrive,
    JobFinished,
    Jog,
    JogRefresh,
    ModeChanged,
    Shutdown,
    Snapshot,
    Stop,
)
from app.worker.limits import SafetyLimits
from core.planner import Trajectory
from drivers.base import FloatArray, ForceSample
from tests.worker.conftest import RATE_HZ, Rig, make_rig, start_job

PERIOD = 1.0 / RATE_HZ


class TamperedSensor:
    """The simulated sensor with a fault of a real one: ``frozen`` (the same wrench with fresh
    times and sequence numbers), ``every`` (only every n-th sample gets through: a slow
    sensor), ``scale`` (it reads too little)."""

    def __init__(self, inner: Any, clock: Any) -> None:
        self._inner = inner
        self._clock = clock
        self.frozen: FloatArray | None = None
        self.every = 1
        self.scale = 1.0
        self._reads = 0
        self._held: ForceSample | None = None
        self._sequence = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def __enter__(self) -> TamperedSensor:
        self._inner.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.close()

    def latest(self) -> ForceSample | None:
        sample: ForceSample | None = self._inner.latest()
        if sample is None:
            return None
        self._reads += 1
        if self.frozen is not None:
            self._sequence += 1
            return ForceSample(self.frozen.copy(), self._sequence, self._clock(), 0)
        if self.every > 1:
            if self._held is None or self._reads % self.every == 0:
                self._held = sample
            return self._held
        if self.scale != 1.0:
            return replace(sample, wrench_n=sample.wrench_n * self.scale)
        return sample


def tampered_rig(limits: SafetyLimits | None = None) -> tuple[Rig, TamperedSensor]:
    rig = make_rig(limits=limits)
    sensor = TamperedSensor(rig.cell.sensor, rig.vt.clock)
    rig.worker.sensor = sensor  # type: ignore[assignment]
    rig.worker.open()
    rig.tick(3)
    return rig, sensor


def finished(rig: Rig) -> list[JobFinished]:
    return rig.events_of(JobFinished)


def to_phase(rig: Rig, traj: Trajectory, phase: str, **kw: Any) -> None:
    rig.send(start_job(traj, **kw))
    rig.tick_until(lambda: rig.phase() == phase)


def run_to_end(rig: Rig, max_s: float = 20.0) -> list[float]:
    """Tick until the job has ended and the back-off (if any) has finished; the true
    penetration every tick, m."""
    pen = []
    end = rig.vt.now_s + max_s
    while not (finished(rig) and rig.worker.mode == "idle"):
        assert rig.vt.now_s < end, "the job did not end"
        rig.tick()
        pen.append(rig.cell.penetration_m)
    return pen


def assert_freed(rig: Rig, match: str) -> JobFinished:
    event = finished(rig)[0]
    assert event.state == "failed" and match in event.reason, event.reason
    assert "the tool backs off" in event.reason
    rig.tick(100)
    assert rig.cell.force_true_n == 0.0
    assert rig.cell.penetration_m < -0.002
    return event


# --- a frozen sensor ------------------------------------------------------------------------


def test_a_frozen_sensor_faults_and_the_tool_does_not_sink(trajectory: Trajectory) -> None:
    rig, sensor = tampered_rig()
    to_phase(rig, trajectory, "polish")
    rig.tick(100)
    pen_before = rig.cell.penetration_m
    sensor.frozen = np.array([0.05, -0.02, -9.0, 0.0, 0.0, 0.0])  # 9 N, forever
    pen = run_to_end(rig)
    event = assert_freed(rig, "frozen")
    assert f"{SafetyLimits().frozen_sensor_samples} samples in a row" in event.reason
    # 25 samples at 500 Hz: the controller had 50 ms to push on a 9 N reading.
    assert max(pen) < pen_before + 0.5e-3
    rig.worker.close()


def test_without_the_frozen_rule_the_offset_cap_still_bounds_the_sink(
    trajectory: Trajectory,
) -> None:
    """The two rules back each other up: a frozen sensor with the frozen rule switched off
    is caught by the push cap, a few millimetres in."""
    limits = SafetyLimits(frozen_sensor_samples=10**9)
    rig, sensor = tampered_rig(limits)
    to_phase(rig, trajectory, "polish")
    rig.tick(100)
    sensor.frozen = np.array([0.05, -0.02, -9.0, 0.0, 0.0, 0.0])
    pen = run_to_end(rig)
    assert_freed(rig, "offset")
    cap = limits.max_push_beyond_contact_m
    assert max(pen) < cap + 0.001  # contact at ~0.3 mm, the servo's lag on top
    rig.worker.close()


def test_without_either_rule_a_frozen_sensor_sinks_the_tool(trajectory: Trajectory) -> None:
    """What the two rules prevent (the issue's 275 mm): with both off the tool goes on down."""
    limits = SafetyLimits(frozen_sensor_samples=10**9, max_push_beyond_contact_m=10.0)
    rig, sensor = tampered_rig(limits)
    to_phase(rig, trajectory, "polish")
    rig.tick(100)
    sensor.frozen = np.array([0.05, -0.02, -9.0, 0.0, 0.0, 0.0])
    pen = run_to_end(rig)
    # The job ends "done", having pressed the tool far into the part.
    assert finished(rig)[0].state == "done"
    assert max(pen) > 0.01  # 13.7 mm, 68 N on this 3 s path
    rig.worker.close()


# --- a slow sensor --------------------------------------------------------------------------


def test_a_sensor_that_slows_to_22_hz_faults_on_its_rate(trajectory: Trajectory) -> None:
    rig, sensor = tampered_rig()
    to_phase(rig, trajectory, "polish")
    rig.tick(50)
    sensor.every = 23  # 500 / 23: 22 Hz, each sample 44 ms old at most (the stale limit: 50)
    t0 = rig.vt.now_s
    run_to_end(rig)
    event = assert_freed(rig, "rate")
    assert "expected 500 Hz" in event.reason and "stale" not in event.reason
    assert event.t - t0 <= SafetyLimits().sensor_rate_window_s + 2 * PERIOD
    rig.worker.close()


# --- a push past the contact point -----------------------------------------------------------


def test_a_sensor_that_reads_too_little_is_stopped_by_the_push_cap(
    trajectory: Trajectory,
) -> None:
    """A sensor reading a third of the force: the controller pushes until it reads 10 N, which
    is 30 N on the part and 6 mm of depth. Every other rule passes that (the reading is at the
    recipe's force); the cap on the push beyond the contact point does not."""
    rig, sensor = tampered_rig()
    to_phase(rig, trajectory, "polish")
    rig.tick(50)
    sensor.scale = 1.0 / 3.0
    pen = run_to_end(rig)
    event = assert_freed(rig, "offset")
    assert "beyond the contact point" in event.reason and "(limit 5 mm)" in event.reason
    assert max(pen) < SafetyLimits().max_push_beyond_contact_m + 0.001
    rig.worker.close()


# --- the back-off ---------------------------------------------------------------------------


def test_the_back_off_shows_in_the_snapshots_and_ignores_stop(
    rig: Rig, trajectory: Trajectory
) -> None:
    to_phase(rig, trajectory, "polish")
    rig.tick(50)
    rig.cell.surface_shift_m = 0.004
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    rig.seen.clear()
    rig.tick(40)
    snaps = rig.events_of(Snapshot)
    assert snaps and snaps[-1].mode == "retract" and snaps[-1].pose_cmd is not None
    assert "above the job's cap" in (snaps[-1].fault or "")
    rig.send(Stop())  # the back-off is already the gentle end: it goes on
    rig.tick(10)
    assert rig.worker.mode == "retract"
    rig.tick_until(lambda: rig.worker.mode == "idle", max_s=5.0)
    assert rig.cell.force_true_n == 0.0


def test_abort_cuts_the_back_off_short_and_says_so(rig: Rig, trajectory: Trajectory) -> None:
    to_phase(rig, trajectory, "polish")
    rig.tick(50)
    rig.cell.surface_shift_m = 0.004
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    rig.tick(20)
    rig.send(Abort())
    rig.tick()
    servoed = len(rig.robot.servoed)
    last = rig.events_of(ModeChanged)[-1]
    assert last.mode == "idle"
    assert last.reason.startswith("aborted: the back-off stopped after")
    assert "may still be in contact" in last.reason
    rig.tick(100)
    assert len(rig.robot.servoed) == servoed


def test_a_protective_stop_during_the_back_off_holds_and_says_so(
    rig: Rig, trajectory: Trajectory
) -> None:
    to_phase(rig, trajectory, "polish")
    rig.tick(50)
    rig.cell.surface_shift_m = 0.004
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    rig.tick(20)
    rig.cell.arm.safety = "protective_stop"
    rig.tick()
    faults = rig.events_of(Fault)
    assert len(faults) == 2 and faults[1].job_id == 1
    assert faults[1].reason.startswith("the back-off stopped after")
    assert faults[1].reason.endswith(": robot protective stop")
    assert rig.worker.mode == "idle"
    servoed = len(rig.robot.servoed)
    rig.tick(100)
    assert len(rig.robot.servoed) == servoed


def test_a_fault_while_nothing_moves_does_not_move_the_robot(rig: Rig) -> None:
    rig.cell.surface_shift_m = 0.035  # the part pushed onto the resting tool: 160 N
    rig.tick(5)
    faults = rig.events_of(Fault)
    assert len(faults) == 1 and "absolute cap" in faults[0].reason
    assert "backs off" not in faults[0].reason
    assert rig.worker.mode == "idle" and rig.robot.servoed == []


# --- above the cap: free the tool by a jog away or by freedrive --------------------------------


def pressed_above_the_cap(rig: Rig) -> None:
    rig.cell.surface_shift_m = 0.035  # the arm rests 3 mm above: now 32 mm in, 160 N
    rig.tick(3)
    assert rig.cell.force_true_n > SafetyLimits().force_cap_n


@pytest.mark.parametrize(
    ("jog", "what"),
    [
        (Jog(linear_m_per_s=(0.0, 0.0, -0.01)), "into the part"),
        (Jog(linear_m_per_s=(0.01, 0.0, 0.0)), "along the part"),
        (Jog(linear_m_per_s=(0.0, 0.0, 0.01), angular_rad_per_s=(0.1, 0.0, 0.0)), "turning"),
        (Jog(linear_m_per_s=(0.0, 0.0, 0.01), frame="tool"), "into the part, tool frame"),
    ],
)
def test_above_the_cap_a_jog_that_is_not_straight_off_the_part_is_refused(
    rig: Rig, jog: Jog, what: str
) -> None:
    pressed_above_the_cap(rig)
    rig.send(jog)
    rig.tick()
    refused = rig.events_of(CommandRefused)
    assert [r.command for r in refused] == ["Jog"], what
    assert "only a jog straight away from the part" in refused[0].reason
    assert "above the absolute cap of 150 N" in refused[0].reason
    assert rig.worker.mode == "idle" and rig.robot.servoed == []


@pytest.mark.parametrize("frame", ["base", "tool"])
def test_above_the_cap_a_jog_away_from_the_part_frees_the_tool(rig: Rig, frame: str) -> None:
    pressed_above_the_cap(rig)
    faults = len(rig.events_of(Fault))  # the cap while idle, reported once
    # The tool points down: away from the part is up in the base frame, -z in the tool's.
    up = (0.0, 0.0, 0.05) if frame == "base" else (0.0, 0.0, -0.05)
    rig.send(Jog(linear_m_per_s=up, frame=frame))  # type: ignore[arg-type]
    for _ in range(20):  # held for 0.8 s: 40 mm
        rig.tick(20)
        rig.send(JogRefresh())
    assert rig.events_of(CommandRefused) == []
    assert len(rig.events_of(Fault)) == faults
    assert rig.cell.force_true_n == 0.0
    rig.tick_until(lambda: rig.worker.mode == "idle", max_s=1.0)


def test_above_the_cap_freedrive_is_allowed(rig: Rig) -> None:
    pressed_above_the_cap(rig)
    faults = len(rig.events_of(Fault))
    rig.send(Freedrive(on=True))
    rig.tick(50)
    assert rig.worker.mode == "freedrive" and rig.cell.arm.freedrive_on
    assert len(rig.events_of(Fault)) == faults
    assert rig.events_of(CommandRefused) == []
    rig.cell.move_to((0.4, -0.1, 0.05, 0.0, np.pi, 0.0))  # the operator lifts it off
    rig.tick(5)
    assert rig.cell.force_true_n == 0.0


def test_a_worker_asked_to_shut_down_from_a_signal_ramps_the_job_down(
    rig: Rig, trajectory: Trajectory
) -> None:
    to_phase(rig, trajectory, "polish")
    rig.tick(50)
    rig.worker.request_shutdown("the worker was sent SIGTERM")
    rig.tick()
    assert rig.phase() == "retract"
    while rig.worker.tick():
        pass
    rig.drain()
    event = finished(rig)[0]
    assert (event.state, event.reason) == ("stopped", "the worker was sent SIGTERM")
    assert rig.cell.force_true_n == 0.0
    assert rig.cell.penetration_m < -0.002  # retract_m (5 mm) from 2 mm deep


def test_a_shutdown_after_a_stop_keeps_the_stop_s_reason(rig: Rig, trajectory: Trajectory) -> None:
    to_phase(rig, trajectory, "polish")
    rig.send(Stop("stopped by the operator"))
    rig.tick(5)
    rig.send(Shutdown("the service was shut down (SIGTERM)"))
    while rig.worker.tick():
        pass
    rig.drain()
    assert [(e.state, e.reason) for e in finished(rig)] == [("stopped", "stopped by the operator")]
    assert rig.worker.exit_reason == "the service was shut down (SIGTERM)"
