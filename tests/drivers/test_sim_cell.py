"""The simulated cell end to end: planner → job phases → controller → servo → spring → sensor."""

from __future__ import annotations

import numpy as np
import pytest

from core import control as ctl
from core.job import JobRecipe
from core.metrics import METRIC_NAMES
from core.planner import PlannerInput, PlannerOptions, Trajectory, plan_trajectory
from core.poses import pq_from_ur_pose_mm
from drivers.sim.cell import CellConfig, SensorConfig, run_job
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


def test_a_job_runs_through_its_phases_and_reports_every_metric(table2: Trajectory) -> None:
    r = run_job(table2, teach_error(table2), JobRecipe(force_n=10.0), ctl.PolishcellController())
    assert r.outcome == "done", r.fault
    order = [p for i, p in enumerate(r.phase) if i == 0 or p != r.phase[i - 1]]
    assert order == ["approach", "contact", "ramp", "polish", "retract", "done"]
    assert set(METRIC_NAMES) <= set(r.metrics)
    assert r.force_true_n.shape == r.t_s.shape == r.x_act_m.shape
    assert r.p_act_m.shape == (r.t_s.shape[0], 3)


def test_same_seed_same_numbers(table2: Trajectory) -> None:
    depth = teach_error(table2)
    a = run_job(table2, depth, JobRecipe(force_n=10.0), ctl.PolishcellController(), seed=7)
    b = run_job(table2, depth, JobRecipe(force_n=10.0), ctl.PolishcellController(), seed=7)
    c = run_job(table2, depth, JobRecipe(force_n=10.0), ctl.PolishcellController(), seed=8)
    np.testing.assert_array_equal(a.force_measured_n, b.force_measured_n)
    assert a.metrics == b.metrics
    assert not np.array_equal(a.force_measured_n, c.force_measured_n)


@pytest.mark.parametrize("ke", [500.0, 5000.0, 20000.0])
def test_polishcell_meets_its_targets_on_the_paper_path(table2: Trajectory, ke: float) -> None:
    """Table 2 path, F_d = 10 N, 2 mm teach error, K_e unknown, UR-like servo, 0.5 N noise."""
    r = run_job(
        table2,
        teach_error(table2),
        JobRecipe(force_n=10.0),
        ctl.PolishcellController(),
        CellConfig(ke_n_per_m=ke),
        seed=1,
    )
    assert r.outcome == "done", r.fault
    assert r.metrics["force_rms_error_n"] <= max(0.01 * 10.0, 0.2)
    assert r.metrics["force_overshoot_pct"] <= 5.0
    assert r.metrics["contact_lost_s"] == 0.0


@pytest.mark.parametrize("name", ["constant-relative", "abbifc"])
def test_paper_gains_lose_contact_behind_a_ur_servo(table2: Trajectory, name: str) -> None:
    """Reported as they are: M=1, C=40 at K_e = 5000 N/m oscillates and loses contact."""
    r = run_job(
        table2,
        teach_error(table2),
        JobRecipe(force_n=10.0),
        ctl.CONTROLLERS[name](),
        CellConfig(ke_n_per_m=5000.0),
        seed=1,
    )
    assert r.metrics["contact_lost_s"] > 1.0
    assert r.metrics["force_max_abs_error_n"] > 10.0


def test_on_an_ideal_robot_the_paper_gains_hold_the_force(table2: Trajectory) -> None:
    """The paper's B_a = B_t: with no servo lag its baseline is stable at K_e = 5000 N/m."""
    r = run_job(
        table2,
        np.zeros(table2.n_samples),
        JobRecipe(force_n=10.0),
        ctl.CONTROLLERS["abbifc"](),
        CellConfig(ke_n_per_m=5000.0, ideal_robot=True, sensor=SensorConfig(noise_n=0.0)),
    )
    assert r.outcome == "done"
    assert r.metrics["contact_lost_s"] == 0.0
    assert r.metrics["force_rms_error_n"] < 1.0


def test_gravity_residual_biases_the_measured_force(table2: Trajectory) -> None:
    """A compensation that assumes 0.5 kg for a 0.6 kg tool reads ~0.1 kg·g too much."""
    cell = CellConfig(
        ke_n_per_m=5000.0,
        sensor=SensorConfig(noise_n=0.0, tool_mass_kg=0.6, compensation_mass_kg=0.5),
    )
    r = run_job(
        table2,
        np.zeros(table2.n_samples),
        JobRecipe(force_n=10.0),
        ctl.PolishcellController(),
        cell,
    )
    approach = np.array([p == "approach" for p in r.phase])
    residual = r.force_measured_n[approach] - r.force_true_n[approach]
    axis_down = -r.tool_axis[approach][:, 2]
    np.testing.assert_allclose(residual, 0.1 * 9.80665 * axis_down, atol=1e-9)


def test_bad_cell_configuration_is_refused_by_name(table2: Trajectory) -> None:
    with pytest.raises(ValueError, match="ke_n_per_m"):
        run_job(
            table2,
            np.zeros(table2.n_samples),
            JobRecipe(force_n=10.0),
            ctl.PolishcellController(),
            CellConfig(ke_n_per_m=-1.0),
        )
    with pytest.raises(ValueError, match=r"sensor\.noise_n"):
        run_job(
            table2,
            np.zeros(table2.n_samples),
            JobRecipe(force_n=10.0),
            ctl.PolishcellController(),
            CellConfig(sensor=SensorConfig(noise_n=-0.1)),
        )
    with pytest.raises(ValueError, match="surface_depth_m"):
        run_job(table2, np.zeros(3), JobRecipe(force_n=10.0), ctl.PolishcellController())


@pytest.mark.parametrize(("factor", "stable"), [(0.7, True), (1.5, False)])
def test_the_cell_confirms_the_stability_check(factor: float, stable: bool) -> None:
    """The recipe check's K_e limit for the paper's gains, behind the cell's own servo."""
    from core.stability import StabilityInput, check_stability

    cell = CellConfig(sensor=SensorConfig(noise_n=0.0))
    report = check_stability(
        StabilityInput(
            mass_kg=1.0,
            damping_n_s_per_m=40.0,
            stiffness_n_per_m=0.0,
            ke_min_n_per_m=100.0,
            ke_max_n_per_m=20000.0,
            sample_time_s=0.002,
            delay_s=cell.delay_s,
            lag_s=cell.lag_s,
        )
    )
    ke = factor * report.ke_limit_n_per_m
    p = np.c_[np.linspace(0.0, 0.3, 6), np.zeros(6), np.zeros(6)]
    q = np.tile([0.0, 1.0, 0.0, 0.0], (6, 1))  # tool z pointing down into the part
    traj = plan_trajectory(PlannerInput(p, q, v_max_m_per_s=0.03, rate_hz=500))
    r = run_job(
        traj,
        np.zeros(traj.n_samples),
        JobRecipe(force_n=10.0),
        ctl.CONTROLLERS["constant-relative"](),
        CellConfig(ke_n_per_m=ke, sensor=cell.sensor),
    )
    if stable:
        assert r.outcome == "done", r.fault
        assert r.metrics["contact_lost_s"] == 0.0
        assert r.metrics["force_rms_error_n"] < 0.2
    else:
        assert r.outcome != "done" or r.metrics["contact_lost_s"] > 0.5
