"""The issue's targets for the default controller, as regression tests over the built-ins."""

from __future__ import annotations

import fnmatch

import pytest

from app import scenario as sc

REALISTIC = sorted(n for n in sc.BUILTINS if fnmatch.fnmatch(n, "realistic-*"))


def test_there_are_realistic_scenarios_for_every_table_stiffness_and_force() -> None:
    assert len(REALISTIC) == 18


@pytest.mark.parametrize("name", REALISTIC)
def test_polishcell_meets_the_targets(name: str) -> None:
    """Force RMS error ≤ max(1 % F_d, 0.2 N) in polish, overshoot ≤ 5 %, no contact loss."""
    scenario = sc.load_scenario(name, [])
    result = sc.run(scenario)
    m = result.metrics
    fd = scenario.recipe.force_n
    assert result.outcome == "done", result.fault
    assert m["force_rms_error_n"] <= max(0.01 * fd, 0.2)
    assert m["force_overshoot_pct"] <= 5.0
    assert m["contact_lost_s"] == 0.0


def test_paper_4_4_sine_peak_is_below_the_papers_comparison_methods() -> None:
    """Below the paper's adaptive impedance (73.63 N) and WNN (76.48 N) peaks."""
    result = sc.run(sc.load_scenario("paper-4.4-sine", []), "polishcell")
    assert result.outcome == "done", result.fault
    assert result.metrics["force_peak_n"] < 73.63
