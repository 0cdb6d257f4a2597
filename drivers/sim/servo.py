"""Position servo of a simulated robot: a transport delay, then a first-order lag.

The model is ``G(s) = e^{-sτ} / (1 + sT)`` with the command held between ticks (zero-order
hold) and sampled exactly at the sample time ``Ts``:

- the delay is ``d = round(τ / Ts)`` whole samples (halves round up), kept in a ring buffer;
- the lag is the exact discretisation ``x_k = α·x_{k-1} + (1 - α)·u_{k-1-d}``,
  ``α = exp(-Ts / T)``.

Tick ``k`` is the ``k``-th call of ``step`` after ``reset`` (from 0): ``step(u_k)`` returns the
actual position ``x_k`` at that tick. Before ``reset(x0)`` the servo is taken to have rested at
``x0`` forever. A step of the command at tick 0 is therefore invisible up to and including tick
``d``, and ``x_{d+n} = 1 - α^n`` of the step after that: ``1 - e^{-1}`` (63 %) once ``n·Ts``
reaches ``T``, exactly the continuous response ``1 - e^{-(t - τ)/T}``. With ``T = 0`` the lag
disappears and ``x_k = u_{k-d}``; ``ideal=True`` gives ``x_k = u_k`` (the paper's assumption
that the actual pose is the commanded one, ``B_a = B_t``).

Default numbers
---------------
They stand for a Universal Robots arm under ``servoj``. A user's report on UR's client-library
tracker (UniversalRobots/Universal_Robots_Client_Library, issue #86): on a UR10e driven over
RTDE every 2 ms with ``servoj(q, 0, 0, 0.002, 0.03, 1200)`` (lookahead 0.03 s), the
cross-correlation of commanded and actual joint angles peaked at about 17 cycles, 34 ms; with
``servoj`` replaced by a bare ``sync()`` the round trip was 2–3 cycles.

For the smooth commands of a trajectory such a cross-correlation peaks near the total
low-frequency delay, :attr:`ServoModel.effective_delay_s` (``d·Ts`` plus about ``T + Ts/2`` of
lag). The defaults split the measured 34 ms into a 24 ms transport delay and a 10 ms
first-order lag (35 ms in all at 500 Hz); the split is an assumption, the total is measured.
The controller tests use 34 ms + 10 ms, the harder case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.profile import positive_number_error
from core.validation import Issue, as_issue

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "MAX_DELAY_SAMPLES",
    "UR_SERVO_DELAY_S",
    "UR_SERVO_LAG_S",
    "ServoConfig",
    "ServoModel",
    "ServoModel3D",
    "ServoModelN",
]

#: Command to actual position under ``servoj`` on a UR10e (lookahead 0.03 s), s.
UR_SERVO_DELAY_S = 0.024
#: Assumed time constant of the servo's tracking behind the delay, s.
UR_SERVO_LAG_S = 0.010

#: More delay samples than this is a unit slip (ms for s), not a robot.
MAX_DELAY_SAMPLES = 1_000_000


def _non_negative_error(name: str, value: object) -> Issue | None:
    """Why ``value`` is not a finite number ≥ 0 (on field ``name``), or None if it is."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        return Issue(name, f"must be a number (got {value!r})", value)
    if not math.isfinite(value):
        return Issue(name, f"must be finite (got {value})", value)
    if value < 0.0:
        return Issue(name, f"must be zero or positive (got {value:g})", value)
    return None


@dataclass(frozen=True)
class ServoConfig:
    """Parameters of the servo model.

    Attributes
    ----------
    sample_time_s : float
        Control period ``Ts``, s (0.002 for a UR e-series at 500 Hz).
    delay_s : float
        Transport delay ``τ``, s, ≥ 0; rounded to whole samples.
    lag_s : float
        Time constant ``T`` of the first-order lag, s, ≥ 0 (0: no lag).
    ideal : bool
        Actual = commanded, ignoring ``delay_s`` and ``lag_s``.
    """

    sample_time_s: float
    delay_s: float = UR_SERVO_DELAY_S
    lag_s: float = UR_SERVO_LAG_S
    ideal: bool = False

    def validate(self) -> list[Issue]:
        """One issue per bad field; empty when valid."""
        positive = positive_number_error("sample_time_s", self.sample_time_s)
        messages = [
            m
            for m in (
                None if positive is None else as_issue(positive),
                _non_negative_error("delay_s", self.delay_s),
                _non_negative_error("lag_s", self.lag_s),
            )
            if m is not None
        ]
        # Typed bool, but a config read from a file can carry anything.
        ideal: object = self.ideal
        if not isinstance(ideal, bool):
            messages.append(Issue("ideal", f"must be True or False (got {ideal!r})", ideal))
        if not messages and self.delay_s / self.sample_time_s > MAX_DELAY_SAMPLES:
            messages.append(
                Issue(
                    "delay_s",
                    f"{self.delay_s:g} s is more than {MAX_DELAY_SAMPLES} samples of "
                    f"{self.sample_time_s:g} s (seconds, not milliseconds?)",
                    self.delay_s,
                )
            )
        return messages

    @property
    def delay_samples(self) -> int:
        """``d``: the delay in whole samples (0 when ideal)."""
        if self.ideal:
            return 0
        return math.floor(self.delay_s / self.sample_time_s + 0.5)

    @property
    def alpha(self) -> float:
        """``α = exp(-Ts / T)``, the lag's decay per sample (0 without lag or when ideal)."""
        if self.ideal or self.lag_s == 0.0:
            return 0.0
        return math.exp(-self.sample_time_s / self.lag_s)

    @property
    def effective_delay_s(self) -> float:
        """Delay of a slow command through the model, s: its low-frequency group delay.

        ``d·Ts + Ts / (1 - α)`` with a lag (``Ts / (1 - α) ≈ T + Ts/2``), ``d·Ts`` without.
        """
        if self.ideal:
            return 0.0
        pure = self.delay_samples * self.sample_time_s
        if self.lag_s == 0.0:
            return pure
        return pure + self.sample_time_s / (1.0 - self.alpha)

    @property
    def buffer_length(self) -> int:
        """Commands held back: ``d``, plus the one sample the held input needs to reach the
        lag's output (``x_k`` depends on ``u_{k-1-d}``)."""
        if self.ideal:
            return 0
        return self.delay_samples + (1 if self.lag_s > 0.0 else 0)


def _checked(config: ServoConfig) -> ServoConfig:
    messages = config.validate()
    if messages:
        raise ValueError("; ".join(messages))
    return config


class _Servo:
    """What both servo models share: the checked configuration and the delay-line indices."""

    __slots__ = ("_alpha", "_config", "_gain", "_index", "_length")

    def __init__(
        self,
        sample_time_s: float,
        delay_s: float = UR_SERVO_DELAY_S,
        lag_s: float = UR_SERVO_LAG_S,
        ideal: bool = False,
    ) -> None:
        self._config = _checked(ServoConfig(sample_time_s, delay_s, lag_s, ideal))
        self._length = self._config.buffer_length
        self._alpha = self._config.alpha
        self._gain = 1.0 - self._alpha
        self._index = 0
        self._init_state()

    def _init_state(self) -> None:
        """The delay line and the actual position, in the subclass's representation."""
        raise NotImplementedError

    @property
    def config(self) -> ServoConfig:
        return self._config

    @property
    def delay_samples(self) -> int:
        return self._config.delay_samples

    @property
    def alpha(self) -> float:
        return self._alpha

    @property
    def effective_delay_s(self) -> float:
        return self._config.effective_delay_s


class ServoModel(_Servo):
    """The servo along one coordinate (for example the depth along the tool axis), on floats.

    Parameters
    ----------
    sample_time_s, delay_s, lag_s, ideal
        See :class:`ServoConfig`.

    Raises
    ------
    ValueError
        With the :meth:`ServoConfig.validate` messages joined by ``"; "``.
    """

    __slots__ = ("_buffer", "_x")

    def _init_state(self) -> None:
        # A Python list: one tick then touches no numpy scalar.
        self._buffer = [0.0] * self._length
        self._x = 0.0

    @classmethod
    def from_config(cls, config: ServoConfig) -> ServoModel:
        return cls(config.sample_time_s, config.delay_s, config.lag_s, config.ideal)

    @property
    def x_actual(self) -> float:
        """The last actual position (``x0`` right after :meth:`reset`)."""
        return self._x

    def reset(self, x0: float = 0.0) -> None:
        """Rest at ``x0``: every held-back command and the output are ``x0``."""
        x = float(x0)
        for i in range(self._length):
            self._buffer[i] = x
        self._index = 0
        self._x = x

    def step(self, x_cmd: float) -> float:
        """Send the command of this tick; returns the actual position at this tick."""
        u = float(x_cmd)
        n = self._length
        if n == 0:
            self._x = u
            return u
        i = self._index
        buffer = self._buffer
        old = buffer[i]
        buffer[i] = u
        self._index = i + 1 if i + 1 < n else 0
        x = self._alpha * self._x + self._gain * old
        self._x = x
        return x


class ServoModel3D(_Servo):
    """The same servo on positions, shape (3,), each coordinate independently.

    Parameters and behaviour as :class:`ServoModel`; ``reset`` and ``step`` take and return
    arrays of shape (3,) (``step`` returns a new array each tick).
    """

    __slots__ = ("_buffer", "_x")

    def _init_state(self) -> None:
        self._buffer: FloatArray = np.zeros((self._length, 3))
        self._x: FloatArray = np.zeros(3)

    @property
    def x_actual(self) -> FloatArray:
        """A copy of the last actual position, shape (3,)."""
        return self._x.copy()

    @staticmethod
    def _check(x: npt.ArrayLike, name: str) -> FloatArray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"{name} must have shape (3,), got {a.shape}")
        return a

    def reset(self, x0: npt.ArrayLike = (0.0, 0.0, 0.0)) -> None:
        """Rest at ``x0``, shape (3,)."""
        x = self._check(x0, "x0")
        self._buffer[:] = x
        self._index = 0
        self._x = x.copy()

    def step(self, x_cmd: npt.ArrayLike) -> FloatArray:
        """Send the command of this tick, shape (3,); returns the actual position, shape (3,)."""
        u = self._check(x_cmd, "x_cmd")
        n = self._length
        if n == 0:
            self._x = u.copy()
            return u.copy()
        i = self._index
        old = self._buffer[i].copy()
        self._buffer[i] = u
        self._index = i + 1 if i + 1 < n else 0
        x: FloatArray = self._alpha * self._x + self._gain * old
        self._x = x
        return x.copy()


class ServoModelN(_Servo):
    """The same servo on ``n`` coordinates at once, as plain floats.

    For a simulation tick: one call moves a whole pose, and no numpy array is made (numpy's
    per-call overhead on a 3-vector is most of :class:`ServoModel3D`'s cost). Each coordinate
    follows exactly the arithmetic of :class:`ServoModel`.

    Parameters
    ----------
    n : int
        Number of coordinates (≥ 1).
    sample_time_s, delay_s, lag_s, ideal
        See :class:`ServoConfig`.
    """

    __slots__ = ("_buffer", "_n", "_x")

    def __init__(
        self,
        n: int,
        sample_time_s: float,
        delay_s: float = UR_SERVO_DELAY_S,
        lag_s: float = UR_SERVO_LAG_S,
        ideal: bool = False,
    ) -> None:
        if n < 1:
            raise ValueError(f"n: must be at least 1 (got {n})")
        self._n = n
        super().__init__(sample_time_s, delay_s, lag_s, ideal)

    def _init_state(self) -> None:
        self._buffer: list[tuple[float, ...]] = [(0.0,) * self._n] * self._length
        self._x: tuple[float, ...] = (0.0,) * self._n

    @property
    def x_actual(self) -> tuple[float, ...]:
        return self._x

    def reset(self, x0: tuple[float, ...]) -> None:
        """Rest at ``x0`` (``n`` floats)."""
        x = tuple(float(v) for v in x0)
        if len(x) != self._n:
            raise ValueError(f"x0 must have {self._n} values, got {len(x)}")
        self._buffer = [x] * self._length
        self._index = 0
        self._x = x

    def step(self, x_cmd: tuple[float, ...]) -> tuple[float, ...]:
        """Send this tick's command (``n`` floats, not checked); returns the actual position."""
        n = self._length
        if n == 0:
            self._x = x_cmd
            return x_cmd
        i = self._index
        old = self._buffer[i]
        self._buffer[i] = x_cmd
        self._index = i + 1 if i + 1 < n else 0
        a, g = self._alpha, self._gain
        x = tuple([a * xi + g * oi for xi, oi in zip(self._x, old, strict=True)])
        self._x = x
        return x
