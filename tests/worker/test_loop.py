"""Pacing on absolute deadlines, with a fake clock; period statistics; SCHED_FIFO's fallback."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from app.worker import loop
from app.worker.loop import Pacer, PeriodStats, VirtualClock, try_realtime

P = 0.01


def run_ticks(vt: VirtualClock, pacer: Pacer, work_s: list[float]) -> list[float]:
    """Tick starts for ticks whose work takes ``work_s`` each."""
    pacer.start()
    starts = []
    for w in work_s:
        starts.append(vt.clock())
        vt.advance(w)
        pacer.wait()
    return starts


def test_deadlines_are_absolute_a_late_tick_does_not_shift_later_ones() -> None:
    vt = VirtualClock()
    pacer = Pacer(P, vt.clock, vt.sleep, spin_s=0.0)
    starts = run_ticks(vt, pacer, [0.001, 0.001, 0.001, 0.016, 0.001, 0.001, 0.001])
    # Tick 3 overran to 0.046: tick 4 starts at once, tick 5 is back on the grid at 0.05.
    np.testing.assert_allclose(starts, [0.0, 0.01, 0.02, 0.03, 0.046, 0.05, 0.06], atol=1e-12)
    assert (pacer.late, pacer.skipped) == (1, 0)
    stats = PeriodStats(P)
    for period in np.diff(starts):
        stats.record(float(period))
    assert stats.overruns == 1 and stats.max_s == pytest.approx(0.016)


def test_a_loop_behind_by_more_than_a_period_rejoins_the_grid() -> None:
    vt = VirtualClock()
    pacer = Pacer(P, vt.clock, vt.sleep, spin_s=0.0)
    starts = run_ticks(vt, pacer, [0.001, 0.035, 0.001, 0.001])
    # Tick 1 ends at 0.045, past the deadlines at 0.02, 0.03 and 0.04: tick 2 starts at once
    # and the two whole periods missed are skipped, not raced through.
    np.testing.assert_allclose(starts, [0.0, 0.01, 0.045, 0.05], atol=1e-12)
    assert (pacer.late, pacer.skipped) == (1, 2)


def test_many_ticks_do_not_drift() -> None:
    vt = VirtualClock()
    pacer = Pacer(0.002, vt.clock, vt.sleep, spin_s=0.0)
    rng = np.random.default_rng(0)
    starts = run_ticks(vt, pacer, rng.uniform(0.0, 0.0019, 10_000).tolist())
    assert starts[-1] == pytest.approx(9_999 * 0.002, abs=1e-9)


def test_it_sleeps_to_spin_s_before_the_deadline_then_spins() -> None:
    vt = VirtualClock(step_s=1e-6)  # each clock read takes 1 µs
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        vt.sleep(s)

    pacer = Pacer(P, vt.clock, sleep, spin_s=0.0002)
    pacer.start()
    vt.advance(0.003)
    deadline = pacer.wait()
    assert deadline == pytest.approx(P, abs=5e-6)
    assert len(slept) == 1 and slept[0] == pytest.approx(P - 0.003 - 0.0002, abs=5e-6)
    assert P <= vt.now_s <= P + 5e-6  # the spin ended on the deadline


@pytest.mark.parametrize("realtime", [False, True])
def test_under_sched_fifo_it_never_spins(realtime: bool) -> None:
    vt = VirtualClock(step_s=1e-6)
    reads = 0

    def clock() -> float:
        nonlocal reads
        reads += 1
        return vt.clock()

    pacer = Pacer(P, clock, vt.sleep, spin_s=0.0002, realtime=realtime)
    pacer.start()
    for k in range(1, 6):
        reads = 0
        pacer.wait()
        assert k * P <= vt.now_s <= k * P + 5e-6
        # Spinning reads the clock ~200 times (1 µs a read over 200 µs); sleeping twice.
        assert (reads <= 3) == realtime, reads
    assert vt.sleeps == 5


def test_bad_periods_are_refused() -> None:
    with pytest.raises(ValueError, match="period_s"):
        Pacer(0.0)
    with pytest.raises(ValueError, match="spin_s"):
        Pacer(0.002, spin_s=-1.0)


def test_period_stats_count_mean_percentiles_max_and_overruns() -> None:
    stats = PeriodStats(nominal_s=0.002, overrun_factor=1.5, capacity=1000)
    periods = [0.002] * 95 + [0.0031, 0.0032, 0.0029, 0.004, 0.002]
    for p in periods:
        stats.record(p)
    s = stats.summary()
    assert s.count == 100
    assert s.mean_s == pytest.approx(np.mean(periods))
    assert s.p50_s == pytest.approx(0.002)
    assert s.p99_s == pytest.approx(np.percentile(periods, 99))
    assert s.max_s == pytest.approx(0.004)
    assert s.overruns == 3  # 3.1, 3.2 and 4.0 ms are beyond 1.5 × 2 ms; 2.9 ms is not
    assert stats.consecutive_overruns == 0
    assert s.as_us()["max_us"] == pytest.approx(4000.0)


def test_period_stats_ring_keeps_the_last_periods_and_totals_keep_all() -> None:
    stats = PeriodStats(nominal_s=1.0, capacity=4)
    for p in [5.0, 1.0, 1.1, 1.2, 1.3, 1.4]:
        stats.record(p)
    np.testing.assert_allclose(stats.periods(), [1.1, 1.2, 1.3, 1.4])
    np.testing.assert_allclose(stats.periods(window=2), [1.3, 1.4])
    assert stats.count == 6 and stats.max_s == 5.0 and stats.overruns == 1
    assert stats.summary(window=2).p50_s == pytest.approx(1.35)
    assert math.isnan(PeriodStats(1.0).summary().p50_s)


def test_consecutive_overruns_reset_on_a_good_period() -> None:
    stats = PeriodStats(nominal_s=1.0)
    for p in [2.0, 2.0, 2.0]:
        stats.record(p)
    assert stats.consecutive_overruns == 3
    stats.record(1.0)
    assert stats.consecutive_overruns == 0 and stats.overruns == 3


def test_try_realtime_reports_refusal_and_success(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def refuse(pid: int, policy: int, param: object) -> None:
        calls.append((pid, policy))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(loop.os, "sched_setscheduler", refuse)
    assert try_realtime(50) is False
    assert calls == [(0, os.SCHED_FIFO)]
    monkeypatch.setattr(loop.os, "sched_setscheduler", lambda *a: None)
    assert try_realtime(50) is True
    monkeypatch.delattr(loop.os, "sched_setscheduler")
    assert try_realtime(50) is False


def test_virtual_clock_moves_only_when_slept_or_advanced() -> None:
    vt = VirtualClock(start_s=5.0)
    assert vt.clock() == vt.clock() == 5.0
    vt.sleep(0.25)
    vt.sleep(-1.0)
    vt.advance(0.5)
    assert vt.clock() == 5.75 and vt.sleeps == 2
