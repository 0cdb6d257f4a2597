"""The simulated arm: the servo model's delay and lag behind the Robot interface, and its knobs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.poses import quat_angle_between, quat_from_rotvec
from drivers.base import DriverError, Robot
from drivers.sim.robot import SimRobot, SimRobotConfig
from drivers.sim.servo import ServoModel3D
from tests.hardware import hold_pose

START = np.array([0.4, -0.1, 0.3, 0.0, math.pi, 0.0])
TS = 0.002


def run(robot: SimRobot, command: np.ndarray, cycles: int) -> np.ndarray:
    """Servo ``command`` for ``cycles`` cycles; the pose read at the start of each, (cycles, 6)."""
    poses = []
    for _ in range(cycles):
        robot.start_cycle()
        poses.append(robot.state().pose_base_tcp)
        robot.keepalive()
        robot.servo(command)
        robot.wait_cycle()
    return np.array(poses)


@pytest.fixture
def robot() -> SimRobot:
    r = SimRobot(SimRobotConfig(rate_hz=1 / TS), initial_pose=START)
    r.connect()
    return r


def test_it_is_a_robot(robot: SimRobot) -> None:
    assert isinstance(robot, Robot)
    assert robot.rate_hz == 500.0


def test_the_position_lags_the_command_by_the_servo_delay_then_converges(robot: SimRobot) -> None:
    target = START + np.array([0.01, -0.005, 0.002, 0, 0, 0])
    poses = run(robot, target, 300)
    d = robot.config.servo.delay_samples
    assert d == 12
    # Cycle k reads the pose after k ticks: unmoved up to and including tick d ...
    np.testing.assert_array_equal(poses[: d + 2, :3], np.tile(START[:3], (d + 2, 1)))
    # ... then on its way, monotonically, without overshoot ...
    x = poses[:, 0]
    assert np.all(np.diff(x) >= 0.0)
    assert x[d + 2] > START[0]
    assert np.all(x <= target[0])
    assert abs(x[d + 5] - target[0]) > 1e-3  # still far off a few ticks after the delay
    # ... and there within a nanometre after 300 cycles.
    np.testing.assert_allclose(robot.state().pose_base_tcp[:3], target[:3], atol=1e-9)


def test_the_position_is_exactly_the_servo_models(robot: SimRobot) -> None:
    model = ServoModel3D(TS)
    model.reset(START[:3])
    rng = np.random.default_rng(3)
    for _ in range(100):
        command = START + np.concatenate([rng.normal(scale=1e-3, size=3), np.zeros(3)])
        robot.start_cycle()
        robot.servo(command)
        robot.wait_cycle()
        expected = model.step(command[:3])
        np.testing.assert_array_equal(robot.state().pose_base_tcp[:3], expected)


def test_an_ideal_robot_is_where_it_was_commanded_after_one_cycle() -> None:
    robot = SimRobot(SimRobotConfig(ideal=True), initial_pose=START)
    with robot:
        target = START + np.array([0.01, 0, 0, 0.1, 0, 0])
        run(robot, target, 1)
        np.testing.assert_allclose(robot.state().pose_base_tcp[:3], target[:3], atol=0)
        angle = quat_angle_between(
            quat_from_rotvec(robot.state().pose_base_tcp[3:]), quat_from_rotvec(target[3:])
        )
        assert float(angle) < 1e-12


def test_the_orientation_goes_through_the_pi_flip_without_a_swing(robot: SimRobot) -> None:
    # A slow rotation about x through θ = π, commanded in canonical UR form: the command's
    # rotation vector jumps from about +π·x to about -π·x half-way.
    angles = np.linspace(math.pi - 0.05, math.pi + 0.05, 200)
    commands = []
    for theta in angles:
        r = np.array([theta, 0.0, 0.0])
        if theta > math.pi:
            r = np.array([theta - 2 * math.pi, 0.0, 0.0])
        commands.append(np.concatenate([START[:3], r]))
    robot.move_to(commands[0])
    actual = []
    for command in commands:
        robot.start_cycle()
        robot.servo(command)
        robot.wait_cycle()
        actual.append(robot.state().pose_base_tcp[3:])
    q = quat_from_rotvec(np.array(actual))
    steps = quat_angle_between(q[1:], q[:-1])
    # Never more than a command step (0.5 mrad) per tick: no swing through the identity.
    assert float(np.max(steps)) <= (angles[1] - angles[0]) * 1.01
    # Reported canonically, with |r| ≤ π, as a UR does.
    assert np.all(np.linalg.norm(np.array(actual), axis=1) <= math.pi + 1e-12)
    # And it got where it was sent (after the delay).
    final = quat_angle_between(q[-1], quat_from_rotvec(commands[-1][3:]))
    assert float(final) < 0.02


def test_speed_is_the_rate_of_change_of_the_pose(robot: SimRobot) -> None:
    v = np.array([0.05, 0.0, -0.02])  # m/s
    w = 0.2  # rad/s about base z
    for k in range(200):
        t = k * TS
        command = START.copy()
        command[:3] += v * t
        command[3:] = [0.0, 0.0, w * t]
        robot.start_cycle()
        robot.servo(command)
        robot.wait_cycle()
    speed = robot.state().speed_base_tcp
    np.testing.assert_allclose(speed[:3], v, rtol=1e-6)
    np.testing.assert_allclose(speed[3:], [0.0, 0.0, w], atol=1e-6)


BAD = [
    [math.nan, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, math.inf, 0],
    [0, 0, 0, 0, 0],
    np.zeros((2, 3)),
    "pose",
]


@pytest.mark.parametrize("pose", BAD)
def test_a_bad_command_is_refused_and_changes_nothing(robot: SimRobot, pose: object) -> None:
    run(robot, START + np.array([0.01, 0, 0, 0, 0, 0]), 20)
    before = robot.state().pose_base_tcp
    with pytest.raises(ValueError, match="pose_base_tcp"):
        robot.servo(pose)  # type: ignore[arg-type]
    robot.wait_cycle()
    after = robot.state().pose_base_tcp
    # The command before still holds: the arm keeps tracking it, no NaN anywhere.
    assert np.all(np.isfinite(after))
    assert after[0] > before[0]


def test_without_commands_the_arm_rests(robot: SimRobot) -> None:
    for _ in range(10):
        robot.start_cycle()
        robot.keepalive()
        robot.wait_cycle()
    np.testing.assert_allclose(robot.state().pose_base_tcp, START)
    assert robot.cycles == 10 and robot.keepalives == 10


@pytest.mark.parametrize("safety", ["protective_stop", "emergency_stop", "fault"])
def test_a_safety_stop_halts_the_arm_and_refuses_commands(robot: SimRobot, safety: str) -> None:
    run(robot, START + np.array([0.01, 0, 0, 0, 0, 0]), 20)
    robot.safety = safety  # type: ignore[assignment]
    state = robot.state()
    assert state.safety == safety
    np.testing.assert_array_equal(state.speed_base_tcp, np.zeros(6))
    halted = state.pose_base_tcp
    poses = run(robot, START + np.array([0.02, 0, 0, 0, 0, 0]), 30)
    np.testing.assert_array_equal(poses, np.tile(halted, (30, 1)))
    assert robot.rejected_commands == 30
    robot.safety = "normal"
    run(robot, START + np.array([0.02, 0, 0, 0, 0, 0]), 30)
    assert robot.state().pose_base_tcp[0] > halted[0]


def test_reduced_mode_still_moves(robot: SimRobot) -> None:
    robot.safety = "reduced"
    run(robot, START + np.array([0.01, 0, 0, 0, 0, 0]), 50)
    assert robot.state().pose_base_tcp[0] > START[0]
    assert robot.rejected_commands == 0


def test_an_unknown_safety_state_is_refused(robot: SimRobot) -> None:
    with pytest.raises(ValueError, match="safety"):
        robot.safety = "asleep"  # type: ignore[assignment]


def test_a_lost_link_is_reported_and_commands_raise(robot: SimRobot) -> None:
    robot.connected = False
    assert not robot.state().connected
    with pytest.raises(DriverError):
        robot.servo(START)
    with pytest.raises(DriverError):
        robot.keepalive()


def test_a_stopped_program_ignores_commands(robot: SimRobot) -> None:
    robot.program_running = False
    run(robot, START + np.array([0.01, 0, 0, 0, 0, 0]), 30)
    np.testing.assert_array_equal(robot.state().pose_base_tcp, START)
    assert not robot.state().program_running


def test_stop_halts_where_the_arm_is(robot: SimRobot) -> None:
    run(robot, START + np.array([0.01, 0, 0, 0, 0, 0]), 20)
    robot.stop()
    robot.stop()
    halted = robot.state().pose_base_tcp
    for _ in range(20):
        robot.wait_cycle()
    np.testing.assert_array_equal(robot.state().pose_base_tcp, halted)
    assert not robot.servoing


def test_freedrive_refuses_servo_and_lets_the_arm_be_moved(robot: SimRobot) -> None:
    robot.freedrive(True)
    with pytest.raises(ValueError, match="freedrive"):
        robot.servo(START)
    moved = START + np.array([0.05, 0, 0, 0, 0, 0])
    robot.move_to(moved)
    np.testing.assert_allclose(robot.state().pose_base_tcp, moved)
    robot.freedrive(False)
    run(robot, moved, 5)
    np.testing.assert_allclose(robot.state().pose_base_tcp, moved)


def test_the_shared_hold_loop_keeps_the_arm_still(robot: SimRobot) -> None:
    states = hold_pose(robot, 100)
    assert len(states) == 100
    np.testing.assert_allclose(robot.state().pose_base_tcp, START)
    assert not robot.servoing  # hold_pose stops on the way out


def test_calls_before_connect_raise() -> None:
    robot = SimRobot()
    with pytest.raises(DriverError, match="not connected"):
        robot.state()
    with pytest.raises(DriverError, match="not connected"):
        robot.servo(START)
    robot.close()


def test_the_context_manager_connects_and_closes() -> None:
    with SimRobot(initial_pose=START) as robot:
        run(robot, START + np.array([0.01, 0, 0, 0, 0, 0]), 5)
    assert not robot.servoing
    with pytest.raises(DriverError):
        robot.state()


class FakeTime:
    def __init__(self) -> None:
        self.now = 50.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


def test_realtime_sleeps_to_the_end_of_the_period() -> None:
    t = FakeTime()
    robot = SimRobot(SimRobotConfig(rate_hz=500, realtime=True), clock=t.clock, sleep=t.sleep)
    with robot:
        robot.start_cycle()
        t.now += 0.0005  # the cycle's work took 0.5 ms
        robot.wait_cycle()
        robot.start_cycle()
        t.now += 0.003  # overran the 2 ms period: no sleep
        robot.wait_cycle()
    assert t.sleeps == [pytest.approx(0.0015)]


def test_realtime_keeps_to_a_grid_of_deadlines() -> None:
    t = FakeTime()
    robot = SimRobot(SimRobotConfig(rate_hz=500, realtime=True), clock=t.clock, sleep=t.sleep)

    def cycle(work_s: float, late_wake_s: float = 0.0) -> None:
        robot.start_cycle()
        t.now += work_s
        robot.wait_cycle()
        t.now += late_wake_s

    with robot:
        cycle(0.0005, late_wake_s=0.0001)  # woke 0.1 ms late: the next cycle is shorter
        cycle(0.0005)
        cycle(0.0025)  # 0.5 ms over: no sleep, and the next cycle makes it up
        cycle(0.0005)
        cycle(0.0045)  # more than a period behind: a new grid from here
        cycle(0.0005)
    assert t.sleeps == [
        pytest.approx(0.0015),
        pytest.approx(0.0014),
        pytest.approx(0.0010),
        pytest.approx(0.0015),
    ]
    assert t.now == pytest.approx(50.0 + 0.0145)


def test_without_realtime_it_never_sleeps() -> None:
    t = FakeTime()
    with SimRobot(clock=t.clock, sleep=t.sleep) as robot:
        run(robot, START, 10)
    assert t.sleeps == []


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": math.nan}, "rate_hz"),
        ({"delay_s": -0.1}, "delay_s"),
        ({"lag_s": math.inf}, "lag_s"),
        ({"realtime": "yes"}, "realtime"),
    ],
)
def test_a_bad_config_names_the_field(changes: dict[str, object], field: str) -> None:
    config = SimRobotConfig(**changes)  # type: ignore[arg-type]
    messages = config.validate()
    assert len(messages) == 1 and messages[0].startswith(f"{field}: ")
    with pytest.raises(ValueError, match=field):
        SimRobot(config)


def test_a_bad_initial_pose_is_refused() -> None:
    with pytest.raises(ValueError, match="initial_pose"):
        SimRobot(initial_pose=[0, 0, math.nan, 0, 0, 0])
