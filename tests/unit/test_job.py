"""Job phases over a flat spring surface: order, bumpless hand-over, guarded contact, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core import control as ctl
from core import job

DT = 0.002
KE = 5000.0


def straight_path(n: int = 1500, length_m: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Along +x on the plane z = 0, tool axis pointing down (-z) into the material below."""
    x = np.linspace(0.0, length_m, n)
    p = np.c_[x, np.zeros(n), np.zeros(n)]
    axis = np.tile([0.0, 0.0, -1.0], (n, 1))
    return p, axis


def run(
    recipe: job.JobRecipe,
    surface_z: float = 0.0,
    start: tuple[float, float, float] = (0.0, 0.0, 0.05),
    max_ticks: int = 20000,
    nan_at: int | None = None,
) -> tuple[job.JobSequencer, list[str], np.ndarray, np.ndarray]:
    p, axis = straight_path()
    seq = job.JobSequencer(p, axis, DT, recipe, ctl.PolishcellController(), np.array(start))
    p_act = np.array(start, dtype=float)
    phases: list[str] = []
    forces: list[float] = []
    offsets: list[float] = []
    for tick in range(max_ticks):
        depth = surface_z - p_act[2]  # material is below surface_z
        f = KE * depth if depth > 0 else 0.0
        if nan_at is not None and tick == nan_at:
            f = math.nan
        cmd = seq.step(f, p_act)
        phases.append(cmd.phase)
        forces.append(f)
        offsets.append(cmd.offset_m)
        p_act = cmd.p_cmd_m.copy()  # ideal robot
        if seq.finished:
            break
    return seq, phases, np.array(forces), np.array(offsets)


def test_phases_run_in_order_and_finish() -> None:
    seq, phases, forces, _ = run(job.JobRecipe(force_n=10.0))
    assert seq.phase == job.PHASE_DONE, seq.cmd.fault
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == ["approach", "contact", "ramp", "polish", "retract", "done"]
    polish = np.array([p == "polish" for p in phases])
    assert abs(forces[polish][-500:] - 10.0).max() < 0.05
    assert forces[-1] == 0.0  # retracted: out of contact


def test_guarded_contact_is_slow_and_bumpless() -> None:
    recipe = job.JobRecipe(force_n=10.0, contact_speed_m_per_s=0.008)
    _, phases, forces, offsets = run(recipe)
    contact = [i for i, p in enumerate(phases) if p == "contact"]
    steps = np.diff(offsets[contact])
    assert steps.max() <= 0.008 * DT + 1e-12
    first_ramp = phases.index("ramp")
    # The controller starts where the contact move stopped: no jump in the command.
    assert abs(offsets[first_ramp] - offsets[first_ramp - 1]) < 0.008 * DT * 2
    # The contact transient stays within 5 % of the force even at 8 mm/s into 5000 N/m.
    assert forces[: phases.index("polish")].max() <= 10.5


def test_no_contact_fails_with_a_reason() -> None:
    seq, phases, _, _ = run(job.JobRecipe(force_n=10.0, max_search_m=0.01), surface_z=-0.05)
    assert seq.phase == job.PHASE_FAILED
    assert "no contact within 10 mm" in seq.cmd.fault
    assert "polish" not in phases


def test_a_non_finite_force_fails_the_job_and_stops() -> None:
    seq, _, _, _ = run(job.JobRecipe(force_n=10.0), nan_at=3000)
    assert seq.phase == job.PHASE_FAILED
    assert "non-finite" in seq.cmd.fault
    held = seq.cmd.p_cmd_m.copy()
    seq.step(5.0, held)  # nothing resumes by itself
    assert seq.phase == job.PHASE_FAILED
    np.testing.assert_array_equal(seq.cmd.p_cmd_m, held)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"force_n": 0.0}, "force_n"),
        ({"force_n": 10.0, "contact_speed_m_per_s": 0.05}, "contact_speed_m_per_s"),
        ({"force_n": 10.0, "contact_threshold_n": 12.0}, "contact_threshold_n"),
        ({"force_n": 10.0, "retract_m": -1.0}, "retract_m"),
        ({"force_n": 10.0, "ramp_s": math.nan}, "ramp_s"),
        ({"force_n": 10.0, "transfer_speed_m_per_s": 0.3}, "transfer_speed_m_per_s"),
        ({"force_n": 10.0, "transfer_speed_m_per_s": 0.0}, "transfer_speed_m_per_s"),
        ({"force_n": 10.0, "transfer_clearance_m": -0.01}, "transfer_clearance_m"),
    ],
)
def test_bad_recipes_are_refused_by_name(kwargs: dict[str, float], match: str) -> None:
    p, axis = straight_path()
    with pytest.raises(ValueError, match=match):
        job.JobSequencer(
            p, axis, DT, job.JobRecipe(**kwargs), ctl.PolishcellController(), np.zeros(3)
        )


def test_one_noisy_reading_during_the_approach_is_not_a_contact() -> None:
    """A single reading over the threshold in free space must not fail the job."""
    p, axis = straight_path()
    recipe = job.JobRecipe(force_n=10.0)
    seq = job.JobSequencer(p, axis, DT, recipe, ctl.PolishcellController(), np.array([0, 0, 0.05]))
    p_act = np.array([0.0, 0.0, 0.05])
    cmd = seq.step(0.0, p_act)
    cmd = seq.step(5.0, cmd.p_cmd_m.copy())  # a spike
    cmd = seq.step(0.0, cmd.p_cmd_m.copy())
    assert cmd.phase == job.PHASE_APPROACH
    for _ in range(10):  # a real, lasting force in free space is a collision
        cmd = seq.step(5.0, cmd.p_cmd_m.copy())
    assert cmd.phase == job.PHASE_FAILED
    assert "free-space approach" in seq.cmd.fault


def test_offset_on_an_oblique_axis_has_no_sawtooth() -> None:
    """A point gliding along the plan at a fixed depth reads a constant offset between samples."""
    n = 200
    x = np.linspace(0.0, 0.05, n)
    p = np.c_[x, np.zeros(n), -0.3 * x]  # descending path
    tilt = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])  # oblique to it
    axis = np.tile(tilt, (n, 1))
    offsets = []
    j = 0
    for s in np.linspace(0.001, 0.049, 997):  # many points between samples
        point = np.array([s, 0.0, -0.3 * s]) + 0.002 * tilt
        j, f = job.locate_on_plan(p, axis, point, j, n - 1)
        offsets.append(job.offset_on_plan(p, axis, point, j, f))
    assert np.ptp(offsets) < 1e-9
    assert offsets[0] == pytest.approx(0.002, abs=1e-9)


def test_no_lag_needs_no_corner_compensation() -> None:
    p, axis = straight_path()
    assert not job._corner_cutting(p, axis, DT, 0.0).any()
    # A straight path is not cut either, whatever the lag.
    assert abs(job._corner_cutting(p, axis, DT, 0.01)).max() < 1e-12


def test_first_order_lag_is_scipys_lfilter() -> None:
    from scipy.signal import lfilter

    from core.job import first_order_lag

    rng = np.random.default_rng(7)
    p = np.cumsum(rng.normal(size=(500, 3)), axis=0)
    for alpha in (0.0, 0.5, 0.8187, 0.999):
        expected = lfilter([1.0 - alpha], [1.0, -alpha], p - p[0], axis=0) + p[0]
        got = np.array(first_order_lag(p.tolist(), alpha))
        assert np.allclose(got, expected, atol=1e-9), alpha
    assert first_order_lag([], 0.5) == []


def test_a_far_start_is_crossed_at_the_transfer_speed_and_the_last_centimetres_slowly() -> None:
    """From a home 1.2 m away: the transfer speed, reached and left at the transfer
    acceleration, then the recipe's approach speed over the last ``transfer_clearance_m``."""
    recipe = job.JobRecipe(force_n=10.0, approach_speed_m_per_s=0.01)
    start = (-0.8, 0.6, 0.5)
    p, axis = straight_path()
    seq = job.JobSequencer(p, axis, DT, recipe, ctl.PolishcellController(), np.array(start))
    p_act = np.array(start, dtype=float)
    points = [p_act.copy()]
    while seq.phase == job.PHASE_APPROACH:
        p_act = seq.step(0.0, p_act).p_cmd_m.copy()
        points.append(p_act.copy())
    speed = np.linalg.norm(np.diff(points, axis=0), axis=1) / DT
    to_go = np.linalg.norm(np.array(points[:-1]) - seq.standoff, axis=1)  # at each step's start
    assert speed.max() == pytest.approx(recipe.transfer_speed_m_per_s)
    # Braking follows v = sqrt(v_slow² + 2·a·d) sampled once a tick: within 10 % of a·dt.
    assert np.abs(np.diff(speed[:-1])).max() <= job.TRANSFER_ACCEL_M_PER_S2 * DT * 1.1
    slow = to_go < recipe.transfer_clearance_m - 1e-9
    assert speed[slow].max() <= recipe.approach_speed_m_per_s * 1.001
    distance = float(np.linalg.norm(np.array(start) - seq.standoff))
    # ~13 s instead of the 2 minutes the approach speed alone takes over 1.2 m.
    assert len(speed) * DT < distance / recipe.transfer_speed_m_per_s + 3.0
    assert len(speed) * DT > distance / recipe.transfer_speed_m_per_s
