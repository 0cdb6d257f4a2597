"""The worker on the UR driver against the ur_rtde fakes: the watchdog is set before the first
servoL and kicked every tick; every exit (a normal end, a fault, a driver exception, an
exception out of the loop) ends in servoStop and stopScript."""

from __future__ import annotations

import queue
from collections.abc import Callable, Iterator
from types import TracebackType

import numpy as np
import pytest

from app.worker.commands import Command, Event, JobFinished, Shutdown, StartJob, WorkerExited
from app.worker.limits import SafetyLimits
from app.worker.loop import VirtualClock
from app.worker.runner import Worker
from core.planner import Trajectory
from drivers.base import ForceSample, SensorHealth
from drivers.ur import UrConfig, UrRobot
from tests.fakes.ur_rtde import HOME_POSE, FakeUr
from tests.worker.conftest import RATE_HZ, plan_path, start_job

PLANE_Z_M = HOME_POSE[2] - 0.003  # the part lies 3 mm under the tool's home pose
KE_N_PER_M = 5000.0


class PlaneSensor:
    """A wrist sensor over a flat part under the fake arm (which follows every servoL)."""

    def __init__(self, fake: FakeUr, clock: Callable[[], float]) -> None:
        self._fake = fake
        self._clock = clock
        self._seq = 0
        self.started = False

    def connect(self) -> None: ...

    def close(self) -> None:
        self.stop()

    def start(self) -> None:
        self.started = True

    def stop(self) -> None:
        self.started = False

    def bias(self) -> None: ...

    def health(self) -> SensorHealth:
        return SensorHealth(samples=self._seq)

    def latest(self) -> ForceSample | None:
        self._seq += 1
        force = KE_N_PER_M * max(PLANE_Z_M - self._fake.pose[2], 0.0)
        wrench = np.array([0.0, 0.0, -force, 0.0, 0.0, 0.0])
        return ForceSample(wrench, self._seq, self._clock(), 0)

    def __enter__(self) -> PlaneSensor:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class ScriptedQueue(queue.Queue[Command]):
    """Commands that wait for a condition: each ``(when, command)`` is handed out the first
    time the worker asks while ``when()`` holds."""

    def __init__(self, script: list[tuple[Callable[[], bool], Command]]) -> None:
        super().__init__()
        self.script = script

    def get_nowait(self) -> Command:
        if self.script and self.script[0][0]():
            return self.script.pop(0)[1]
        raise queue.Empty


@pytest.fixture
def fake() -> Iterator[FakeUr]:
    ur = FakeUr()
    yield ur
    assert ur.violations == [], "the fake saw calls the real robot would punish"


@pytest.fixture(scope="module")
def ur_path() -> Trajectory:
    return plan_path(start=(HOME_POSE[0], HOME_POSE[1], PLANE_Z_M))


def make_worker(
    fake: FakeUr, script: list[tuple[Callable[[], bool], Command]], paces_itself: bool = False
) -> tuple[Worker, queue.Queue[Event], VirtualClock]:
    vt = VirtualClock()
    robot = UrRobot(
        UrConfig(host="ur.test", model="e-series", lookahead_time_s=0.05, gain=500.0),
        control_factory=fake.control_factory,
        receive_factory=fake.receive_factory,
    )
    # UrRobot paces itself (waitPeriod sleeps to the end of the cycle); the virtual-time
    # tests let the worker's pacer run the fake's clock instead.
    robot.paces_itself = paces_itself
    events: queue.Queue[Event] = queue.Queue()
    worker = Worker(
        robot,
        PlaneSensor(fake, vt.clock),
        SafetyLimits(),
        RATE_HZ,
        ScriptedQueue(script),
        events,
        clock=vt.clock,
        sleep=vt.sleep,
        spin_s=0.0,
        switch_interval_s=None,
        prepare_in_thread=False,
    )
    return worker, events, vt


def drained(events: queue.Queue[Event]) -> list[Event]:
    out = []
    while not events.empty():
        out.append(events.get_nowait())
    return out


def assert_released_after_the_last_servo(fake: FakeUr) -> None:
    names = fake.names("control")
    assert "servoL" in names
    last_servo = len(names) - 1 - names[::-1].index("servoL")
    tail = names[last_servo + 1 :]
    assert "servoStop" in tail, tail
    assert tail.index("servoStop") < tail.index("stopScript"), tail


def assert_watchdog_kept(fake: FakeUr) -> None:
    names = fake.names("control")
    assert names.index("setWatchdog") < names.index("servoL")
    # Every tick read the state and kicked, whatever it did afterwards.
    assert fake.count("kickWatchdog") == fake.count("initPeriod") > 100


def test_a_job_runs_to_done_and_the_shutdown_releases_the_robot(
    fake: FakeUr, ur_path: Trajectory
) -> None:
    worker: Worker
    worker, events, _ = make_worker(
        fake,
        [
            (lambda: worker.ticks > 2, start_job(ur_path, depth=np.zeros(ur_path.n_samples))),
            (lambda: worker.ticks > 5 and worker.mode == "idle", Shutdown()),
        ],
    )
    assert worker.run() == "shutdown"
    finished = [e for e in drained(events) if isinstance(e, JobFinished)]
    assert [(e.state, e.reason) for e in finished] == [("done", "finished")]
    assert fake.non_finite_calls() == []
    assert_watchdog_kept(fake)
    assert_released_after_the_last_servo(fake)


def test_a_protective_stop_fails_the_job_and_the_robot_is_released(
    fake: FakeUr, ur_path: Trajectory
) -> None:
    fake.at("servoL", 300, fake.protective_stop)
    worker: Worker
    worker, events, _ = make_worker(
        fake,
        [
            (lambda: worker.ticks > 2, start_job(ur_path)),
            (lambda: worker.ticks > 5 and worker.mode == "idle", Shutdown()),
        ],
    )
    assert worker.run() == "shutdown"
    finished = [e for e in drained(events) if isinstance(e, JobFinished)]
    assert [(e.state, e.reason) for e in finished] == [
        (
            "failed",
            "robot protective stop; the robot cannot be moved, so the tool may still be in "
            "contact with the part",
        )
    ]
    # The stop is seen on the next tick: nothing after it, no back-off either.
    assert fake.count("servoL") == 300
    assert_watchdog_kept(fake)
    assert_released_after_the_last_servo(fake)


def test_a_driver_exception_ends_the_worker_and_the_robot_is_released(
    fake: FakeUr, ur_path: Trajectory
) -> None:
    fake.at("servoL", 200, lambda: fake.raises.__setitem__("servoL", RuntimeError("socket")))
    worker: Worker
    worker, events, _ = make_worker(fake, [(lambda: worker.ticks > 2, start_job(ur_path))])
    reason = worker.run()
    assert reason.startswith("robot gone:") and "socket" in reason
    out = drained(events)
    finished = [e for e in out if isinstance(e, JobFinished)]
    assert len(finished) == 1 and finished[0].state == "failed"
    assert "servoL failed" in finished[0].reason
    assert isinstance(out[-1], WorkerExited) and out[-1].reason == reason
    assert_watchdog_kept(fake)
    assert_released_after_the_last_servo(fake)


def test_an_exception_out_of_the_loop_still_releases_the_robot(
    fake: FakeUr, ur_path: Trajectory
) -> None:
    fake.at(
        "kickWatchdog", 250, lambda: fake.raises.__setitem__("kickWatchdog", KeyboardInterrupt())
    )
    worker: Worker
    worker, events, _ = make_worker(fake, [(lambda: worker.ticks > 2, start_job(ur_path))])
    with pytest.raises(KeyboardInterrupt):
        worker.run()
    finished = [e for e in drained(events) if isinstance(e, JobFinished)]
    assert len(finished) == 1 and finished[0].state == "failed"
    assert "worker crashed: KeyboardInterrupt" in finished[0].reason
    assert_released_after_the_last_servo(fake)


def test_a_robot_that_paces_itself_is_not_paced_again(fake: FakeUr) -> None:
    worker: Worker
    worker, _, vt = make_worker(fake, [(lambda: worker.ticks >= 50, Shutdown())], True)
    assert worker.paced_by_robot
    worker.run()
    assert vt.sleeps == 0
    assert fake.count("waitPeriod") == fake.count("initPeriod") - 1  # not on the last tick
    assert fake.count("kickWatchdog") == fake.count("initPeriod") == 50


def test_the_pacer_paces_a_robot_that_does_not(fake: FakeUr) -> None:
    worker: Worker
    worker, _, vt = make_worker(fake, [(lambda: worker.ticks >= 50, Shutdown())])
    worker.run()
    assert vt.sleeps == 49
    assert vt.now_s == pytest.approx(49 / RATE_HZ)


def test_start_job_carries_through_a_pickle(ur_path: Trajectory) -> None:
    import pickle

    job = start_job(ur_path)
    back = pickle.loads(pickle.dumps(job))
    assert isinstance(back, StartJob) and back.recipe == job.recipe
    np.testing.assert_array_equal(back.plan.p_base_m, job.plan.p_base_m)


def test_a_force_fault_backs_the_tool_off_through_the_ur_driver(
    fake: FakeUr, ur_path: Trajectory
) -> None:
    """The back-off on the UR driver: servoStop at the fault, then servoL poses straight up
    the tool axis (the tool points down) away from the part, then servoStop; the fake sees
    no misuse, and the tool ends off the part."""
    import math

    class SpikedSensor(PlaneSensor):
        shift_m = 0.0

        def latest(self) -> ForceSample | None:
            self._seq += 1
            depth = PLANE_Z_M + self.shift_m - self._fake.pose[2]
            wrench = np.array([0.0, 0.0, -KE_N_PER_M * max(depth, 0.0), 0.0, 0.0, 0.0])
            return ForceSample(wrench, self._seq, self._clock(), 0)

    worker: Worker
    worker, events, vt = make_worker(
        fake,
        [
            (lambda: worker.ticks > 2, start_job(ur_path, depth=np.zeros(ur_path.n_samples))),
            (lambda: worker.ticks > 5 and worker.mode == "idle", Shutdown()),
        ],
    )
    sensor = SpikedSensor(fake, vt.clock)
    worker.sensor = sensor
    fake.at("servoL", 600, lambda: setattr(sensor, "shift_m", 0.004))
    assert worker.run() == "shutdown"
    out = drained(events)
    finished = [e for e in out if isinstance(e, JobFinished)]
    assert len(finished) == 1 and finished[0].state == "failed"
    assert "above the job's cap" in finished[0].reason
    assert "the tool backs off" in finished[0].reason
    names = fake.names("control")
    first_stop = names.index("servoStop")
    after = [c.args[0] for c in fake.calls_to("servoL")][names[:first_stop].count("servoL") :]
    z = np.array([pose[2] for pose in after])
    assert len(z) > 100 and np.all(np.diff(z) >= 0) and z[-1] - z[0] > 0.004
    assert all(math.isclose(pose[0], after[0][0]) for pose in after)
    assert fake.pose[2] > PLANE_Z_M + 0.004 - 1e-6  # off the (shifted) part
    assert_released_after_the_last_servo(fake)
