"""Tests for core.removal: depth maps, removed / net volumes and the material removal rate.

A paraboloid cap of known volume is the reference for the volume sum; random maps come from
seeded generators, so every run tests the same cases. The paper check uses Table 7 of
Wahballa et al. (2025).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from core.removal import (
    Removal,
    added_volume_mm3,
    check_height_map,
    check_positive,
    depth_map_mm,
    mrr_mm3_per_s,
    net_volume_mm3,
    removal,
    removed_volume_mm3,
)

SEEDS = range(8)

#: Table 7, Path 1: point, ΔZ baseline (mm), MRR baseline (mm³/s), ΔZ ABBIFC, MRR ABBIFC.
TABLE7 = (
    ("P0", 1.00, 0.017, 1.54, 0.026),
    ("P1", 1.35, 0.022, 1.56, 0.026),
    ("P2", 0.66, 0.011, 0.74, 0.012),
    ("P3", 1.61, 0.027, 2.00, 0.033),
    ("P4", 1.09, 0.018, 1.51, 0.025),
    ("P5", 2.09, 0.035, 2.44, 0.041),
    ("P6", 0.97, 0.016, 1.34, 0.022),
    ("P7", 1.85, 0.031, 2.20, 0.037),
    ("P8", 1.29, 0.022, 1.65, 0.028),
)
#: Table 7 rounds ΔZ to 0.01 mm and MRR to 0.001 mm³/s.
ROUND_DZ_MM = 0.005
ROUND_MRR = 0.0005


def cap_maps(
    radius_mm: float, depth_mm: float, step_mm: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Before and after maps of a paraboloid dimple on a tilted, wavy plane.

    The dimple removes ``depth · (1 - r² / radius²)`` inside ``r < radius``; its volume is
    ``π radius² depth / 2``. The grid's nodes are offset from the centre by a fraction of a
    step, so the sum is not helped by symmetry.
    """
    half = 1.3 * radius_mm
    x = np.arange(-half, half, step_mm) + 0.37 * step_mm
    X, Y = np.meshgrid(x, x)
    surface = 12.0 + 0.02 * X - 0.03 * Y + 0.01 * np.sin(X) * np.cos(2 * Y)
    dimple = np.maximum(0.0, depth_mm * (1.0 - (X**2 + Y**2) / radius_mm**2))
    return surface, surface - dimple, math.pi * radius_mm**2 * depth_mm / 2


# -- the volume -----------------------------------------------------------------------------


def test_paraboloid_cap_volume_converges_to_the_closed_form() -> None:
    errors = []
    for step in (0.2, 0.1, 0.05, 0.025):
        before, after, exact = cap_maps(2.0, 0.05, step)
        r = removal(before, after, step, step)
        errors.append(abs(r.removed_volume_mm3 - exact) / exact)
        assert r.net_volume_mm3 == pytest.approx(r.removed_volume_mm3, rel=1e-9)
        assert r.added_volume_mm3 == pytest.approx(0.0, abs=1e-9 * exact)
        assert r.max_depth_mm == pytest.approx(0.05, rel=0.02)
    # The node sum is second order in the step (the kink at the rim adds a wobble): 1.7e-6 of
    # the volume at a step of 1/80 of the radius.
    assert errors[-1] < 1e-5
    assert errors[0] > errors[-1]
    assert errors[-1] < errors[0] / 16


@pytest.mark.parametrize("seed", SEEDS)
def test_volumes_scale_and_split(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 30)), int(rng.integers(1, 30)))
    before = rng.normal(5.0, 0.1, shape)
    after = before - rng.normal(0.01, 0.02, shape)
    dx, dy = float(rng.uniform(0.001, 2.0)), float(rng.uniform(0.001, 2.0))
    r = removal(before, after, dx, dy, time_s=30.0)
    dz = before - after
    assert_allclose(r.depth_mm, dz, rtol=0, atol=0)
    assert r.removed_volume_mm3 == pytest.approx(np.sum(dz[dz > 0]) * dx * dy, rel=1e-12)
    assert r.net_volume_mm3 == pytest.approx(
        r.removed_volume_mm3 - r.added_volume_mm3, rel=1e-9, abs=1e-15
    )
    assert r.area_mm2 == pytest.approx(shape[0] * shape[1] * dx * dy, rel=1e-12)
    assert r.mean_depth_mm * r.area_mm2 == pytest.approx(r.net_volume_mm3, rel=1e-9, abs=1e-15)
    assert r.max_depth_mm == np.max(dz)
    # Spacing scales the volumes; a common offset of both maps changes nothing.
    k = float(rng.uniform(0.5, 3.0))
    scaled = removal(before + 100.0, after + 100.0, k * dx, dy)
    assert scaled.removed_volume_mm3 == pytest.approx(k * r.removed_volume_mm3, rel=1e-9)
    assert scaled.net_volume_mm3 == pytest.approx(k * r.net_volume_mm3, rel=1e-6, abs=1e-12)
    # Swapping the maps swaps removed and added and negates the net.
    swapped = removal(after, before, dx, dy)
    assert swapped.removed_volume_mm3 == pytest.approx(r.added_volume_mm3, rel=1e-12)
    assert swapped.added_volume_mm3 == pytest.approx(r.removed_volume_mm3, rel=1e-12)
    assert swapped.net_volume_mm3 == pytest.approx(-r.net_volume_mm3, rel=1e-12)


def test_clipping_bias_under_pure_noise() -> None:
    """No removal, noise of SD σ: the net volume is about 0, the removed one σ/√(2π) · area."""
    rng = np.random.default_rng(11)
    sigma, dx, dy, shape = 0.002, 0.05, 0.04, (400, 500)
    before = rng.normal(0.0, 1.0, shape)
    after = before + rng.normal(0.0, sigma, shape)
    r = removal(before, after, dx, dy)
    n = shape[0] * shape[1]
    # Standard errors of the two sums, times four.
    assert abs(r.net_volume_mm3) < 4 * sigma * math.sqrt(n) * dx * dy
    # max(0, e) for e ~ N(0, σ²) has mean σ/√(2π) and variance σ² (1/2 - 1/(2π)).
    expected = sigma / math.sqrt(2 * math.pi) * r.area_mm2
    relative_se = math.sqrt(0.5 - 1 / (2 * math.pi)) * math.sqrt(2 * math.pi) / math.sqrt(n)
    assert r.removed_volume_mm3 == pytest.approx(expected, rel=4 * relative_se)
    assert r.removed_volume_mm3 > 10 * abs(r.net_volume_mm3)


def test_the_functions_agree_with_removal() -> None:
    before, after, _ = cap_maps(1.0, 0.02, 0.05)
    after[0, :5] += 0.003  # a little material "added"
    r = removal(before, after, 0.05, 0.04, time_s=12.5)
    dz = depth_map_mm(before, after)
    assert removed_volume_mm3(dz, 0.05, 0.04) == r.removed_volume_mm3
    assert added_volume_mm3(dz, 0.05, 0.04) == r.added_volume_mm3 > 0.0
    assert net_volume_mm3(dz, 0.05, 0.04) == r.net_volume_mm3
    assert r.mrr_mm3_per_s == mrr_mm3_per_s(r.removed_volume_mm3, 12.5)
    assert not r.depth_mm.flags.writeable
    assert isinstance(r, Removal)
    assert removal(before, after, 0.05, 0.04).mrr_mm3_per_s is None


@pytest.mark.parametrize("seed", SEEDS)
def test_mrr_is_volume_over_time(seed: int) -> None:
    rng = np.random.default_rng(seed)
    volume, t = float(rng.uniform(0.0, 50.0)), float(rng.uniform(1.0, 120.0))
    assert mrr_mm3_per_s(volume, t) * t == pytest.approx(volume, rel=1e-12)
    assert mrr_mm3_per_s(volume, 2 * t) == pytest.approx(mrr_mm3_per_s(volume, t) / 2, rel=1e-12)
    assert mrr_mm3_per_s(-volume, t) == pytest.approx(-mrr_mm3_per_s(volume, t), rel=1e-12)


# -- checks ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("before", "after", "message"),
    [
        (np.zeros((3, 4)), np.zeros((4, 3)), r"after_mm has shape \(4, 3\) but before_mm has"),
        (np.zeros(5), np.zeros(5), r"before_mm must have shape \(ny, nx\)"),
        (np.zeros((0, 3)), np.zeros((0, 3)), "at least one node"),
        (np.zeros((2, 2)), np.array([[0.0, 0.0], [0.0, np.nan]]), r"after_mm\[1, 1\] must be"),
        (np.array([[np.inf]]), np.zeros((1, 1)), r"before_mm\[0, 0\] must be finite"),
        ([["a"]], np.zeros((1, 1)), "before_mm must be numbers"),
    ],
)
def test_bad_maps_are_named(before: object, after: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        removal(before, after, 1.0, 1.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("dx", "dy", "time_s", "message"),
    [
        (0.0, 1.0, None, "dx_mm must be finite and > 0"),
        (1.0, -0.1, None, "dy_mm must be finite and > 0"),
        (math.nan, 1.0, None, "dx_mm must be finite and > 0"),
        (1.0, math.inf, None, "dy_mm must be finite and > 0"),
        (True, 1.0, None, "dx_mm must be a number"),
        ("1", 1.0, None, "dx_mm must be a number"),
        (1.0, 1.0, 0.0, "time_s must be finite and > 0"),
        (1.0, 1.0, -3.0, "time_s must be finite and > 0"),
    ],
)
def test_bad_spacing_and_time_are_named(
    dx: object, dy: object, time_s: object, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        removal(np.ones((2, 2)), np.zeros((2, 2)), dx, dy, time_s)  # type: ignore[arg-type]


def test_small_checks() -> None:
    assert check_positive(np.float32(0.5), "dx_mm") == 0.5
    assert check_height_map([[1, 2]]).dtype == np.float64
    with pytest.raises(ValueError, match="volume_mm3 must be finite"):
        mrr_mm3_per_s(math.nan, 1.0)
    with pytest.raises(ValueError, match=r"depth_mm\[0, 1\] must be finite"):
        removed_volume_mm3([[0.0, math.nan]], 1.0, 1.0)


# -- the paper's Table 7 ---------------------------------------------------------------------


def test_table7_implies_one_polishing_time_of_60_s() -> None:
    """Table 7's MRR is its ΔZ over one time: ΔZ / MRR lies in [59.8, 60.2] s for all 18
    entries, allowing for the table's rounding, and 60 s reproduces every MRR it prints to
    within that rounding.

    The table's ΔZ is a depth in mm and its MRR is in mm³/s, so the table divides ΔZ as if it
    were the volume removed over 1 mm² (or the MRR is per unit area).
    """
    p01_baseline = TABLE7[0][1] / TABLE7[0][2]
    p01_abbifc = TABLE7[0][3] / TABLE7[0][4]
    assert p01_baseline == pytest.approx(58.8, abs=0.05)
    assert p01_abbifc == pytest.approx(59.2, abs=0.05)
    low, high = 0.0, math.inf
    for _, *entries in TABLE7:
        for dz_mm, mrr in zip(entries[::2], entries[1::2], strict=True):
            low = max(low, (dz_mm - ROUND_DZ_MM) / (mrr + ROUND_MRR))
            high = min(high, (dz_mm + ROUND_DZ_MM) / (mrr - ROUND_MRR))
    assert 59.7 < low < 60.0 < high < 60.3
    for _, *entries in TABLE7:
        for dz_mm, mrr in zip(entries[::2], entries[1::2], strict=True):
            # ΔZ uniform over one 1 mm × 1 mm cell, polished for 60 s.
            r = removal([[dz_mm]], [[0.0]], 1.0, 1.0, time_s=60.0)
            assert r.mrr_mm3_per_s is not None
            assert abs(r.mrr_mm3_per_s - mrr) <= ROUND_MRR + ROUND_DZ_MM / 60.0 + 1e-12
