"""Fault drills on the simulated cell: each fault's effect, its delay on the cell's clock, the
checks of its value, and clear()."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.base import DriverError, FaultInjectable, ForceSample
from drivers.sim.devices import SimCell, SimCellConfig, WristSensorConfig
from drivers.sim.faults import FAULT_NAMES, FAULTS, FORCE_SPIKE_S, MAX_AFTER_S
from drivers.sim.robot import SimRobot, SimRobotConfig

DOWN = (0.0, math.pi, 0.0)
#: 2 mm into the plane z = 0: 10 N on the 5000 N/m surface.
PRESSED = (0.4, -0.1, -0.002, *DOWN)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def rig(noise_n: float = 0.0) -> tuple[SimCell, Clock]:
    clock = Clock()
    config = SimCellConfig(
        robot=SimRobotConfig(ideal=True),
        sensor=WristSensorConfig(noise_n=noise_n),
        initial_pose=PRESSED,
    )
    c = SimCell(config, clock=clock)
    c.connect()
    c.sensor.connect()
    c.sensor.start()
    return c, clock


def cycle(c: SimCell, clock: Clock) -> ForceSample | None:
    """One 2 ms cycle; the sensor's latest sample after it."""
    clock.t += c._dt
    c.start_cycle()
    c.wait_cycle()
    return c.sensor.latest()


def force(sample: ForceSample | None) -> float:
    assert sample is not None
    return -float(sample.wrench_n[2])


def test_the_simulated_cell_injects_faults_and_a_bare_arm_does_not() -> None:
    c, _ = rig()
    assert isinstance(c, FaultInjectable)
    assert not isinstance(SimRobot(), FaultInjectable)
    assert set(FAULT_NAMES) == set(FAULTS)


def test_sensor_frozen_repeats_the_reading_bit_for_bit_with_fresh_times() -> None:
    c, clock = rig(noise_n=0.5)
    before = cycle(c, clock)
    assert before is not None
    c.inject("sensor_frozen")
    samples = [cycle(c, clock) for _ in range(5)]
    assert all(s is not None for s in samples)
    for previous, s in zip([before, *samples], samples, strict=False):
        assert s is not None and previous is not None
        assert s.wrench_n.tobytes() == before.wrench_n.tobytes()
        assert s.t_s > previous.t_s and s.sequence == previous.sequence + 1
    c.clear()
    assert cycle(c, clock).wrench_n.tobytes() != before.wrench_n.tobytes()  # type: ignore[union-attr]


def test_sensor_silent_sends_nothing_new() -> None:
    c, clock = rig()
    last = cycle(c, clock)
    c.inject("sensor_silent")
    for _ in range(10):
        assert cycle(c, clock) is last
    c.clear()
    assert cycle(c, clock) is not last


def test_sensor_nan_latches_the_sensor_fault() -> None:
    c, clock = rig()
    cycle(c, clock)
    c.inject("sensor_nan")
    cycle(c, clock)
    assert c.sensor.faulted and c.sensor.fault_reason == "non-finite wrench"
    c.clear()  # the drill's end: the next job must not meet the latched fault
    assert not c.sensor.faulted
    assert force(cycle(c, clock)) == pytest.approx(10.0)


def test_sensor_rate_slows_the_samples_to_that_rate() -> None:
    c, clock = rig()
    first = cycle(c, clock)
    assert first is not None
    c.inject("sensor_rate", 30.0)  # not a divisor of 500 Hz: exact on average all the same
    seen = {cycle(c, clock).sequence for _ in range(5000)}  # type: ignore[union-attr]
    assert len(seen - {first.sequence}) == pytest.approx(300, abs=1)
    with pytest.raises(ValueError, match=r"^value: 500 Hz is not below the sensor's 500 Hz$"):
        c.inject("sensor_rate", 500.0)


def test_force_spike_adds_its_force_to_the_reading_for_a_short_time() -> None:
    c, clock = rig()
    assert force(cycle(c, clock)) == pytest.approx(10.0)
    c.inject("force_spike", 80.0)
    assert force(cycle(c, clock)) == pytest.approx(90.0)
    assert c.force_true_n == pytest.approx(10.0)  # the surface did not move
    for _ in range(round(FORCE_SPIKE_S / c._dt)):
        cycle(c, clock)
    assert force(cycle(c, clock)) == pytest.approx(10.0)


def test_surface_shift_moves_the_surface_towards_the_tool() -> None:
    c, clock = rig()
    c.inject("surface_shift", 0.003)
    assert force(cycle(c, clock)) == pytest.approx(25.0)
    assert c.force_true_n == pytest.approx(25.0)
    c.inject("surface_shift", -0.003)  # away: contact lost
    assert force(cycle(c, clock)) == 0.0


def test_protective_stop_and_link_lost_reach_the_arm() -> None:
    c, _clock = rig()
    c.inject("protective_stop")
    assert c.state().safety == "protective_stop"
    c.servo(np.array(PRESSED))
    assert c.arm.rejected_commands == 1
    c.inject("link_lost")
    assert not c.state().connected
    with pytest.raises(DriverError, match="link is down"):
        c.keepalive()
    c.clear()
    assert c.state().safety == "normal" and c.state().connected
    c.keepalive()


def test_after_s_counts_on_the_cells_clock() -> None:
    c, clock = rig()
    cycle(c, clock)
    c.inject("surface_shift", 0.002, after_s=0.1)
    assert [d.active for d in c.injected()] == [False]
    while clock.t < 0.098:
        assert force(cycle(c, clock)) == pytest.approx(10.0)
    assert force(cycle(c, clock)) == pytest.approx(10.0)  # t = 0.1 s: in effect from here
    assert force(cycle(c, clock)) == pytest.approx(20.0)
    assert [(d.fault, d.value, d.after_s, d.active) for d in c.injected()] == [
        ("surface_shift", 0.002, 0.1, True)
    ]


def test_reinjecting_replaces_and_clear_ends_every_drill() -> None:
    c, clock = rig()
    c.inject("sensor_silent")
    c.inject("surface_shift", 0.002)
    c.inject("sensor_silent", after_s=1.0)  # replaced: the sensor speaks until then
    assert not c.silent
    assert [d.fault for d in c.injected()] == ["surface_shift", "sensor_silent"]
    c.clear()
    assert c.injected() == [] and c.surface_shift_m == 0.0
    clock.t += 2.0
    assert force(cycle(c, clock)) == pytest.approx(10.0)  # the delayed drill is gone too


@pytest.mark.parametrize(
    ("fault", "value", "after_s", "message"),
    [
        ("bogus", None, None, r"^fault: 'bogus' is not one of sensor_frozen, "),
        ("sensor_nan", 1.0, None, r"^value: sensor_nan takes no value$"),
        ("force_spike", None, None, r"^value: force_spike needs a value in N \("),
        ("force_spike", math.nan, None, r"^value: must be a finite number of N"),
        ("force_spike", -5.0, None, r"^value: -5 N is out of range for force_spike: 0 < value"),
        ("surface_shift", 0.0, None, r"^value: 0 m is out of range for surface_shift: 0 < \|v"),
        ("surface_shift", 0.06, None, r"≤ 0.05 m$"),
        ("sensor_rate", 0.0, None, r"^value: 0 Hz is out of range for sensor_rate"),
        ("link_lost", None, -1.0, r"^after_s: must be 0 to 600 s \(got -1"),
        ("link_lost", None, MAX_AFTER_S * 2, r"^after_s: must be 0 to 600 s"),
        ("link_lost", None, math.inf, r"^after_s: "),
    ],
)
def test_bad_drills_are_refused_by_field_and_change_nothing(
    fault: str, value: float | None, after_s: float | None, message: str
) -> None:
    c, clock = rig()
    with pytest.raises(ValueError, match=message):
        c.inject(fault, value, after_s)  # type: ignore[arg-type]
    assert c.injected() == []
    assert force(cycle(c, clock)) == pytest.approx(10.0) and c.state().connected
