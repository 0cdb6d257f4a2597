"""``JobSequencer.request_stop`` (core/job.py, added for the worker's Stop): from every phase
it ends the job the gentle way, and a job that is not stopped runs exactly as before."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from core import control as ctl
from core.job import JobRecipe, JobSequencer

DT = 0.002
KE = 5000.0
RECIPE = JobRecipe(force_n=10.0, ramp_s=0.5, ramp_down_s=0.3, retract_m=0.005)


def straight(m: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    p = np.c_[np.linspace(0.0, 0.04, m), np.zeros(m), np.zeros(m)]
    return p, np.tile([0.0, 0.0, -1.0], (m, 1))


class Spring:
    """An ideal arm on a flat spring at z = 0: force from the commanded depth."""

    def __init__(self, seq: JobSequencer) -> None:
        self.seq = seq
        self.p = seq.cmd.p_cmd_m.copy()
        self.phases: list[str] = []
        self.fd: list[float] = []

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            if self.seq.finished:
                return
            force = max(-self.p[2], 0.0) * KE
            cmd = self.seq.step(force, self.p)
            self.p = cmd.p_cmd_m.copy()
            self.phases.append(cmd.phase)
            self.fd.append(cmd.force_desired_n)


def sequencer() -> JobSequencer:
    p, a = straight()
    start = p[0] + np.array([0.0, 0.0, 0.01])
    return JobSequencer(p, a, DT, RECIPE, ctl.PolishcellController(), start)


def run_to(phase: str, extra: int = 0) -> Spring:
    s = Spring(sequencer())
    while not s.phases or s.phases[-1] != phase:
        s.run(1)
        assert not s.seq.finished
    s.run(extra)
    return s


def test_stop_in_polish_ramps_the_force_down_from_where_it_is_then_withdraws() -> None:
    s = run_to("polish", 100)
    z_stop = s.p[2]
    s.seq.request_stop()
    s.run(5000)
    assert s.seq.phase == "done"
    retract = [fd for ph, fd in zip(s.phases, s.fd, strict=True) if ph == "retract"]
    ramp = round(RECIPE.ramp_down_s / DT)
    assert retract[0] == pytest.approx(RECIPE.force_n, rel=1e-3)
    assert retract[ramp // 2] == pytest.approx(RECIPE.force_n / 2, rel=0.05)
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(retract))
    assert retract[-1] == 0.0
    assert s.p[2] >= z_stop + RECIPE.retract_m - 1e-3
    assert "polish" not in s.phases[s.phases.index("retract") :]


def test_stop_in_the_ramp_starts_from_the_ramping_force_not_the_recipes() -> None:
    s = run_to("ramp", 50)
    fd_now = s.fd[-1]
    assert 0 < fd_now < 0.8 * RECIPE.force_n
    s.seq.request_stop()
    s.run(1)
    assert s.phases[-1] == "retract"
    assert s.fd[-1] <= fd_now + 1e-9  # no step up to the recipe's force


def test_stop_in_the_guarded_move_withdraws_at_once() -> None:
    s = run_to("contact", 10)
    z = s.p[2]
    s.seq.request_stop()
    s.run(1)
    assert s.phases[-1] == "retract" and s.fd[-1] == 0.0
    assert s.p[2] > z  # already moving away
    s.run(5000)
    assert s.seq.phase == "done"


def test_stop_in_the_approach_ends_where_the_tool_is() -> None:
    s = run_to("approach", 3)
    where = s.p.copy()
    s.seq.request_stop()
    assert s.seq.finished and s.seq.cmd.phase == "done"
    np.testing.assert_array_equal(s.seq.cmd.p_cmd_m, where)


def test_stop_when_finished_or_retracting_changes_nothing() -> None:
    s = run_to("polish")
    s.seq.request_stop()
    s.run(10)
    before = (s.seq.phase, s.seq.phase_time, s.seq.retract_from)
    s.seq.request_stop()
    assert (s.seq.phase, s.seq.phase_time, s.seq.retract_from) == before
    s.run(5000)
    s.seq.request_stop()
    assert s.seq.phase == "done"
