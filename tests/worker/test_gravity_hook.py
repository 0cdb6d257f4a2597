"""Gravity compensation in the loop: the simulated wrist sensor reads the payload's weight at
every orientation, the worker's hook (:mod:`app.worker.contact`) takes it off again, and a job
on the cell file's simulated cell runs on the compensated force."""

from __future__ import annotations

import math
import queue

import numpy as np
import pytest

from app.config.cell import CELLS_DIR, CellSpec, build_devices, load_cell_config
from app.worker.commands import Command, Event, JobFinished, ZeroSensor
from app.worker.contact import BaseFrameContactForce, WristContactForce, contact_force_for
from app.worker.loop import VirtualClock
from app.worker.runner import Worker, axial_force_n
from core.gravity import (
    GRAVITY_M_PER_S2,
    Payload,
    R_base_sensor_from_pose_base_tcp,
    compensate,
    wrench_tool_from_wrench_sensor,
)
from core.planner import Trajectory
from core.poses import matrix_from_rotvec, rotvec_from_matrix
from drivers.base import ForceSample, RobotState
from drivers.sim.devices import SimCell
from tests.worker.conftest import REST_POSE, start_job

DOWN = np.array([0.0, math.pi, 0.0])
KE = 5000.0
#: Pressed this far into the plane along the tool axis: KE × 2 mm = 10 N.
PEN_M = 0.002
SAMPLES = 200


def state_at(pose: np.ndarray) -> RobotState:
    return RobotState(np.asarray(pose, float), np.zeros(6), True, "normal", True)


def sample_of(wrench: np.ndarray) -> ForceSample:
    return ForceSample(np.asarray(wrench, float), 1, 0.0, 0)


def tilted(tilt_rad: float, towards_rad: float = 0.0, spin_rad: float = 0.0) -> np.ndarray:
    """A tool-down rotation vector tilted by ``tilt_rad`` (about a horizontal axis at
    ``towards_rad`` from base x) and spun by ``spin_rad`` about its own axis."""
    axis = np.array([math.cos(towards_rad), math.sin(towards_rad), 0.0])
    R = (
        matrix_from_rotvec(axis * tilt_rad)
        @ matrix_from_rotvec(DOWN)
        @ matrix_from_rotvec(np.array([0.0, 0.0, spin_rad]))
    )
    return np.asarray(rotvec_from_matrix(R), float)


ORIENTATIONS = [
    tilted(0.0),
    tilted(0.5, 0.0),
    tilted(0.9, 2.0, spin_rad=1.0),
    tilted(1.2, -2.5, spin_rad=-2.0),
]


def spec_from(text_changes: dict[str, str] | None = None, extra: str = "") -> CellSpec:
    text = (CELLS_DIR / "sim.toml").read_text()
    for old, new in (text_changes or {}).items():
        assert old in text
        text = text.replace(old, new)
    return load_cell_config(text=text + extra)


def pressed_cell(spec: CellSpec, seed: int = 0) -> SimCell:
    cell, _ = build_devices(spec, realtime=False, clock=lambda: 0.0, seed=seed)
    assert isinstance(cell, SimCell)
    cell.connect()
    cell.sensor.connect()
    cell.sensor.start()
    return cell


def press(cell: SimCell, rotvec: np.ndarray, pen_m: float = PEN_M) -> tuple[np.ndarray, float]:
    """The arm at ``rotvec``, ``pen_m`` into the plane z = 0 along its axis: the mean raw
    wrench over SAMPLES cycles and the spring's force."""
    axis = matrix_from_rotvec(rotvec)[:, 2]
    cell.arm.move_to(np.r_[0.4, -0.1, pen_m * axis[2], rotvec])
    readings = []
    for _ in range(SAMPLES):
        cell.start_cycle()
        cell.wait_cycle()
        sample = cell.sensor.latest()
        assert sample is not None
        readings.append(sample.wrench_n)
    return np.mean(readings, axis=0), cell.force_true_n


def compensated(
    hook: WristContactForce | BaseFrameContactForce, cell: SimCell, rotvec: np.ndarray
) -> tuple[float, float]:
    """The hook's mean over SAMPLES cycles pressed at ``rotvec``, and the spring's force."""
    axis = matrix_from_rotvec(rotvec)[:, 2]
    cell.arm.move_to(np.r_[0.4, -0.1, PEN_M * axis[2], rotvec])
    forces = []
    for _ in range(SAMPLES):
        cell.start_cycle()
        cell.wait_cycle()
        sample = cell.sensor.latest()
        assert sample is not None
        forces.append(hook(sample, cell.state()))
    return float(np.mean(forces)), cell.force_true_n


#: Mean of SAMPLES readings with 0.5 N noise: σ ≈ 0.035 N on each axis; 0.2 N is > 5σ.
TOL_N = 0.2


# -- the hook is core.gravity's composition ------------------------------------------------------


def reference(
    wrench: np.ndarray, pose: np.ndarray, payload: Payload, sensor_to_tool: np.ndarray
) -> float:
    R = R_base_sensor_from_pose_base_tcp(pose, sensor_to_tool)
    contact = compensate(wrench, R, payload)
    return -float(wrench_tool_from_wrench_sensor(contact, sensor_to_tool)[2])


def test_the_hook_is_compensate_then_the_tool_frame() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        payload = Payload(
            mass_kg=float(rng.uniform(0.0, 5.0)),
            com_sensor_m=rng.normal(0.0, 0.1, 3),
            force_bias_n=rng.normal(0.0, 3.0, 3),
            torque_bias_nm=rng.normal(0.0, 0.3, 3),
        )
        s2t = np.r_[rng.normal(0.0, 0.1, 3), rng.normal(0.0, 1.5, 3)]
        pose = np.r_[rng.normal(0.0, 0.5, 3), rng.normal(0.0, 1.8, 3)]
        wrench = rng.normal(0.0, 30.0, 6)
        hook = WristContactForce(payload, s2t)
        got = hook(sample_of(wrench), state_at(pose))
        assert got == pytest.approx(reference(wrench, pose, payload, s2t), abs=1e-9)


def test_a_non_finite_reading_or_pose_gives_nan() -> None:
    hook = WristContactForce(Payload(mass_kg=0.6), (0, 0, 0.14, 0, 0, 0))
    pose = np.r_[0.4, -0.1, 0.3, DOWN]
    assert math.isfinite(hook(sample_of(np.zeros(6)), state_at(pose)))
    for bad in (math.nan, math.inf, -math.inf):
        assert math.isnan(hook(sample_of(np.r_[0, 0, bad, 0, 0, 0]), state_at(pose)))
        assert math.isnan(hook(sample_of(np.zeros(6)), state_at(np.r_[pose[:3], 0, bad, 0])))
        base = BaseFrameContactForce()
        assert math.isnan(base(sample_of(np.r_[bad, 0, 0, 0, 0, 0]), state_at(pose)))


def test_the_default_hook_takes_and_ignores_the_state() -> None:
    sample = sample_of(np.r_[1.0, 2.0, -7.5, 0, 0, 0])
    assert axial_force_n(sample, state_at(np.r_[0, 0, 0, 0.3, 0.2, 0.1])) == 7.5
    assert axial_force_n(sample) == 7.5


# -- the simulated sensor reads the payload, the hook takes it off -----------------------------


def test_raw_fz_follows_the_payload_while_the_contact_force_stays_the_springs() -> None:
    spec = load_cell_config("sim")  # 0.6 kg, centre of mass 60 mm along the sensor's z
    cell = pressed_cell(spec)
    hook = contact_force_for(spec)
    weight = spec.payload.mass_kg * GRAVITY_M_PER_S2
    raw_fz = []
    for rotvec in ORIENTATIONS:
        mean, f_true = press(cell, rotvec)
        assert f_true == pytest.approx(KE * PEN_M)
        tilt = math.acos(-matrix_from_rotvec(rotvec)[2, 2])
        # The sensor is aligned with the tool: Fz is the weight's share along it, minus f.
        assert mean[2] == pytest.approx(weight * math.cos(tilt) - f_true, abs=TOL_N)
        raw_fz.append(mean[2])
        force, f_true = compensated(hook, cell, rotvec)
        assert force == pytest.approx(f_true, abs=TOL_N)
    # Across the orientations, the raw reading moves by (a share of) the payload's weight.
    assert max(raw_fz) - min(raw_fz) > 0.5 * weight


def test_a_sensor_rotated_on_the_tool_still_gives_the_axial_force() -> None:
    spec = spec_from(
        {
            "sensor_to_tool_mm_rad = [0.0, 0.0, 140.0, 0.0, 0.0, 0.0]": (
                "sensor_to_tool_mm_rad = [5.0, -8.0, 140.0, 1.0, -0.6, 1.9]"
            ),
            "com_mm = [0.0, 0.0, 60.0]": "com_mm = [12.0, -4.0, 60.0]",
            "force_bias_n = [0.0, 0.0, 0.0]": "force_bias_n = [1.5, -0.7, 2.0]",
        }
    )
    cell = pressed_cell(spec, seed=4)
    hook = contact_force_for(spec)
    for rotvec in ORIENTATIONS:
        mean, f_true = press(cell, rotvec)
        # The contact no longer lands on Fz alone...
        assert abs(mean[2] + f_true) > 1.0
        force, f_true = compensated(hook, cell, rotvec)
        # ...but the compensated force along the tool axis is the spring's.
        assert force == pytest.approx(f_true, abs=TOL_N)
    # Without the rotation, the same readings give the wrong force.
    aligned = WristContactForce(spec.payload, (*spec.sensor_to_tool[:3], 0.0, 0.0, 0.0))
    force, f_true = compensated(aligned, cell, ORIENTATIONS[1])
    assert abs(force - f_true) > 1.0


@pytest.mark.parametrize("rotvec", ORIENTATIONS[:3])
def test_a_mis_calibrated_payload_leaves_the_expected_residual(rotvec: np.ndarray) -> None:
    # The tool really weighs 0.7 kg and the sensor's z bias is 0.3 N off; the file says 0.6 kg.
    spec = spec_from({"bias_n = 0.0 ": "true_mass_kg = 0.7\nbias_n = 0.3 "})
    cell = pressed_cell(spec, seed=2)
    force, f_true = compensated(contact_force_for(spec), cell, rotvec)
    tool_axis = matrix_from_rotvec(rotvec)[:, 2]
    # The 0.1 kg the compensation misses pulls the tool along gravity: its share along the
    # axis reads as tension. The sensor is aligned with the tool, so the bias is on -f.
    residual = -0.1 * GRAVITY_M_PER_S2 * float(-tool_axis[2]) - 0.3
    assert force - f_true == pytest.approx(residual, abs=TOL_N)


def test_zeroing_with_the_tool_on_keeps_the_compensation_right() -> None:
    spec = load_cell_config("sim")
    cell = pressed_cell(spec, seed=5)
    hook = contact_force_for(spec)
    # Zeroed tilted and in free space (1 mm above the plane) ...
    press(cell, ORIENTATIONS[2], pen_m=-0.001)
    cell.sensor.bias()
    hook.sensor_biased(cell.state())
    force, _ = compensated(hook, cell, ORIENTATIONS[2])
    assert force == pytest.approx(KE * PEN_M, abs=TOL_N)
    # ... then pressed at other orientations: still the spring's force.
    for rotvec in (ORIENTATIONS[0], ORIENTATIONS[3]):
        force, f_true = compensated(hook, cell, rotvec)
        assert force == pytest.approx(f_true, abs=TOL_N)


def test_the_ur_tcp_wrench_is_read_along_the_actual_tool_axis() -> None:
    hook = contact_force_for(load_cell_config("ur10e"))
    assert isinstance(hook, BaseFrameContactForce)
    for rotvec in ORIENTATIONS:
        pose = np.r_[0.4, -0.1, 0.3, rotvec]
        axis = matrix_from_rotvec(rotvec)[:, 2]
        lateral = np.cross(axis, [1.0, 0.0, 0.0])  # friction across the axis does not count
        wrench = np.r_[-12.0 * axis + 3.0 * lateral, 0.5, -0.2, 0.1]
        assert hook(sample_of(wrench), state_at(pose)) == pytest.approx(12.0, abs=1e-9)


def test_the_netft_cell_gets_the_wrist_hook_with_its_payload() -> None:
    spec = load_cell_config("ur10-cb3-netft")
    hook = contact_force_for(spec)
    assert isinstance(hook, WristContactForce)
    pose = np.r_[0.4, -0.1, 0.3, ORIENTATIONS[1]]
    wrench = np.r_[2.0, -1.0, 8.0, 0.1, 0.0, -0.1]
    expected = reference(wrench, pose, spec.payload, np.array(spec.sensor_to_tool))
    assert hook(sample_of(wrench), state_at(pose)) == pytest.approx(expected, abs=1e-9)


# -- the worker on build_devices(sim) -----------------------------------------------------------


class Recorder:
    """The hook, recording what it returned next to the spring's force and the raw -Fz."""

    def __init__(self, hook: WristContactForce | BaseFrameContactForce, cell: SimCell) -> None:
        self.hook = hook
        self.cell = cell
        self.rows: list[tuple[float, float, float]] = []
        self.biased: list[RobotState] = []

    def sensor_biased(self, state: RobotState) -> None:
        self.biased.append(state)
        self.hook.sensor_biased(state)

    def __call__(self, sample: ForceSample, state: RobotState) -> float:
        f = self.hook(sample, state)
        self.rows.append((f, self.cell.force_true_n, -float(sample.wrench_n[2])))
        return f


def cell_worker(
    seed: int = 1,
) -> tuple[Worker, SimCell, Recorder, queue.Queue[Command], queue.Queue[Event], VirtualClock]:
    """What the worker process does with the cell file (here the built-in sim cell, resting
    3 mm above the test path), in virtual time."""
    rest = ", ".join(f"{x * 1000.0 if i < 3 else x!r}" for i, x in enumerate(REST_POSE))
    spec = spec_from(
        {
            "initial_pose_mm_rad = [400.0, -100.0, 300.0, 0.0, 3.141592653589793, 0.0]": (
                f"initial_pose_mm_rad = [{rest}]"
            )
        }
    )
    vt = VirtualClock(start_s=100.0)
    # realtime: the simulated arm paces the loop, as in the service; here in virtual time.
    robot, sensor = build_devices(spec, clock=vt.clock, sleep=vt.sleep, seed=seed)
    assert isinstance(robot, SimCell) and robot.paces_itself
    hook = Recorder(contact_force_for(spec), robot)
    commands: queue.Queue[Command] = queue.Queue()
    events: queue.Queue[Event] = queue.Queue()
    worker = Worker(
        robot,
        sensor,
        spec.limits,
        spec.robot.rate_hz,
        commands,
        events,
        None,
        contact_force=hook,
        clock=vt.clock,
        sleep=vt.sleep,
        spin_s=0.0,
        switch_interval_s=None,
        prepare_in_thread=False,
    )
    assert worker.paced_by_robot
    return worker, robot, hook, commands, events, vt


def test_the_worker_runs_a_job_on_the_cell_files_simulated_cell(trajectory: Trajectory) -> None:
    worker, _, hook, commands, events, vt = cell_worker()
    worker.open()
    try:
        for _ in range(5):
            assert worker.tick()
        commands.put(start_job(trajectory))
        seen: list[Event] = []
        end = vt.now_s + 30.0
        while not any(isinstance(e, JobFinished) for e in seen):
            assert vt.now_s < end, "the job did not finish"
            assert worker.tick(), worker.exit_reason
            while not events.empty():
                seen.append(events.get_nowait())
    finally:
        worker.close()
    (done,) = [e for e in seen if isinstance(e, JobFinished)]
    assert done.state == "done", done
    force, true, raw = np.array(hook.rows).T
    pressed = true > 5.0
    assert pressed.sum() > 500  # polishing for more than a second
    # Compensated: the spring's force within the noise. Raw -Fz: short by the tool's weight.
    assert np.mean(force[pressed] - true[pressed]) == pytest.approx(0.0, abs=0.1)
    assert np.max(np.abs(force - true)) < 5 * 0.5
    weight = 0.6 * GRAVITY_M_PER_S2
    assert np.mean(true[pressed] - raw[pressed]) == pytest.approx(weight, abs=0.1)


def test_zero_sensor_tells_the_hook_where_it_was_zeroed() -> None:
    worker, cell, hook, commands, _, _ = cell_worker()
    worker.open()
    try:
        worker.tick()
        tilted_pose = np.r_[0.4, -0.1, 0.2, ORIENTATIONS[2]]
        cell.arm.move_to(tilted_pose)
        for _ in range(3):
            assert worker.tick()
        commands.put(ZeroSensor())
        for _ in range(3):
            assert worker.tick()
        (state,) = hook.biased
        np.testing.assert_allclose(state.pose_base_tcp, cell.state().pose_base_tcp)
        cell.arm.move_to(np.r_[0.4, -0.1, 0.2, DOWN])  # tool down, in free space
        hook.rows.clear()
        for _ in range(SAMPLES):
            assert worker.tick()
    finally:
        worker.close()
    force, true, raw = np.array(hook.rows[2:]).T
    assert np.all(true == 0.0)
    assert np.mean(force) == pytest.approx(0.0, abs=TOL_N)
    # Tared tilted: the raw reading gained the weight's change since, which the hook removed.
    tilt = math.acos(-matrix_from_rotvec(ORIENTATIONS[2])[2, 2])
    change = 0.6 * GRAVITY_M_PER_S2 * (1.0 - math.cos(tilt))
    assert np.mean(raw) == pytest.approx(-change, abs=TOL_N)
