"""app.formats.pose_csv.iter_trajectory_csv: the trajectory CSV a window at a time, in bounded
memory."""

from __future__ import annotations

import tracemalloc

import pytest

from app.formats.pose_csv import CSV_WINDOW_SAMPLES, iter_trajectory_csv, trajectory_csv_text
from core.planner import PlannerInput, PlannerOptions, plan_motion, plan_trajectory
from core.poses import pq_from_ur_pose_mm
from tests.conftest import load_table


def table1_input(**kw: object) -> PlannerInput:
    p, q = pq_from_ur_pose_mm(load_table("paper-table1"))
    args: dict[str, object] = {"v_max_m_per_s": 0.05, "rate_hz": 100.0}
    args.update(kw)
    return PlannerInput(p, q, **args)  # type: ignore[arg-type]


@pytest.mark.parametrize("window", [1, 7, 1000, 1001, CSV_WINDOW_SAMPLES])
@pytest.mark.parametrize("fit", ["interpolate", "composite"])
def test_the_stream_is_the_text_of_the_whole_trajectory(window: int, fit: str) -> None:
    """Byte for byte what `polishcell plan` writes, whichever windows the samples fall in
    (Table 1 at 100 Hz: 3,465 samples, so every window size but the last crosses several)."""
    inp = table1_input(options=PlannerOptions(fit=fit))  # type: ignore[arg-type]
    whole = trajectory_csv_text(plan_trajectory(inp)).encode()
    chunks = list(iter_trajectory_csv(plan_motion(inp), window))
    assert b"".join(chunks) == whole
    n = plan_motion(inp).n_samples
    assert len(chunks) == 1 + -(-n // window)  # the header, then one chunk per window


def test_the_stream_at_the_window_size_is_the_whole_text() -> None:
    """Exactly one, two and two-and-one windows of the service's own size."""
    for n in (CSV_WINDOW_SAMPLES, 2 * CSV_WINDOW_SAMPLES, 2 * CSV_WINDOW_SAMPLES + 1):
        rate = (n - 1) / plan_motion(table1_input()).profile.duration_s
        inp = table1_input(rate_hz=rate)
        motion = plan_motion(inp)
        assert motion.n_samples in (n, n + 1)
        assert (
            b"".join(iter_trajectory_csv(motion))
            == trajectory_csv_text(plan_trajectory(inp)).encode()
        )


def test_memory_does_not_grow_with_the_number_of_samples() -> None:
    """100,000 samples are ~15 MB of text, and sampled at once ~40 MB of arrays; streamed,
    the peak of Python's allocations (numpy's included) is one window's, a few MB."""
    inp = table1_input(duration_s=100.0, v_max_m_per_s=None, rate_hz=1000.0)
    motion = plan_motion(inp)
    assert motion.n_samples == 100_001
    sent = 0
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        for chunk in iter_trajectory_csv(motion):
            sent += len(chunk)
        _now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    print(f"peak {peak / 1e6:.1f} MB for {sent / 1e6:.1f} MB sent")
    assert sent > 14e6
    assert peak < 8e6, f"peak {peak / 1e6:.1f} MB for {sent / 1e6:.1f} MB sent"
