"""A simulated force/torque sensor: a :class:`~drivers.base.ForceSensor` the simulation feeds.

The simulated cell computes the wrench the sensor would see (its sensor model adds the noise,
bias and quantisation) and hands it over each tick with :meth:`SimForceSensor.push`; code that
runs against a real sensor reads it back through the ordinary interface. No threads, no I/O,
no clock of its own: the time of a sample is the simulation's, so a simulation can run faster
than real time.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from drivers.base import Device, DriverError, ForceSample, SensorHealth

__all__ = ["SimForceSensor"]

_SEQ_MOD = 1 << 32


class SimForceSensor(Device):
    """A force/torque sensor whose readings the simulation sets.

    Samples pushed while the sensor is not started are ignored, as a real sensor that is not
    streaming sends nothing. The sequence counts from 1 at each :meth:`start` and wraps at
    2**32 as a Net F/T's does. :meth:`bias` zeroes at the last pushed wrench.
    """

    def __init__(self) -> None:
        self._connected = False
        self._started = False
        # Plain floats: a push is one list and one small array, every tick of a simulation.
        self._offset: list[float] = [0.0] * 6
        self._raw: list[float] | None = None
        self._latest: ForceSample | None = None
        self._sequence = 0
        self._health = SensorHealth()

    def connect(self) -> None:
        self._connected = True

    def close(self) -> None:
        """Stop and disconnect. Idempotent."""
        self.stop()
        self._connected = False

    def start(self) -> None:
        """Begin accepting samples; resets the counters, faults and sequence.

        Raises
        ------
        DriverError
            Not connected.
        """
        if not self._connected:
            raise DriverError("simulated sensor: not connected")
        if self._started:
            return
        self._started = True
        self._latest = None
        self._sequence = 0
        self._health = SensorHealth()

    def stop(self) -> None:
        """Stop accepting samples. Idempotent."""
        self._started = False

    def push(self, wrench_n: npt.ArrayLike, t_s: float, status: int = 0) -> None:
        """The wrench the sensor sees now (N, N·m, sensor frame), at simulation time ``t_s``.

        A nonzero ``status`` is counted and latches a fault, as on the real sensor; so does a
        non-finite wrench, which is not published.

        Raises
        ------
        ValueError
            ``wrench_n`` is not six numbers (a bug in the caller, not a sensor condition).
        """
        if (
            isinstance(wrench_n, list)
            and len(wrench_n) == 6
            and all(type(v) is float for v in wrench_n)
        ):
            raw: list[float] = list(wrench_n)  # six floats, what the simulated cell pushes
        else:
            a = np.array(wrench_n, dtype=np.float64).reshape(-1)
            if a.shape != (6,):
                raise ValueError(f"wrench_n must be 6 numbers, got shape {np.shape(wrench_n)}")
            raw = a.tolist()
        if not self._started:
            return
        if not all(map(math.isfinite, raw)):
            self._fault("non-finite wrench")
            return
        self._raw = raw
        self._sequence = (self._sequence + 1) % _SEQ_MOD
        self._health.samples += 1
        if status != 0:
            self._health.status_errors += 1
            self._fault(f"status error 0x{status:08x}")
        self._latest = ForceSample(
            wrench_n=np.array([v - o for v, o in zip(raw, self._offset, strict=True)]),
            sequence=self._sequence,
            t_s=float(t_s),
            status=status,
        )

    def latest(self) -> ForceSample | None:
        return self._latest

    def bias(self) -> None:
        """Zero at the last pushed wrench (no-op before the first).

        Raises
        ------
        DriverError
            Not connected.
        """
        if not self._connected:
            raise DriverError("simulated sensor: not connected")
        if self._raw is not None:
            self._offset = list(self._raw)

    def health(self) -> SensorHealth:
        h = self._health
        return SensorHealth(
            samples=h.samples,
            gaps=h.gaps,
            duplicates=h.duplicates,
            out_of_order=h.out_of_order,
            status_errors=h.status_errors,
            faults=list(h.faults),
        )

    @property
    def faulted(self) -> bool:
        return bool(self._health.faults)

    @property
    def fault_reason(self) -> str | None:
        faults = self._health.faults
        return faults[0] if faults else None

    def clear_faults(self) -> None:
        """Forget the latched faults: a fault drill's end makes the simulated sensor healthy
        again (a real sensor's latch is cleared by its own reset)."""
        self._health.faults.clear()

    def _fault(self, reason: str) -> None:
        if reason not in self._health.faults:
            self._health.faults.append(reason)
