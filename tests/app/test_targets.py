"""The issue's targets for the default controller, as regression tests over the built-ins."""

from __future__ import annotations

import fnmatch

import pytest

from app.sim import scenario as sc

REALISTIC = sorted(n for n in sc.BUILTINS if fnmatch.fnmatch(n, "realistic-*"))


def test_there_are_realistic_scenarios_for_every_table_stiffness_and_force() -> None:
    assert len(REALISTIC) == 18


def _push_needed_m(scenario: sc.Scenario) -> float:
    """How far past contact the tool must press to give the recipe's force on this part."""
    sim = scenario.cell.sim
    assert sim is not None
    return scenario.recipe.force_n / sim.ke_n_per_m


@pytest.mark.parametrize("name", REALISTIC)
def test_polishcell_meets_the_targets(name: str) -> None:
    """Force RMS error ≤ max(1 % F_d, 0.2 N) in polish, overshoot ≤ 5 %, no contact loss.

    On the force the part feels (the true force: the targets are the controller's, and no
    controller removes the sensor's 0.5 N of noise from the reading). A job the cell's limits
    refuse ends failed with the worker's reason: the one simulator applies them, and a part
    that must be pressed as far as the cell's ``max_push_beyond_contact_mm`` or further
    (10 N on 500 N/m is 20 mm; 50 N on 5000 N/m is 10 mm) does not run on the built-in cell.
    The retired offline model applied no limits and reported those jobs done.
    """
    scenario = sc.load_scenario(name, [])
    result = sc.run(scenario)
    limit_m = scenario.cell.limits.max_push_beyond_contact_m
    if _push_needed_m(scenario) >= limit_m * (1 - 1e-9):
        assert result.outcome == "failed"
        assert "beyond the contact point along the tool axis" in result.fault, result.fault
        return
    m = result.true_metrics
    fd = scenario.recipe.force_n
    assert result.outcome == "done", result.fault
    assert m["force_rms_error_n"] <= max(0.01 * fd, 0.2)
    assert m["force_overshoot_pct"] <= 5.0
    assert m["contact_lost_s"] == 0.0
    # The figures a served job stores carry the reading's noise: 0.5 N RMS, and no more.
    assert 0.4 < result.metrics["force_rms_error_n"] < 0.6


def test_paper_4_4_sine_peak_is_below_the_papers_comparison_methods() -> None:
    """Below the paper's adaptive impedance (73.63 N) and WNN (76.48 N) peaks."""
    result = sc.run(sc.load_scenario("paper-4.4-sine", []), "polishcell")
    assert result.outcome == "done", result.fault
    assert result.metrics["force_peak_n"] < 73.63
