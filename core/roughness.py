"""Roughness statistics for the report page: summaries, paired t-tests, Cohen's d and Holm.

A measuring point is sampled ``n`` times per stage (the paper's protocol: a 3 × 3 grid of
locations, each scanned three times, ``n = 27``), once before polishing, optionally after a
baseline pass, and after the polish under test. The ``k``-th value of every stage is the same
sub-measurement (same location, same scan number), so stages of one point and metric are
*paired* and are compared with a paired t-test.

Statistics
----------
Summary
    ``mean`` and the sample standard deviation ``sd`` (``ddof = 1``) of ``n`` values.
Paired comparison of ``x`` (earlier stage) and ``y`` (later stage)
    The differences ``δ_k = x_k - y_k``, so a *reduction* in roughness is positive.
    ``mean_difference = mean(δ)``, ``sd_difference = sd(δ)`` (``ddof = 1``),
    ``t = mean(δ) / (sd(δ) / √n)`` with ``df = n - 1`` and the two-sided ``p = 2 · P(T > |t|)``
    from Student's t (the same as ``scipy.stats.ttest_rel(x, y)``).
Cohen's d, two of them
    ``d_z = mean(δ) / sd(δ)``: the standardised mean *difference*. It is the effect size of the
    test actually run (``t = d_z √n``) and the one the report leads with.
    ``d_av = mean(δ) / ((sd(x) + sd(y)) / 2)``: the mean difference in units of the stages' own
    spread (Lakens 2013). It ignores the pairing, so it is comparable with a d from two
    independent groups, and it can be computed from a table of means and SDs alone.
    ``d_z`` depends on how strongly the paired values correlate (``ρ``):
    ``sd(δ)² = sd(x)² + sd(y)² - 2ρ sd(x) sd(y)``; ``d_av`` does not.
Holm–Bonferroni
    Step-down adjusted p-values: sort the ``m`` p-values ascending, multiply the ``k``-th
    (from 1) by ``m - k + 1``, take the running maximum (so the adjusted values keep the order
    of the raw ones) and cap at 1. It controls the family-wise error rate under any
    dependence between the tests, and is never less powerful than plain Bonferroni.

What the paper's Table 6 implies
--------------------------------
Wahballa et al. (2025), Table 6, report ``d`` = 1.6–1.9 for each point and metric. Only the
comparison *after ABBIFC vs before* gives numbers that large: against the baseline stage
``d_av`` is 0.7–1.0, and ``d_z`` reaches the reported d in only three rows, and there only
with almost perfectly correlated pairs (``ρ → 1`` gives the largest ``d_z``). For after vs
before, ``d_av`` from the table's own means and SDs is 2.2–2.4 in every row, well outside
the table's rounding, so the paper did not use ``d_av`` (nor the pooled-SD d, 1.8–2.0, high
by up to 0.3). ``d_z`` fits with a within-location correlation ``ρ`` of 0.64–0.92 in five
rows (MP1 Ra needs ``ρ ≈ 0.90``) and ``ρ ≈ 1`` in three more (MP2 Ra, MP3 Rz, MP5 Rz); for
MP1 Rz and MP2 Rz the reported d is more than ``d_z`` can reach at ``ρ = 1``, even allowing
for the rounding. So ``d_z`` of strongly correlated pairs is the only definition that fits
most of the table, and no single definition reproduces all of it from its summaries.

The comparison family for Holm
------------------------------
:func:`roughness_table` runs the Holm correction, by default, over *every* paired test in the
table: each point × metric × comparison (after vs before and, where a baseline was measured,
after vs baseline). The report shows all of them at once and a reader takes any one as a
finding, so the family-wise error rate is controlled over what is shown. For the paper's
Table 6 that is 5 × 2 × 2 = 20 tests. ``holm_family="comparison"`` corrects each comparison
across the points and metrics separately instead (10 tests each for Table 6, which is what
the table's single p column most likely was). Tests whose p is undefined (every difference
exactly zero, ``t = 0 / 0``) are left out of the family and keep an adjusted p of NaN.

Values are in whatever unit the caller measures (µm for Ra and Rz). No I/O here, numpy and
scipy only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "COMPARISONS",
    "METRICS",
    "MIN_SAMPLES",
    "STAGES",
    "HolmFamily",
    "PairedResult",
    "RoughnessRow",
    "Summary",
    "check_p_values",
    "check_paired",
    "check_roughness_input",
    "check_samples",
    "holm_bonferroni",
    "paired_comparison",
    "roughness_table",
    "summary",
]

#: Roughness metrics a table may hold, in the order of its rows.
METRICS = ("Ra", "Rz")
#: Stages of a measuring point, in time order. ``baseline`` is optional.
STAGES = ("before", "baseline", "after")
#: The paired comparisons of a row: ``(name, earlier stage, later stage)``.
COMPARISONS = (("after_vs_before", "before", "after"), ("after_vs_baseline", "baseline", "after"))
#: A sample SD needs at least this many values.
MIN_SAMPLES = 2

HolmFamily = Literal["table", "comparison"]

NAN = float("nan")


# -- checks ---------------------------------------------------------------------------------


def _as_float_array(x: object, name: str) -> FloatArray:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be numbers: {e}") from None


def check_samples(values: npt.ArrayLike, name: str = "values") -> FloatArray:
    """Check a sample: shape (n,), finite, ``n ≥`` :data:`MIN_SAMPLES`.

    Returns
    -------
    values : array, shape (n,)

    Raises
    ------
    ValueError
        Naming ``name``: not numbers, not one-dimensional, a non-finite value (with its index),
        or fewer than two values.
    """
    a = _as_float_array(values, name)
    if a.ndim != 1:
        raise ValueError(f"{name} must have shape (n,), got {a.shape}")
    if a.shape[0] < MIN_SAMPLES:
        raise ValueError(
            f"{name} must have at least {MIN_SAMPLES} values for a sample SD, got {a.shape[0]}"
        )
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"{name}[{k}] must be finite, got {a[k]}")
    return a


def check_paired(
    first: npt.ArrayLike,
    second: npt.ArrayLike,
    names: tuple[str, str] = ("before", "after"),
) -> tuple[FloatArray, FloatArray]:
    """Check two paired samples (:func:`check_samples`) of equal length.

    Raises
    ------
    ValueError
        As :func:`check_samples`, or if the lengths differ.
    """
    x = check_samples(first, names[0])
    y = check_samples(second, names[1])
    if x.shape != y.shape:
        raise ValueError(
            f"{names[1]} has {y.shape[0]} values but {names[0]} has {x.shape[0]}: paired "
            "samples need one value per sub-measurement in each"
        )
    return x, y


def check_p_values(p_values: npt.ArrayLike, name: str = "p_values") -> FloatArray:
    """Check p-values: shape (m,) (m may be 0), each in [0, 1].

    Raises
    ------
    ValueError
        Naming ``name``: not one-dimensional, or a value that is NaN or outside [0, 1].
    """
    p = _as_float_array(p_values, name)
    if p.ndim != 1:
        raise ValueError(f"{name} must have shape (m,), got {p.shape}")
    bad = ~((p >= 0.0) & (p <= 1.0))
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"{name}[{k}] must be a probability in [0, 1], got {p[k]}")
    return p


def check_roughness_input(
    points: Mapping[str, Mapping[str, Mapping[str, npt.ArrayLike]]],
) -> dict[str, dict[str, dict[str, FloatArray]]]:
    """Check the input of :func:`roughness_table`.

    Parameters
    ----------
    points : mapping
        ``points[point][metric][stage]``: the ``n`` sub-measurements of one stage, with
        ``point`` a non-empty name, ``metric`` in :data:`METRICS` and ``stage`` in
        :data:`STAGES` (``before`` and ``after`` required, ``baseline`` optional).

    Returns
    -------
    points : dict
        The same structure with every sample a float array, in the input's order.

    Raises
    ------
    ValueError
        Naming the field (``points['MP1']['Ra']['after']``) and the reason: no points, an empty
        or non-string point name, no metrics, an unknown metric or stage, a missing ``before``
        or ``after``, a bad sample (:func:`check_samples`), a negative value (roughness is
        ≥ 0), or stages of unequal length.
    """
    if not isinstance(points, Mapping):
        raise ValueError(f"points must be a mapping of point name to metrics, got {points!r}")
    if not points:
        raise ValueError("points must hold at least one measuring point")
    out: dict[str, dict[str, dict[str, FloatArray]]] = {}
    for point, metrics in points.items():
        where = f"points[{point!r}]"
        if not isinstance(point, str) or not point.strip():
            raise ValueError(f"{where}: a point name must be a non-empty string")
        if not isinstance(metrics, Mapping) or not metrics:
            raise ValueError(f"{where} must map at least one metric ({', '.join(METRICS)})")
        out[point] = {}
        for metric, stages in metrics.items():
            where = f"points[{point!r}][{metric!r}]"
            if metric not in METRICS:
                raise ValueError(f"{where}: unknown metric, expected one of {', '.join(METRICS)}")
            if not isinstance(stages, Mapping):
                raise ValueError(f"{where} must map stages ({', '.join(STAGES)}) to values")
            unknown = [s for s in stages if s not in STAGES]
            if unknown:
                raise ValueError(
                    f"{where}: unknown stage {unknown[0]!r}, expected one of {', '.join(STAGES)}"
                )
            missing = [s for s in ("before", "after") if s not in stages]
            if missing:
                raise ValueError(f"{where}: missing stage {missing[0]!r}")
            samples: dict[str, FloatArray] = {}
            for stage in STAGES:
                if stage not in stages:
                    continue
                field = f"{where}[{stage!r}]"
                a = check_samples(stages[stage], field)
                if np.any(a < 0.0):
                    k = int(np.argmax(a < 0.0))
                    raise ValueError(f"{field}[{k}] must be ≥ 0 (a roughness), got {a[k]}")
                first = next(iter(samples.items()), None)
                if first is not None and first[1].shape != a.shape:
                    raise ValueError(
                        f"{field} has {a.shape[0]} values but {first[0]!r} has "
                        f"{first[1].shape[0]}: paired stages need one value per "
                        "sub-measurement in each"
                    )
                samples[stage] = a
            out[point][metric] = samples
    return out


# -- statistics -----------------------------------------------------------------------------


class Summary(NamedTuple):
    """Mean, sample SD (``ddof = 1``) and size of a sample, in the sample's unit."""

    mean: float
    sd: float
    n: int


def summary(values: npt.ArrayLike) -> Summary:
    """Mean and sample SD of ``values`` (shape (n,), n ≥ 2, finite).

    Raises
    ------
    ValueError
        From :func:`check_samples`.
    """
    a = check_samples(values)
    return Summary(float(np.mean(a)), float(np.std(a, ddof=1)), int(a.shape[0]))


class PairedResult(NamedTuple):
    """A paired t-test of an earlier and a later stage, differences ``earlier - later``.

    Attributes
    ----------
    n : int
        Pairs.
    mean_difference, sd_difference : float
        Mean and sample SD of the differences (positive mean: the later stage is lower).
    t : float
        ``mean_difference / (sd_difference / √n)``; ±inf if every difference is the same
        non-zero value, NaN if every difference is zero.
    df : int
        ``n - 1``.
    p : float
        Two-sided p, unadjusted; 0 when ``t`` is infinite, NaN when it is.
    d_z : float
        ``mean_difference / sd_difference``: the effect size of this test (``t = d_z √n``).
    d_av : float
        ``mean_difference / ((sd_earlier + sd_later) / 2)``.
    """

    n: int
    mean_difference: float
    sd_difference: float
    t: float
    df: int
    p: float
    d_z: float
    d_av: float


def _ratio(num: float, den: float) -> float:
    """``num / den`` with ``x / 0 = ±inf`` and ``0 / 0 = NaN``, without a warning."""
    if den != 0.0:
        return num / den
    return NAN if num == 0.0 else math.copysign(math.inf, num)


def _two_sided_p(t: float, df: int) -> float:
    from scipy.special import stdtr

    if math.isnan(t):
        return NAN
    return float(min(1.0, 2.0 * stdtr(df, -abs(t))))


def paired_comparison(before: npt.ArrayLike, after: npt.ArrayLike) -> PairedResult:
    """Paired t-test and Cohen's d of two paired samples (the module docstring has the maths).

    Parameters
    ----------
    before : array-like, shape (n,)
        The earlier stage (before polishing, or the baseline pass).
    after : array-like, shape (n,)
        The later stage; ``after[k]`` is the same sub-measurement as ``before[k]``.

    Returns
    -------
    PairedResult
        Of the differences ``before - after``.

    Raises
    ------
    ValueError
        From :func:`check_paired`.
    """
    x, y = check_paired(before, after)
    n = int(x.shape[0])
    delta = x - y
    mean = float(np.mean(delta))
    sd = float(np.std(delta, ddof=1))
    t = _ratio(mean, sd / math.sqrt(n))
    sd_av = 0.5 * (float(np.std(x, ddof=1)) + float(np.std(y, ddof=1)))
    return PairedResult(
        n=n,
        mean_difference=mean,
        sd_difference=sd,
        t=t,
        df=n - 1,
        p=_two_sided_p(t, n - 1),
        d_z=_ratio(mean, sd),
        d_av=_ratio(mean, sd_av),
    )


def holm_bonferroni(p_values: npt.ArrayLike) -> FloatArray:
    """Holm–Bonferroni step-down adjusted p-values, in the input's order.

    Parameters
    ----------
    p_values : array-like, shape (m,)
        Raw p-values of one family of tests, each in [0, 1]; ``m = 0`` gives an empty array.

    Returns
    -------
    p_adjusted : array, shape (m,)
        ``max over j ≤ k of min(1, (m - j + 1) p_(j))`` for the value of rank ``k``: at least
        the raw p, in the same order as the raw p (ties get equal values), at most 1. Reject
        a hypothesis at family-wise level α when its adjusted p ≤ α.

    Raises
    ------
    ValueError
        From :func:`check_p_values`.
    """
    p = check_p_values(p_values)
    m = p.shape[0]
    order = np.argsort(p, kind="stable")
    scaled = (m - np.arange(m)) * p[order]
    adjusted = np.empty(m)
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate(scaled))
    return adjusted


# -- the table ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RoughnessRow:
    """One row of the roughness table: a measuring point and a metric.

    Attributes
    ----------
    point, metric : str
    before, baseline, after : Summary
        Per stage; ``baseline`` is None if it was not measured.
    after_vs_before : PairedResult
        Differences ``before - after`` (a reduction is positive).
    after_vs_baseline : PairedResult or None
        Differences ``baseline - after``; None without a baseline.
    p_adj_after_vs_before : float
        Holm-adjusted p of ``after_vs_before`` over the family chosen in
        :func:`roughness_table`; NaN if its raw p is NaN.
    p_adj_after_vs_baseline : float or None
        Likewise; None without a baseline.
    """

    point: str
    metric: str
    before: Summary
    baseline: Summary | None
    after: Summary
    after_vs_before: PairedResult
    after_vs_baseline: PairedResult | None
    p_adj_after_vs_before: float
    p_adj_after_vs_baseline: float | None


def _adjust(p: list[float]) -> list[float]:
    """Holm over the defined p-values of ``p``; NaN entries stay NaN."""
    raw = np.asarray(p, dtype=np.float64)
    out = np.full(raw.shape, NAN)
    defined = ~np.isnan(raw)
    out[defined] = holm_bonferroni(raw[defined])
    return [float(v) for v in out]


def roughness_table(
    points: Mapping[str, Mapping[str, Mapping[str, npt.ArrayLike]]],
    holm_family: HolmFamily = "table",
) -> list[RoughnessRow]:
    """Summaries, paired tests and Holm-adjusted p-values per measuring point and metric.

    Parameters
    ----------
    points : mapping
        ``points[point][metric][stage]`` → the ``n`` sub-measurements (µm for Ra and Rz), as
        :func:`check_roughness_input` describes; the ``k``-th value of each stage of one point
        and metric is the same sub-measurement.
    holm_family : {"table", "comparison"}
        ``"table"`` (default): one Holm family of every test in the table. ``"comparison"``:
        one family per comparison (after vs before; after vs baseline) over all the rows.

    Returns
    -------
    rows : list of RoughnessRow
        Points in the input's order, and within a point the metrics in :data:`METRICS` order.

    Raises
    ------
    ValueError
        From :func:`check_roughness_input`, or an unknown ``holm_family``.
    """
    if holm_family not in ("table", "comparison"):
        raise ValueError(f"holm_family must be 'table' or 'comparison', got {holm_family!r}")
    checked = check_roughness_input(points)
    cells: list[tuple[str, str, dict[str, FloatArray]]] = [
        (point, metric, metrics[metric])
        for point, metrics in checked.items()
        for metric in METRICS
        if metric in metrics
    ]
    tests: dict[str, list[PairedResult | None]] = {name: [] for name, _, _ in COMPARISONS}
    for _, _, samples in cells:
        for name, earlier, later in COMPARISONS:
            present = earlier in samples
            result = paired_comparison(samples[earlier], samples[later]) if present else None
            tests[name].append(result)

    # Each family: its tests in a fixed order, adjusted together, written back by position.
    families = [list(tests)] if holm_family == "table" else [[name] for name in tests]
    adjusted: dict[str, list[float | None]] = {name: [None] * len(cells) for name in tests}
    for family in families:
        members = [
            (name, k, result)
            for name in family
            for k, result in enumerate(tests[name])
            if result is not None
        ]
        p_adj = _adjust([result.p for _, _, result in members])
        for (name, k, _), value in zip(members, p_adj, strict=True):
            adjusted[name][k] = value

    rows: list[RoughnessRow] = []
    for k, (point, metric, samples) in enumerate(cells):
        vs_before = tests["after_vs_before"][k]
        p_before = adjusted["after_vs_before"][k]
        assert vs_before is not None and p_before is not None  # before and after are required
        rows.append(
            RoughnessRow(
                point=point,
                metric=metric,
                before=summary(samples["before"]),
                baseline=summary(samples["baseline"]) if "baseline" in samples else None,
                after=summary(samples["after"]),
                after_vs_before=vs_before,
                after_vs_baseline=tests["after_vs_baseline"][k],
                p_adj_after_vs_before=p_before,
                p_adj_after_vs_baseline=adjusted["after_vs_baseline"][k],
            )
        )
    return rows
