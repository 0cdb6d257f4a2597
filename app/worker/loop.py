"""Pacing of the control loop: absolute deadlines, SCHED_FIFO when permitted, period statistics.

:class:`Pacer` wakes the loop on the grid ``t0 + k·period``: a late tick does not move the
ticks after it (a relative sleep would drift by every tick's jitter). It sleeps until
``spin_s`` before the deadline and spins the rest, because ``time.sleep`` wakes 50–100 µs late
on a stock kernel; under ``SCHED_FIFO`` it never spins, since a spinning real-time thread
starves every other thread of its CPU (the telemetry writer, the kernel's own work).

:class:`PeriodStats` keeps every measured period in a ring buffer and the running count, mean,
maximum and overruns over all of them. :class:`VirtualClock` is a clock whose time moves only
when something sleeps: with it the loop runs a simulated cell faster than real time.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DEFAULT_SPIN_S",
    "LoopStats",
    "Pacer",
    "PeriodStats",
    "VirtualClock",
    "normal_priority",
    "try_realtime",
]

#: Spin this long before a deadline: a little more than ``time.sleep``'s usual oversleep.
DEFAULT_SPIN_S = 0.0002


def try_realtime(priority: int = 50) -> bool:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority``; True if that worked.

    Needs ``CAP_SYS_NICE`` (or an rtprio limit); without it the call is refused and the loop
    runs under the normal scheduler, which is reported rather than treated as an error.
    """
    setscheduler = getattr(os, "sched_setscheduler", None)
    policy = getattr(os, "SCHED_FIFO", None)
    if setscheduler is None or policy is None:
        return False
    try:
        setscheduler(0, policy, os.sched_param(priority))
    except (OSError, ValueError):
        return False
    return True


def normal_priority() -> None:
    """Put the calling thread back under the normal scheduler.

    A thread started by a SCHED_FIFO thread inherits its policy; the loop's helpers (the
    telemetry writer, the job preparation) must not compete with the loop at its priority.
    """
    setscheduler = getattr(os, "sched_setscheduler", None)
    policy = getattr(os, "SCHED_OTHER", None)
    if setscheduler is None or policy is None:
        return
    with contextlib.suppress(OSError, ValueError):
        setscheduler(0, policy, os.sched_param(0))


class VirtualClock:
    """Simulated time: :meth:`sleep` advances it, nothing else does.

    ``clock`` and ``sleep`` go wherever ``time.monotonic`` and ``time.sleep`` would. ``step_s``
    adds that much per :meth:`clock` call, for code that spins on the clock.
    """

    def __init__(self, start_s: float = 0.0, step_s: float = 0.0) -> None:
        self.now_s = float(start_s)
        self.step_s = float(step_s)
        self.sleeps: int = 0

    def clock(self) -> float:
        self.now_s += self.step_s
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        if seconds > 0.0:
            self.now_s += seconds

    def advance(self, seconds: float) -> None:
        """Time passes without a sleep (work that takes long, in a test)."""
        self.now_s += seconds


class Pacer:
    """Sleeps the loop to absolute deadlines ``t0 + k·period_s``.

    Parameters
    ----------
    period_s : float
        The loop period, s, > 0.
    clock, sleep : callables
        ``time.monotonic`` and ``time.sleep`` unless a test passes others.
    spin_s : float
        Sleep to this long before the deadline, then spin (0: sleep all the way).
    realtime : bool
        The loop runs under SCHED_FIFO: never spin.

    Attributes
    ----------
    late : int
        Ticks whose deadline had already passed when :meth:`wait` was called.
    skipped : int
        Whole periods dropped from the grid because the loop was more than a period behind
        (it then resumes on the next grid point instead of racing through the backlog).
    """

    def __init__(
        self,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = DEFAULT_SPIN_S,
        realtime: bool = False,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s: must be positive and finite (got {period_s})")
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ValueError(f"spin_s: must be ≥ 0 and finite (got {spin_s})")
        self.period_s = float(period_s)
        self._clock = clock
        self._sleep = sleep
        self.spin_s = float(spin_s)
        self.realtime = realtime
        self._t0: float | None = None
        self._k = 0
        self.late = 0
        self.skipped = 0

    def start(self, t0_s: float | None = None) -> None:
        """Anchor the grid at ``t0_s`` (default: now); the first deadline is one period later."""
        self._t0 = self._clock() if t0_s is None else float(t0_s)
        self._k = 0
        self.late = 0
        self.skipped = 0

    @property
    def next_deadline_s(self) -> float:
        if self._t0 is None:
            raise RuntimeError("Pacer.start() first")
        return self._t0 + (self._k + 1) * self.period_s

    def wait(self) -> float:
        """Return at the next deadline (at once if it has passed); returns that deadline."""
        if self._t0 is None:
            self.start()
        assert self._t0 is not None
        self._k += 1
        deadline = self._t0 + self._k * self.period_s
        now = self._clock()
        if now >= deadline:
            self.late += 1
            behind = math.floor((now - deadline) / self.period_s)
            if behind > 0:
                self._k += behind
                self.skipped += behind
                deadline = self._t0 + self._k * self.period_s
            return deadline
        spin = 0.0 if self.realtime else self.spin_s
        remaining = deadline - now - spin
        if remaining > 0.0:
            self._sleep(remaining)
        if spin > 0.0:
            while self._clock() < deadline:
                pass
        elif self.realtime:
            # Sleep's own granularity may wake it early by a few µs: sleep again, never spin.
            now = self._clock()
            while now < deadline:
                self._sleep(deadline - now)
                now = self._clock()
        return deadline


@dataclass(frozen=True)
class LoopStats:
    """The loop's timing, for snapshots and reports (s; ``overruns`` counts periods longer
    than the overrun factor times the nominal one)."""

    count: int
    mean_s: float
    p50_s: float
    p99_s: float
    max_s: float
    overruns: int
    nominal_s: float

    def as_us(self) -> dict[str, float]:
        """The same in µs (and the counts), for tables and JSON."""
        return {
            "count": float(self.count),
            "mean_us": self.mean_s * 1e6,
            "p50_us": self.p50_s * 1e6,
            "p99_us": self.p99_s * 1e6,
            "max_us": self.max_s * 1e6,
            "overruns": float(self.overruns),
        }


class PeriodStats:
    """Every loop period: a ring buffer of the last ``capacity``, and running totals of all.

    Percentiles come from the ring (or its last ``window`` entries); count, mean, maximum and
    overruns cover every period recorded since construction or :meth:`reset`.
    """

    def __init__(self, nominal_s: float, overrun_factor: float = 1.5, capacity: int = 65536):
        if not (math.isfinite(nominal_s) and nominal_s > 0.0):
            raise ValueError(f"nominal_s: must be positive and finite (got {nominal_s})")
        if capacity < 1:
            raise ValueError(f"capacity: must be ≥ 1 (got {capacity})")
        self.nominal_s = float(nominal_s)
        self.overrun_limit_s = float(overrun_factor) * self.nominal_s
        self._ring: FloatArray = np.zeros(capacity)
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self._sum = 0.0
        self.max_s = 0.0
        self.overruns = 0
        self.consecutive_overruns = 0
        self.last_s = math.nan

    def record(self, period_s: float) -> None:
        self._ring[self.count % self._ring.shape[0]] = period_s
        self.count += 1
        self._sum += period_s
        self.last_s = period_s
        if period_s > self.max_s:
            self.max_s = period_s
        if period_s > self.overrun_limit_s:
            self.overruns += 1
            self.consecutive_overruns += 1
        else:
            self.consecutive_overruns = 0

    @property
    def mean_s(self) -> float:
        return self._sum / self.count if self.count else math.nan

    def periods(self, window: int | None = None) -> FloatArray:
        """The kept periods, oldest first (the last ``window`` of them if given)."""
        size = self._ring.shape[0]
        n = min(self.count, size)
        if window is not None:
            n = min(n, window)
        end = self.count % size
        idx = (np.arange(end - n, end)) % size
        out: FloatArray = self._ring[idx]
        return out

    def summary(self, window: int | None = None) -> LoopStats:
        kept = self.periods(window)
        if kept.size:
            p50, p99 = (float(v) for v in np.percentile(kept, [50.0, 99.0]))
        else:
            p50 = p99 = math.nan
        return LoopStats(
            count=self.count,
            mean_s=self.mean_s,
            p50_s=p50,
            p99_s=p99,
            max_s=self.max_s if self.count else math.nan,
            overruns=self.overruns,
            nominal_s=self.nominal_s,
        )
