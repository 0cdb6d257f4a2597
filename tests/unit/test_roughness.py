"""Tests for core.roughness: summaries, the paired t-test, Cohen's d, Holm and the table.

scipy's ``ttest_rel`` is the reference for the t-test, a brute-force run of Holm's step-down
procedure the reference for the adjusted p-values (statsmodels is not a dependency). Random
samples come from seeded generators, so every run tests the same cases. The paper checks use
synthetic samples with the exact means, SDs and correlation of Wahballa et al. (2025),
Table 6.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import stats

from core.roughness import (
    METRICS,
    PairedResult,
    Summary,
    check_p_values,
    check_paired,
    check_roughness_input,
    check_samples,
    holm_bonferroni,
    paired_comparison,
    roughness_table,
    summary,
)

SEEDS = range(12)

#: Table 6: point, metric, (mean, SD) before, after baseline, after ABBIFC (µm), reported d.
TABLE6 = (
    ("MP1", "Ra", (55, 30), (20, 15), (12, 7), 1.8),
    ("MP1", "Rz", (110, 60), (40, 25), (25, 12), 1.9),
    ("MP2", "Ra", (50, 28), (22, 14), (13, 6), 1.7),
    ("MP2", "Rz", (100, 55), (42, 22), (26, 11), 1.8),
    ("MP3", "Ra", (48, 25), (21, 13), (14, 6), 1.6),
    ("MP3", "Rz", (95, 50), (40, 20), (27, 10), 1.7),
    ("MP4", "Ra", (52, 27), (23, 13), (15, 7), 1.6),
    ("MP4", "Rz", (104, 54), (44, 21), (28, 12), 1.7),
    ("MP5", "Ra", (49, 26), (21, 12), (14, 6), 1.7),
    ("MP5", "Rz", (98, 51), (41, 20), (27, 11), 1.8),
)
N_TABLE6 = 27
#: The table rounds means and SDs to 1 µm and d to 0.1: half of each is the tolerance.
ROUND_UM = 0.5
ROUND_D = 0.05


def exact_pair(
    rng: np.random.Generator,
    n: int,
    x: tuple[float, float],
    y: tuple[float, float],
    rho: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Samples with exactly the sample means, SDs (ddof 1) and correlation asked for."""
    z = rng.standard_normal((2, n))
    z -= z.mean(axis=1, keepdims=True)
    u = z[0] / np.std(z[0], ddof=1)
    e = z[1] - (z[1] @ u) / (u @ u) * u
    e /= np.std(e, ddof=1)
    w = rho * u + math.sqrt(max(0.0, 1.0 - rho * rho)) * e
    return x[0] + x[1] * u, y[0] + y[1] * w


def holm_brute_force(p: np.ndarray) -> np.ndarray:
    """The smallest level α at which Holm's step-down procedure rejects each hypothesis.

    At level α the procedure walks the p-values in ascending order and rejects the k-th
    (from 0) while ``p ≤ α / (m - k)``, stopping at the first that is not. The adjusted p is
    the infimum of the α that reject; it is one of the values ``(m - k) p_(k)``, or 1 for a
    hypothesis no α ≤ 1 rejects.
    """
    m = p.shape[0]
    order = np.argsort(p, kind="stable")
    candidates = sorted({min(1.0, (m - k) * p[order[k]]) for k in range(m)} | {1.0})
    out = np.full(m, np.nan)
    for alpha in candidates:
        for k, i in enumerate(order):
            if p[i] * (m - k) > alpha:
                break
            if np.isnan(out[i]):
                out[i] = alpha
    return np.where(np.isnan(out), 1.0, out)


# -- summary and checks ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_summary_matches_the_statistics_module(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = rng.gamma(2.0, 10.0, int(rng.integers(2, 40)))
    s = summary(values)
    assert isinstance(s, Summary)
    assert s.n == values.shape[0]
    assert s.mean == pytest.approx(statistics.fmean(values), rel=1e-12)
    assert s.sd == pytest.approx(statistics.stdev(values), rel=1e-10)


def test_summary_of_two_values() -> None:
    assert summary([1.0, 3.0]) == Summary(2.0, math.sqrt(2.0), 2)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ([1.0], "at least 2 values"),
        ([], "at least 2 values"),
        ([[1.0, 2.0], [3.0, 4.0]], r"shape \(n,\)"),
        (5.0, r"shape \(n,\)"),
        ([1.0, float("nan"), 2.0], r"values\[1\] must be finite"),
        ([1.0, 2.0, float("inf")], r"values\[2\] must be finite"),
        (["a", "b"], "must be numbers"),
    ],
)
def test_check_samples_names_the_reason(values: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_samples(values)  # type: ignore[arg-type]


def test_check_paired_refuses_unequal_lengths() -> None:
    with pytest.raises(ValueError, match="after has 3 values but before has 4"):
        check_paired([1, 2, 3, 4], [1, 2, 3])
    with pytest.raises(ValueError, match=r"^before\[0\] must be finite"):
        check_paired([math.nan, 1.0], [1.0, 2.0])


# -- the paired t-test and d ------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_paired_comparison_matches_scipy_ttest_rel(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    before = rng.gamma(3.0, 15.0, n)
    after = before * rng.uniform(0.2, 1.2) + rng.normal(0.0, rng.uniform(0.5, 20.0), n)
    r = paired_comparison(before, after)
    ref = stats.ttest_rel(before, after)
    assert isinstance(r, PairedResult)
    assert r.n == n
    assert r.df == n - 1 == ref.df
    assert r.t == pytest.approx(ref.statistic, rel=1e-9)
    assert r.p == pytest.approx(ref.pvalue, rel=1e-7, abs=1e-300)
    delta = before - after
    assert r.mean_difference == pytest.approx(np.mean(delta), rel=1e-12)
    assert r.sd_difference == pytest.approx(np.std(delta, ddof=1), rel=1e-12)
    assert r.d_z * math.sqrt(n) == pytest.approx(r.t, rel=1e-12)
    sd_av = (np.std(before, ddof=1) + np.std(after, ddof=1)) / 2
    assert r.d_av == pytest.approx(np.mean(delta) / sd_av, rel=1e-12)


def test_a_reduction_is_positive_and_swapping_negates() -> None:
    rng = np.random.default_rng(7)
    before = rng.normal(50.0, 5.0, 27)
    after = before - 10.0 + rng.normal(0.0, 2.0, 27)
    forward = paired_comparison(before, after)
    backward = paired_comparison(after, before)
    assert forward.mean_difference > 0 and forward.t > 0 and forward.d_z > 0 and forward.d_av > 0
    assert backward.t == pytest.approx(-forward.t, rel=1e-12)
    assert backward.d_av == pytest.approx(-forward.d_av, rel=1e-12)
    assert backward.p == pytest.approx(forward.p, rel=1e-12)


def test_p_is_invariant_to_units_and_a_common_offset() -> None:
    rng = np.random.default_rng(3)
    before, after = rng.normal(40.0, 9.0, 20), rng.normal(35.0, 9.0, 20)
    r = paired_comparison(before, after)
    scaled = paired_comparison(before * 1e3 + 7.0, after * 1e3 + 7.0)
    assert scaled.p == pytest.approx(r.p, rel=1e-9)
    assert scaled.d_z == pytest.approx(r.d_z, rel=1e-9)
    assert scaled.d_av == pytest.approx(r.d_av, rel=1e-9)


def test_zero_differences_leave_t_and_p_undefined() -> None:
    same = paired_comparison([5.0, 6.0, 8.0], [5.0, 6.0, 8.0])
    assert same.mean_difference == 0.0 and same.sd_difference == 0.0
    assert math.isnan(same.t) and math.isnan(same.p) and math.isnan(same.d_z)
    assert same.d_av == 0.0


def test_exact_shift_gives_infinite_t_and_zero_p() -> None:
    r = paired_comparison([2.0, 3.0, 4.0, 5.0], [1.0, 2.0, 3.0, 4.0])
    assert r.sd_difference == 0.0
    assert r.t == math.inf
    assert r.p == 0.0
    assert r.d_z == math.inf


# -- Holm ----------------------------------------------------------------------------------


def test_holm_hand_worked_example() -> None:
    # Sorted: 0.005·4 = 0.02, 0.01·3 = 0.03, 0.03·2 = 0.06, 0.04·1 = 0.04 → running max 0.06.
    adjusted = holm_bonferroni([0.01, 0.04, 0.03, 0.005])
    assert_allclose(adjusted, [0.03, 0.06, 0.06, 0.02], rtol=1e-12)


def test_holm_caps_at_one_and_handles_small_families() -> None:
    assert_allclose(holm_bonferroni([0.3, 0.6, 0.5]), [0.9, 1.0, 1.0])
    assert_allclose(holm_bonferroni([0.2]), [0.2])
    assert holm_bonferroni([]).shape == (0,)


@pytest.mark.parametrize("seed", SEEDS)
def test_holm_matches_the_step_down_procedure(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 25))
    p = rng.uniform(0.0, 1.0, m) ** rng.uniform(1.0, 6.0)
    if seed % 3 == 0:  # ties
        p[: m // 2] = p[0]
    adjusted = holm_bonferroni(p)
    assert_allclose(adjusted, holm_brute_force(p), rtol=1e-12)
    assert np.all(adjusted >= p) and np.all(adjusted <= 1.0)
    order = np.argsort(p, kind="stable")
    assert np.all(np.diff(adjusted[order]) >= 0.0)
    # Holm is never more conservative than Bonferroni.
    assert np.all(adjusted <= np.minimum(1.0, m * p) + 1e-15)


@pytest.mark.parametrize(("p", "message"), [([0.1, 1.5], r"\[1\]"), ([np.nan], r"\[0\]")])
def test_holm_refuses_non_probabilities(p: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        holm_bonferroni(p)
    with pytest.raises(ValueError, match=r"shape \(m,\)"):
        check_p_values([[0.1]])


# -- the table ------------------------------------------------------------------------------


def synthetic_points(
    seed: int, points: int = 3, n: int = 9, baseline: bool = True
) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    rng = np.random.default_rng(seed)
    out: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for k in range(points):
        out[f"MP{k + 1}"] = {}
        for metric, scale in (("Rz", 100.0), ("Ra", 50.0)):  # Rz first: the table sorts
            before = rng.gamma(4.0, scale / 4.0, n)
            stages = {"before": before, "after": before * rng.uniform(0.2, 0.6, n)}
            if baseline:
                stages["baseline"] = before * rng.uniform(0.4, 0.9, n)
            out[f"MP{k + 1}"][metric] = stages
    return out


def test_table_rows_summaries_and_comparisons() -> None:
    points = synthetic_points(1)
    rows = roughness_table(points)
    assert [(r.point, r.metric) for r in rows] == [
        (p, m) for p in ("MP1", "MP2", "MP3") for m in METRICS
    ]
    for row in rows:
        s = points[row.point][row.metric]
        assert row.before == summary(s["before"])
        assert row.after == summary(s["after"])
        assert row.baseline == summary(s["baseline"])
        assert row.after_vs_before == paired_comparison(s["before"], s["after"])
        assert row.after_vs_baseline == paired_comparison(s["baseline"], s["after"])


@pytest.mark.parametrize("seed", range(4))
def test_table_holm_runs_over_every_test_by_default(seed: int) -> None:
    rows = roughness_table(synthetic_points(seed))
    raw = [r.after_vs_before.p for r in rows] + [r.after_vs_baseline.p for r in rows]  # type: ignore[union-attr]
    expected = holm_bonferroni(raw)
    got = [r.p_adj_after_vs_before for r in rows] + [r.p_adj_after_vs_baseline for r in rows]
    assert_allclose(got, expected, rtol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_table_holm_per_comparison(seed: int) -> None:
    rows = roughness_table(synthetic_points(seed), holm_family="comparison")
    vs_before = holm_bonferroni([r.after_vs_before.p for r in rows])
    vs_baseline = holm_bonferroni([r.after_vs_baseline.p for r in rows])  # type: ignore[union-attr]
    assert_allclose([r.p_adj_after_vs_before for r in rows], vs_before, rtol=1e-12)
    assert_allclose([r.p_adj_after_vs_baseline for r in rows], vs_baseline, rtol=1e-12)
    # The smaller family never adjusts more.
    table = roughness_table(synthetic_points(seed))
    for small, large in zip(rows, table, strict=True):
        assert small.p_adj_after_vs_before <= large.p_adj_after_vs_before + 1e-15


def test_table_without_baseline_and_with_an_undefined_p() -> None:
    points = synthetic_points(2, points=2, baseline=False)
    values = np.array([3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0])
    points["MP2"]["Ra"] = {"before": values, "after": values.copy(), "baseline": values * 2}
    rows = roughness_table(points)
    undefined = next(r for r in rows if (r.point, r.metric) == ("MP2", "Ra"))
    assert math.isnan(undefined.after_vs_before.p)
    assert math.isnan(undefined.p_adj_after_vs_before)
    defined = [r for r in rows if r is not undefined]
    assert all(r.baseline is None and r.after_vs_baseline is None for r in defined)
    assert all(r.p_adj_after_vs_baseline is None for r in defined)
    # The family: three defined after-vs-before tests and the one after-vs-baseline test.
    raw = [r.after_vs_before.p for r in defined] + [undefined.after_vs_baseline.p]  # type: ignore[union-attr]
    got = [r.p_adj_after_vs_before for r in defined] + [undefined.p_adj_after_vs_baseline]
    assert_allclose(got, holm_bonferroni(raw), rtol=1e-12)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda p: p.clear(), "at least one measuring point"),
        (lambda p: p.update({"": p["MP1"]}), "non-empty string"),
        (lambda p: p["MP1"].update({"Rq": p["MP1"]["Ra"]}), r"\['Rq'\]: unknown metric"),
        (lambda p: p["MP1"]["Ra"].update({"during": [1, 2]}), "unknown stage 'during'"),
        (lambda p: p["MP1"]["Ra"].pop("before"), "missing stage 'before'"),
        (lambda p: p["MP1"]["Ra"].pop("after"), "missing stage 'after'"),
        (
            lambda p: p["MP1"]["Ra"].update({"after": p["MP1"]["Ra"]["after"][:-1]}),
            r"\['MP1'\]\['Ra'\]\['after'\] has 8 values but 'before' has 9",
        ),
        (
            lambda p: p["MP1"]["Rz"]["baseline"].__setitem__(4, -1.0),
            r"\['MP1'\]\['Rz'\]\['baseline'\]\[4\] must be ≥ 0",
        ),
        (
            lambda p: p["MP2"]["Ra"]["after"].__setitem__(2, np.nan),
            r"\['MP2'\]\['Ra'\]\['after'\]\[2\] must be finite",
        ),
        (
            lambda p: p["MP1"].update({"Ra": {"before": [1.0], "after": [2.0]}}),
            r"\['MP1'\]\['Ra'\]\['before'\] must have at least 2",
        ),
        (lambda p: p.update({"MP9": {}}), r"points\['MP9'\] must map at least one metric"),
    ],
)
def test_check_roughness_input_names_the_field(mutate: object, message: str) -> None:
    points = synthetic_points(0)
    mutate(points)  # type: ignore[operator]
    with pytest.raises(ValueError, match=message):
        check_roughness_input(points)
    with pytest.raises(ValueError, match=message):
        roughness_table(points)


def test_table_refuses_an_unknown_family() -> None:
    with pytest.raises(ValueError, match="holm_family"):
        roughness_table(synthetic_points(0), holm_family="points")  # type: ignore[arg-type]


# -- the paper's Table 6 ---------------------------------------------------------------------


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_table6_mp1_ra_is_significant_whatever_the_correlation(rho: float) -> None:
    """MP1 Ra (55 ± 30 → 12 ± 7 µm, n = 27) is significant at 0.001 even after Holm over
    all 20 tests of the table, for any plausible (non-negative) within-location correlation."""
    before, after = exact_pair(np.random.default_rng(0), N_TABLE6, (55, 30), (12, 7), rho)
    r = paired_comparison(before, after)
    assert r.mean_difference == pytest.approx(43.0, rel=1e-12)
    assert r.p < 0.001
    assert min(1.0, 20 * r.p) < 0.001
    # d_z from the closed form sd(δ)² = sx² + sy² - 2ρ sx sy.
    assert r.d_z == pytest.approx(43.0 / math.sqrt(30**2 + 7**2 - 2 * rho * 30 * 7), rel=1e-9)


def test_table6_mp1_ra_d_is_d_z_of_correlated_pairs_not_d_av() -> None:
    """The reported d = 1.8 is d_z at ρ ≈ 0.90 (to ±0.05, the table's rounding of d); d_av,
    which the summaries fix whatever ρ is, is 2.32, far outside that tolerance."""
    (mean_b, sd_b), (mean_a, sd_a), d_paper = (55, 30), (12, 7), 1.8
    sd_delta = (mean_b - mean_a) / d_paper
    rho = (sd_b**2 + sd_a**2 - sd_delta**2) / (2 * sd_b * sd_a)
    assert 0.85 < rho < 0.95
    rng = np.random.default_rng(1)
    at_rho = paired_comparison(*exact_pair(rng, N_TABLE6, (55, 30), (12, 7), rho))
    independent = paired_comparison(*exact_pair(rng, N_TABLE6, (55, 30), (12, 7), 0.0))
    assert abs(at_rho.d_z - d_paper) < ROUND_D
    assert at_rho.p < 0.001
    assert abs(independent.d_z - d_paper) > 0.3  # 1.40: the pairing is what makes d large
    assert at_rho.d_av == pytest.approx(43.0 / 18.5, rel=1e-9)
    assert independent.d_av == pytest.approx(at_rho.d_av, rel=1e-9)
    assert at_rho.d_av - d_paper > 0.4


def _d_bounds(
    before: tuple[float, float], after: tuple[float, float]
) -> tuple[float, float, float]:
    """Over the table's rounding box: the largest d_z (at ρ = 1), and d_av's range."""
    rng = np.random.default_rng(5)
    (mb, sb), (ma, sa) = before, after
    big = paired_comparison(
        *exact_pair(
            rng, N_TABLE6, (mb + ROUND_UM, sb - ROUND_UM), (ma - ROUND_UM, sa + ROUND_UM), 1
        )
    )
    low = paired_comparison(
        *exact_pair(
            rng, N_TABLE6, (mb - ROUND_UM, sb + ROUND_UM), (ma + ROUND_UM, sa + ROUND_UM), 0
        )
    )
    high = paired_comparison(
        *exact_pair(
            rng, N_TABLE6, (mb + ROUND_UM, sb - ROUND_UM), (ma - ROUND_UM, sa - ROUND_UM), 0
        )
    )
    return big.d_z, low.d_av, high.d_av


def test_table6_which_d_the_paper_can_have_used() -> None:
    """Row by row, allowing for the table's rounding: d_av (after vs before) is above the
    reported d everywhere; d_z can reach it (at some ρ ≤ 1) in all rows but MP1 Rz and MP2 Rz.
    Against the baseline, d_av is at most about 1 and d_z reaches the reported d only in three
    rows, and only with almost perfectly correlated pairs."""
    d_z_short, vs_baseline_reaches = set(), set()
    for point, metric, before, baseline, after, d_paper in TABLE6:
        d_z_max, d_av_min, d_av_max = _d_bounds(before, after)
        assert d_av_min > d_paper + ROUND_D, (point, metric)
        assert d_av_max > d_av_min
        if d_z_max < d_paper - ROUND_D:
            d_z_short.add((point, metric))
        d_z_max_baseline, _, d_av_max_baseline = _d_bounds(baseline, after)
        assert d_av_max_baseline < 1.1, (point, metric)
        if d_z_max_baseline >= d_paper - ROUND_D:
            vs_baseline_reaches.add((point, metric))
    assert d_z_short == {("MP1", "Rz"), ("MP2", "Rz")}
    assert vs_baseline_reaches == {("MP4", "Ra"), ("MP4", "Rz"), ("MP5", "Rz")}
