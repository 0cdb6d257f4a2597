"""The simulated cell as devices: contact force from the actual pose, the sensor model, the
path surface as the offline simulator sees it, seeding and the knobs. The full wrench with a
payload and a rotated sensor: tests/worker/test_gravity_hook.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.gravity import GRAVITY_M_PER_S2, Payload
from drivers.base import ForceSensor, Robot, SelfPaced, SimulatedSurface
from drivers.sim.devices import PART_THICKNESS_M, SimCell, SimCellConfig, WristSensorConfig
from drivers.sim.robot import SimRobotConfig
from drivers.ur import UrConfig, UrRobot

DOWN = (0.0, math.pi, 0.0)


def cell(**kw: object) -> SimCell:
    config = SimCellConfig(
        robot=SimRobotConfig(ideal=True),
        sensor=kw.pop("sensor", WristSensorConfig(noise_n=0.0)),  # type: ignore[arg-type]
        initial_pose=(0.4, -0.1, 0.01, *DOWN),
        **kw,  # type: ignore[arg-type]
    )
    c = SimCell(config, clock=lambda: 0.0)
    c.connect()
    c.sensor.connect()
    c.sensor.start()
    return c


def cycle(c: SimCell, pose: tuple[float, ...] | None = None) -> float:
    """One robot cycle; returns the sensor's force along the tool axis (-Fz)."""
    c.start_cycle()
    if pose is not None:
        c.servo(np.array(pose))
    c.wait_cycle()
    sample = c.sensor.latest()
    assert sample is not None
    return -float(sample.wrench_n[2])


def test_it_is_a_robot_and_its_sensor_a_force_sensor() -> None:
    c = cell()
    assert isinstance(c, Robot) and isinstance(c.sensor, ForceSensor)
    assert c.rate_hz == 500.0 and c.paces_itself is False
    # The optional capabilities the worker checks by type: a real arm simulates no part.
    assert isinstance(c, SimulatedSurface) and isinstance(c, SelfPaced)
    ur = UrRobot(UrConfig(host="192.0.2.1"))
    assert isinstance(ur, SelfPaced) and not isinstance(ur, SimulatedSurface)


def test_pressing_into_the_plane_gives_ke_times_the_depth() -> None:
    c = cell(ke_n_per_m=4000.0, plane_z_m=0.0)
    assert cycle(c) == 0.0  # 10 mm above
    assert cycle(c, (0.4, -0.1, -0.002, *DOWN)) == pytest.approx(8.0)
    assert c.force_true_n == pytest.approx(8.0) and c.penetration_m == pytest.approx(0.002)


def test_a_tilted_tool_presses_along_its_own_axis() -> None:
    c = cell(ke_n_per_m=1000.0)
    tilt = 0.3  # about the base y axis: the tool axis leans over by 0.3 rad
    cycle(c, (0.4, -0.1, -0.003, 0.0, math.pi - tilt, 0.0))
    assert c.penetration_m == pytest.approx(0.003 / math.cos(tilt), rel=1e-9)


def test_the_path_surface_gives_the_depth_along_the_plan() -> None:
    c = cell(ke_n_per_m=5000.0)
    m = 101
    p = np.c_[np.linspace(0.4, 0.5, m), np.full(m, -0.1), np.zeros(m)]
    axis = np.tile([0.0, 0.0, -1.0], (m, 1))
    depth = np.linspace(0.0, 0.002, m)  # the true surface falls away 2 mm along the path
    c.load_job_surface(p, axis, depth)
    assert cycle(c, (0.4, -0.1, -0.001, *DOWN)) == pytest.approx(5.0)
    assert cycle(c, (0.45, -0.1, -0.001, *DOWN)) == pytest.approx(0.0)  # 1 mm above it there
    assert cycle(c, (0.45, -0.1, -0.0015, *DOWN)) == pytest.approx(2.5)
    c.clear_surface()  # the job is over; the tool still presses on its part until it is off
    assert cycle(c, (0.45, -0.1, -0.0015, *DOWN)) == pytest.approx(2.5)
    assert cycle(c, (0.45, -0.1, 0.001, *DOWN)) == 0.0
    assert cycle(c, (0.45, -0.1, -0.0015, *DOWN)) == pytest.approx(7.5)  # the plane, now


def test_the_path_surface_exists_only_over_the_parts_footprint() -> None:
    """20 mm (the default margin) around the planned tool lines, square to the axis; beyond
    it, and through the part, free space: the plan's surface is no infinite sheet."""
    c = cell(ke_n_per_m=5000.0)
    m = 101
    p = np.c_[np.linspace(0.4, 0.5, m), np.full(m, -0.1), np.zeros(m)]
    axis = np.tile([0.0, 0.0, -1.0], (m, 1))
    c.use_job_surface(c.prepare_job_surface(p, axis, np.zeros(m)))
    assert cycle(c, (0.45, -0.1 + 0.019, -0.002, *DOWN)) == pytest.approx(10.0)  # on its rim
    assert cycle(c, (0.45, -0.1 + 0.021, -0.002, *DOWN)) == 0.0  # just beside the part
    assert c.penetration_m == -math.inf
    assert cycle(c, (0.519, -0.1, -0.002, *DOWN)) == pytest.approx(10.0)  # round its end
    assert cycle(c, (0.5, -0.1 + 0.015, -0.002, *DOWN)) == pytest.approx(10.0)
    assert cycle(c, (0.5 + 0.015, -0.1 + 0.015, -0.002, *DOWN)) == 0.0  # 21 mm from the end
    # The arm's home, far from the part and 87 mm "into" the plane of its first tool line.
    assert cycle(c, (0.4 - 0.9, 0.3, -0.087, *DOWN)) == 0.0
    assert cycle(c, (0.5, -0.1, -PART_THICKNESS_M + 0.001, *DOWN)) > 400.0
    assert cycle(c, (0.5, -0.1, -PART_THICKNESS_M - 0.001, *DOWN)) == 0.0  # through it


def test_a_workpiece_box_ends_the_part_where_the_mesh_ends() -> None:
    """With a mesh's box, the band around the path is air past the part's edge: a path along
    a 60 mm wide plate's edge has material on one side only."""
    c = cell(ke_n_per_m=5000.0)
    m = 101
    p = np.c_[np.linspace(0.4, 0.5, m), np.full(m, -0.1), np.zeros(m)]
    axis = np.tile([0.0, 0.0, -1.0], (m, 1))
    plate = np.array([[0.35, -0.1, -0.01], [0.55, -0.04, 0.0]])  # the path runs along y = -0.1
    c.use_job_surface(c.prepare_job_surface(p, axis, np.zeros(m), plate))
    assert cycle(c, (0.4, -0.1 + 0.015, -0.002, *DOWN)) == pytest.approx(10.0)  # on the plate
    assert cycle(c, (0.4, -0.1 - 0.0005, -0.002, *DOWN)) == pytest.approx(10.0)  # its rounding
    assert cycle(c, (0.4, -0.1 - 0.015, -0.002, *DOWN)) == 0.0  # past its edge
    with pytest.raises(ValueError, match="bounds_m"):
        c.prepare_job_surface(p, axis, np.zeros(m), plate[::-1])


def test_an_approach_over_later_samples_does_not_move_the_search_on() -> None:
    """The tool is located forward from where it last pressed: passing in free space over the
    path's far end on the way to its start leaves the search at the start."""
    c = cell(ke_n_per_m=5000.0)
    m = 101
    p = np.c_[np.linspace(0.4, 0.5, m), np.full(m, -0.1), np.zeros(m)]
    axis = np.tile([0.0, 0.0, -1.0], (m, 1))
    depth = np.linspace(0.0, 0.002, m)  # the far end lies 2 mm deeper
    c.use_job_surface(c.prepare_job_surface(p, axis, depth))
    assert cycle(c, (0.5, -0.1, -0.001, *DOWN)) == 0.0  # over the far end, not touching
    assert cycle(c, (0.4, -0.1, -0.001, *DOWN)) == pytest.approx(5.0)  # the start: 1 mm in


def test_the_sensor_reads_the_payload_its_bias_and_quantises() -> None:
    payload = Payload(mass_kg=0.6, force_bias_n=np.array([0.0, 0.0, 0.3]))
    c = cell(sensor=WristSensorConfig(payload=payload, noise_n=0.0, quantisation_n=0.25))
    c.start_cycle()
    c.wait_cycle()
    sample = c.sensor.latest()
    assert sample is not None
    # Tool pointing down, 10 mm above the plane: the tool's weight pulls the sensor along +z.
    expected = 0.6 * GRAVITY_M_PER_S2 + 0.3
    assert sample.wrench_n[2] == pytest.approx(round(expected / 0.25) * 0.25)
    assert sample.wrench_n[2] != pytest.approx(expected)  # quantised
    np.testing.assert_allclose(sample.wrench_n[[0, 1, 3, 4, 5]], 0.0, atol=1e-12)


def test_a_slower_sensor_holds_its_reading_between_samples() -> None:
    c = cell(sensor=WristSensorConfig(noise_n=0.5, rate_hz=100.0))
    seqs = []
    for _ in range(20):
        cycle(c)
        sample = c.sensor.latest()
        assert sample is not None
        seqs.append(sample.sequence)
    assert seqs[:6] == [1, 1, 1, 1, 1, 2]


def test_same_seed_same_noise_and_another_seed_other_noise() -> None:
    def readings(seed: int) -> list[float]:
        c = cell(sensor=WristSensorConfig(noise_n=0.5), seed=seed)
        return [cycle(c) for _ in range(50)]

    assert readings(4) == readings(4)
    assert readings(4) != readings(5)
    assert np.std(readings(4)) == pytest.approx(0.5, rel=0.4)


def test_knobs_shift_silence_nan_and_status() -> None:
    c = cell(ke_n_per_m=5000.0)
    c.surface_shift_m = 0.012  # the part rises 12 mm: 2 mm into the tool 10 mm above it
    assert cycle(c) == pytest.approx(10.0)
    c.silent = True
    before = c.sensor.latest()
    cycle(c)
    assert c.sensor.latest() is before
    c.silent = False
    c.status_word = 0x80000000
    cycle(c)
    assert c.sensor.latest().status == 0x80000000  # type: ignore[union-attr]
    c.status_word = 0
    c.inject_nan = True
    cycle(c)
    assert "non-finite wrench" in c.sensor.health().faults


def test_a_realtime_arm_paces_itself() -> None:
    c = SimCell(SimCellConfig(robot=SimRobotConfig(realtime=True)))
    assert c.paces_itself is True


def test_bad_configuration_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="ke_n_per_m"):
        SimCell(SimCellConfig(ke_n_per_m=0.0))
    with pytest.raises(ValueError, match=r"robot\.rate_hz"):
        SimCell(SimCellConfig(robot=SimRobotConfig(rate_hz=-1.0)))
    with pytest.raises(ValueError, match=r"sensor\.torque_noise_nm"):
        SimCell(SimCellConfig(sensor=WristSensorConfig(torque_noise_nm=-1.0)))
    with pytest.raises(ValueError, match=r"sensor\.sensor_to_tool"):
        SimCell(SimCellConfig(sensor=WristSensorConfig(sensor_to_tool=(0, 0, math.nan, 0, 0, 0))))


@pytest.mark.parametrize("quantisation_n", [0.0, 0.01])
def test_a_weightless_payload_reads_bit_for_bit_what_the_full_sum_gives(
    quantisation_n: float,
) -> None:
    """The cell skips the gravity terms when the payload weighs nothing; that must change no
    bit of any reading, while the arm turns and presses (the twin takes the full sum)."""
    sensor = WristSensorConfig(noise_n=0.5, torque_noise_nm=0.01, quantisation_n=quantisation_n)
    fast, full = cell(sensor=sensor, seed=3), cell(sensor=sensor, seed=3)
    assert fast._weightless
    full._weightless = False
    for k in range(300):
        tilt = 0.3 * math.sin(k / 40.0)
        pose = (0.4, -0.1, 0.01 - 6e-5 * k, tilt, math.pi - tilt, 0.1 * tilt)
        cycle(fast, pose)
        cycle(full, pose)
        a, b = fast.sensor.latest(), full.sensor.latest()
        assert a is not None and b is not None
        assert a.wrench_n.tolist() == b.wrench_n.tolist()
    assert fast.force_true_n > 0.0  # it did press


def test_a_payload_with_weight_takes_the_full_sum() -> None:
    assert not cell(sensor=WristSensorConfig(payload=Payload(mass_kg=0.6)))._weightless
    bias = Payload(force_bias_n=np.array([0.0, -0.0, 0.3]))
    assert not cell(sensor=WristSensorConfig(payload=bias))._weightless
