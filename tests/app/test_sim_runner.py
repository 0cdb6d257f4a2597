"""The offline run end to end: planner → job on the worker's loop → SimCell, in virtual time.

These are the retired offline model's tests (``tests/drivers/test_sim_cell.py``), moved onto
the one simulator (:func:`app.sim.runner.run_offline`) with their assertions. What changed:
a bad cell is refused by the devices (``SimCellConfig``'s messages) and a plan the part does
not fit fails the job as the worker fails it; the polishcell targets on Table 2 are
``tests/app/test_targets.py``'s (the ``realistic-table2-*`` scenarios are that case).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.config.cell import CellSpec, SimSensorSpec, SimSpec, load_cell_config
from app.sim.runner import OfflineJob, SimResult, rest_above_start, run_offline, sim_result
from app.worker.commands import JobPlan, StartJob
from core.job import JobRecipe
from core.metrics import METRIC_NAMES
from core.planner import PlannerInput, PlannerOptions, Trajectory, plan_trajectory
from core.poses import pq_from_ur_pose_mm, quat_from_rotvec
from drivers.sim.robot import SimRobotConfig
from tests.conftest import load_table


@pytest.fixture(scope="module")
def table2() -> Trajectory:
    """The paper's complex-surface path (Table 2) at 70 mm/s and 500 Hz."""
    p, q = pq_from_ur_pose_mm(load_table("paper-table2"))
    return plan_trajectory(
        PlannerInput(p, q, v_max_m_per_s=0.07, rate_hz=500, options=PlannerOptions(fit="composite"))
    )


def teach_error(traj: Trajectory, mm: float = 2.0) -> np.ndarray:
    """The true surface drifts away from the taught path by ``mm`` over its length."""
    return np.linspace(0.0, mm * 1e-3, traj.n_samples)


def sim_cell(
    ke: float = 5000.0,
    ideal: bool = False,
    noise_n: float | None = None,
    true_mass_kg: float | None = None,
    payload_mass_kg: float | None = None,
) -> CellSpec:
    """The built-in ``sim`` cell with the part, the arm and the sensor changed as given."""
    cell = load_cell_config("sim")
    sim = dataclasses.replace(cell.sim or SimSpec(), ke_n_per_m=ke, ideal_robot=ideal)
    arm = cell.robot.config
    assert isinstance(arm, SimRobotConfig)
    sensor = cell.sensor.sim or SimSensorSpec()
    if noise_n is not None:
        sensor = dataclasses.replace(sensor, noise_n=noise_n, torque_noise_nm=0.0)
    payload = cell.payload
    if payload_mass_kg is not None:
        payload = dataclasses.replace(payload, mass_kg=payload_mass_kg)
    return dataclasses.replace(
        cell,
        sim=sim,
        robot=dataclasses.replace(cell.robot, config=dataclasses.replace(arm, ideal=ideal)),
        sensor=dataclasses.replace(
            cell.sensor, sim=dataclasses.replace(sensor, true_mass_kg=true_mass_kg)
        ),
        payload=payload,
    )


def run(
    traj: Trajectory,
    depth: np.ndarray,
    recipe: JobRecipe,
    controller: str,
    cell: CellSpec | None = None,
    seed: int = 0,
) -> SimResult:
    cell = cell or sim_cell()
    sim = cell.sim or SimSpec()
    command = StartJob(
        job_id=1,
        plan=JobPlan.from_trajectory(traj),
        recipe=recipe,
        controller=controller,
        servo_lag_s=0.0 if sim.ideal_robot else sim.lag_s,
        surface_depth_m=depth,
    )
    cell = rest_above_start(cell, command, recipe.standoff_m + 0.01)
    return sim_result(run_offline(OfflineJob(cell, command, seed)))


def test_a_job_runs_through_its_phases_and_reports_every_metric(table2: Trajectory) -> None:
    r = run(table2, teach_error(table2), JobRecipe(force_n=10.0), "polishcell")
    assert r.outcome == "done", r.fault
    order = [p for i, p in enumerate(r.phase) if i == 0 or p != r.phase[i - 1]]
    assert order == ["approach", "contact", "ramp", "polish", "retract", "done"]
    assert set(METRIC_NAMES) <= set(r.metrics) and set(METRIC_NAMES) <= set(r.true_metrics)
    assert r.force_true_n.shape == r.t_s.shape == r.x_act_m.shape == r.penetration_m.shape
    assert r.p_act_m.shape == (r.t_s.shape[0], 3)
    # The worker's virtual loop: one row a period, from 0.
    assert r.t_s[0] == 0.0
    np.testing.assert_allclose(np.diff(r.t_s), 0.002, rtol=1e-9)


def test_same_seed_same_numbers(table2: Trajectory) -> None:
    depth = teach_error(table2)
    recipe = JobRecipe(force_n=10.0)
    a = run(table2, depth, recipe, "polishcell", seed=7)
    b = run(table2, depth, recipe, "polishcell", seed=7)
    c = run(table2, depth, recipe, "polishcell", seed=8)
    np.testing.assert_array_equal(a.force_measured_n, b.force_measured_n)
    assert a.metrics == b.metrics or all(
        (math.isnan(a.metrics[k]) and math.isnan(b.metrics[k])) or a.metrics[k] == b.metrics[k]
        for k in a.metrics
    )
    assert not np.array_equal(a.force_measured_n, c.force_measured_n)


@pytest.mark.parametrize("name", ["constant-relative", "abbifc"])
def test_paper_gains_fail_behind_a_ur_servo(table2: Trajectory, name: str) -> None:
    """M=1, C=40 at K_e = 5000 N/m oscillates: the retired model let it lose contact for
    seconds and press to 60–100 N; the worker's limits end the job at the first excess."""
    r = run(table2, teach_error(table2), JobRecipe(force_n=10.0), name, sim_cell(5000.0), seed=1)
    assert r.outcome == "failed"
    assert "above the job's cap of 15 N" in r.fault or "contact lost" in r.fault, r.fault
    # It got that far: well past the 10 N it was asked for, or off the part.
    assert float(np.max(np.abs(r.force_true_n - 10.0))) > 4.0


def test_on_an_ideal_robot_the_paper_gains_hold_the_force(table2: Trajectory) -> None:
    """The paper's B_a = B_t: with no servo lag its baseline is stable at K_e = 5000 N/m."""
    cell = sim_cell(5000.0, ideal=True, noise_n=0.0)
    r = run(table2, np.zeros(table2.n_samples), JobRecipe(force_n=10.0), "abbifc", cell)
    assert r.outcome == "done", r.fault
    assert r.metrics["contact_lost_s"] == 0.0
    assert r.metrics["force_rms_error_n"] < 1.0


def test_gravity_residual_biases_the_measured_force(table2: Trajectory) -> None:
    """A compensation that assumes 0.5 kg for a 0.6 kg tool reads 0.1 kg·g too little.

    The weight left over hangs from the sensor with the tool pointing down: it pulls, where a
    contact pushes. The retired model added it to the contact force (the wrong sign); the
    simulated wrist sensor reads the payload's true weight at the arm's orientation."""
    cell = sim_cell(5000.0, noise_n=0.0, true_mass_kg=0.6, payload_mass_kg=0.5)
    r = run(table2, np.zeros(table2.n_samples), JobRecipe(force_n=10.0), "polishcell", cell)
    approach = np.array([p == "approach" for p in r.phase])
    residual = r.force_measured_n[approach] - r.force_true_n[approach]
    axis_down = -r.tool_axis[approach][:, 2]
    np.testing.assert_allclose(residual, -0.1 * 9.80665 * axis_down, atol=1e-6)


def test_bad_cell_configuration_is_refused_by_name(table2: Trajectory) -> None:
    recipe = JobRecipe(force_n=10.0)
    depth = np.zeros(table2.n_samples)
    with pytest.raises(ValueError, match="ke_n_per_m"):
        run(table2, depth, recipe, "polishcell", sim_cell(ke=-1.0))
    with pytest.raises(ValueError, match=r"sensor\.noise_n"):
        run(table2, depth, recipe, "polishcell", sim_cell(noise_n=-0.1))
    # A part that does not fit the plan: the worker refuses the job before it moves.
    r = run(table2, np.zeros(3), recipe, "polishcell")
    assert r.outcome == "failed" and "depth_m" in r.fault, r.fault
    assert r.t_s.size == 0
    ur = load_cell_config("ur10e")
    command = StartJob(1, JobPlan.from_trajectory(table2), recipe)
    with pytest.raises(ValueError, match="not a simulated cell"):
        run_offline(OfflineJob(ur, command))


@pytest.mark.parametrize(("factor", "stable"), [(0.7, True), (1.5, False)])
def test_the_cell_confirms_the_stability_check(factor: float, stable: bool) -> None:
    """The recipe check's K_e limit for the paper's gains, behind the cell's own servo."""
    from core.stability import StabilityInput, check_stability

    sim = load_cell_config("sim").sim
    assert sim is not None
    report = check_stability(
        StabilityInput(
            mass_kg=1.0,
            damping_n_s_per_m=40.0,
            stiffness_n_per_m=0.0,
            ke_min_n_per_m=100.0,
            ke_max_n_per_m=20000.0,
            sample_time_s=0.002,
            delay_s=sim.delay_s,
            lag_s=sim.lag_s,
        )
    )
    ke = factor * report.ke_limit_n_per_m
    p = np.c_[np.linspace(0.4, 0.7, 6), np.zeros(6), np.zeros(6)]
    q = np.tile([0.0, 1.0, 0.0, 0.0], (6, 1))  # tool z pointing down into the part
    traj = plan_trajectory(PlannerInput(p, q, v_max_m_per_s=0.03, rate_hz=500))
    # A thousandth of a newton of noise: a reading that repeats bit for bit is a frozen sensor
    # to the worker's monitor, and a fault.
    cell = sim_cell(ke, noise_n=0.001)
    r = run(traj, np.zeros(traj.n_samples), JobRecipe(force_n=10.0), "constant-relative", cell)
    if stable:
        assert r.outcome == "done", r.fault
        assert r.metrics["contact_lost_s"] == 0.0
        assert r.metrics["force_rms_error_n"] < 0.2
    else:
        assert r.outcome != "done" or r.metrics["contact_lost_s"] > 0.5


def test_a_job_that_is_not_stopped_runs_as_before() -> None:
    """The ramp-down of a finished job: the half-cosine from the recipe's force to zero
    (moved from tests/worker/test_job_stop.py, which ran it on the retired model)."""
    recipe = JobRecipe(force_n=10.0, standoff_m=0.002, ramp_s=0.5, ramp_down_s=0.3, retract_m=0.005)
    p = np.array([[0.4, 0.0, 0.0], [0.43, 0.0, 0.0]])
    q = np.tile(quat_from_rotvec([0.0, math.pi, 0.0]), (2, 1))
    traj = plan_trajectory(PlannerInput(p, q, v_max_m_per_s=0.02, t_acc_s=0.3, t_dec_s=0.3))
    r = run(traj, np.zeros(traj.n_samples), recipe, "polishcell", seed=3)
    assert r.outcome == "done", r.fault
    retract = r.force_desired_n[np.array([ph == "retract" for ph in r.phase])]
    ramp = round(recipe.ramp_down_s / 0.002)
    expected = recipe.force_n * 0.5 * (1 + np.cos(np.pi * np.arange(ramp) / ramp))
    np.testing.assert_allclose(retract[:ramp], expected, rtol=1e-9, atol=1e-9)
