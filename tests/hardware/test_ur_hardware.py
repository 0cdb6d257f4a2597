"""The UR driver against a real arm: connect, read the state, servo in place for 1 s, stop.

Runs only when asked for and pointed at a robot::

    POLISHCELL_UR_HOST=ur10.cell POLISHCELL_UR_MODEL=cb3 .venv/bin/pytest -m hardware tests/hardware

``POLISHCELL_UR_MODEL`` is ``cb3`` (default, the paper's UR10, 125 Hz) or ``e-series``
(500 Hz). The arm must be powered, brakes released, in remote control, with nothing within
reach: the test commands the pose the arm already has, so it should not move, and checks that
it did not. It needs ur_rtde installed.

The end-to-end job at reduced force and speed (approach, contact, a short polish stroke,
retract against a plate) is tests/hardware/test_commissioning.py.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import cast

import numpy as np
import pytest

from drivers.ur import UrConfig, UrModel, UrRobot, UrTcpForceSensor
from tests.hardware import hold_pose

pytestmark = pytest.mark.hardware

HOST = os.environ.get("POLISHCELL_UR_HOST", "")
MODEL = os.environ.get("POLISHCELL_UR_MODEL", "cb3")


#: Still means still: RTDE's pose noise is far below these.
STILL_M = 0.5e-3
STILL_RAD = 5e-3


@pytest.fixture
def config() -> UrConfig:
    # In the fixture, not at import: with `-m 'not hardware'` the module is deselected
    # without a skip showing up in every run.
    if not HOST:
        pytest.skip("POLISHCELL_UR_HOST is not set: no UR robot to test")
    if MODEL not in ("cb3", "e-series"):
        pytest.fail(f"POLISHCELL_UR_MODEL must be cb3 or e-series (got {MODEL!r})", pytrace=False)
    pytest.importorskip("rtde_control", reason="ur_rtde is not installed")
    return UrConfig(host=HOST, model=cast(UrModel, MODEL))


@pytest.fixture
def robot(config: UrConfig) -> Iterator[UrRobot]:
    with UrRobot(config) as r:
        yield r


def test_connect_and_read_state(robot: UrRobot) -> None:
    state = robot.state()
    assert state.connected
    assert state.program_running, "the RTDE control script is not running"
    assert state.safety in ("normal", "reduced"), state.safety
    assert state.pose_base_tcp.shape == (6,)
    assert np.all(np.isfinite(state.pose_base_tcp))
    assert np.all(np.isfinite(state.speed_base_tcp))


def test_servo_in_place_for_one_second_then_stop(robot: UrRobot) -> None:
    start = robot.state().pose_base_tcp.copy()
    cycles = round(robot.rate_hz)
    states = hold_pose(robot, cycles)
    assert len(states) == cycles, f"stopped after {len(states)} cycles: {states[-1]}"
    assert robot.rejected_commands == 0
    assert robot.rejected_kicks == 0
    end = robot.state()
    assert end.safety in ("normal", "reduced")
    np.testing.assert_allclose(end.pose_base_tcp[:3], start[:3], atol=STILL_M)
    np.testing.assert_allclose(end.pose_base_tcp[3:], start[3:], atol=STILL_RAD)


def test_close_releases_the_robot(config: UrConfig) -> None:
    robot = UrRobot(config)
    with robot:
        hold_pose(robot, 10)
    assert robot.close_errors == []
    assert not robot.is_open
    # The script is gone and the arm can be connected to again.
    with UrRobot(config) as again:
        assert again.state().connected


@pytest.mark.skipif(MODEL != "e-series", reason="the TCP wrench is measured on e-Series only")
def test_tcp_force_sensor_reads_the_wrench(robot: UrRobot) -> None:
    with UrTcpForceSensor(robot) as sensor:
        sensor.start()
        sensor.bias()
        samples = [sensor.latest() for _ in range(10)]
        sensor.stop()
    assert all(s is not None for s in samples)
    assert [s.sequence for s in samples if s is not None] == list(range(1, 11))
    # Biased at rest: what is left is the sensor's noise, well under 10 N.
    last = samples[-1]
    assert last is not None
    assert np.all(np.isfinite(last.wrench_n))
    assert np.all(np.abs(last.wrench_n[:3]) < 10.0)
    assert sensor.health().faults == []
