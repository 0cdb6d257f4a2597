"""The simulated cell's fault drills: what each fault takes and the bounds of its value.

The meaning of each fault is :class:`drivers.base.FaultInjectable`'s; :data:`FAULTS` adds the
value's SI unit and range, which :meth:`drivers.sim.devices.SimCell.inject` checks and the
service shows in its own units (:func:`value_error` with a scale). Every value has a bound,
and so does the delay: a drill is armed for at most :data:`MAX_AFTER_S`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import get_args

from core.validation import Issue
from drivers.base import FaultName

__all__ = [
    "FAULTS",
    "FAULT_NAMES",
    "FORCE_SPIKE_S",
    "MAX_AFTER_S",
    "FaultSpec",
    "after_error",
    "check_fault",
    "value_error",
]

FAULT_NAMES: tuple[str, ...] = get_args(FaultName)
#: How long a force spike lasts, s: a knock, over in a few control cycles.
FORCE_SPIKE_S = 0.05
#: The longest delay a drill may be armed for, s.
MAX_AFTER_S = 600.0


@dataclass(frozen=True)
class FaultSpec:
    """What one fault's ``value`` is.

    Attributes
    ----------
    meaning : str
        One line for an operator.
    unit : str or None
        The value's SI unit; None: the fault takes no value.
    lo, hi : float
        The value's range, ``lo < value ≤ hi`` (``|value|`` when ``signed``).
    signed : bool
        Negative values mean the opposite direction (a surface moving away).
    api_unit : str or None
        The unit the service and its command line speak for it (mm for a length), if not
        the SI one; ``api_per_si`` of it make one SI unit.
    """

    meaning: str
    unit: str | None = None
    lo: float = 0.0
    hi: float = 0.0
    signed: bool = False
    api_unit: str | None = None
    api_per_si: float = 1.0

    @property
    def shown_unit(self) -> str | None:
        """The value's unit in the service: :attr:`api_unit`, else the SI :attr:`unit`."""
        return self.api_unit or self.unit


FAULTS: dict[str, FaultSpec] = {
    "sensor_frozen": FaultSpec("the force reading repeats exactly, with fresh timestamps"),
    "sensor_silent": FaultSpec("the force sensor sends no new samples"),
    "sensor_nan": FaultSpec("the force sensor sends non-finite readings"),
    "sensor_rate": FaultSpec("the force sensor slows to this rate", "Hz", 0.0, 10_000.0),
    "force_spike": FaultSpec(
        f"this force pushes the tool towards the flange for {FORCE_SPIKE_S:g} s",
        "N",
        0.0,
        1_000.0,
    ),
    "surface_shift": FaultSpec(
        "the surface moves this far towards the tool (negative: away)",
        "m",
        0.0,
        0.05,
        signed=True,
        api_unit="mm",
        api_per_si=1000.0,
    ),
    "protective_stop": FaultSpec("the arm goes into a protective stop"),
    "link_lost": FaultSpec("the robot's link drops"),
}


def value_error(
    fault: str, value: float | None, scale: float = 1.0, unit: str = ""
) -> Issue | None:
    """What is wrong with ``value`` for ``fault``, an issue on ``value``; None if fine.

    ``value`` is in the SI unit times ``scale`` (the service's mm: ``scale=1000``, ``unit="mm"``);
    ``unit`` names that unit in the message (default: the SI one).
    """
    spec = FAULTS[fault]
    if spec.unit is None:
        return None if value is None else Issue("value", f"{fault} takes no value", value)
    shown = unit or spec.unit
    if value is None:
        return Issue("value", f"{fault} needs a value in {shown} ({spec.meaning})")
    if not math.isfinite(value):
        return Issue("value", f"must be a finite number of {shown} (got {value})", value)
    lo, hi = spec.lo * scale, spec.hi * scale
    size = abs(value) if spec.signed else value
    if not lo < size <= hi:
        bound = f"0 < |value| ≤ {hi:g}" if spec.signed else f"{lo:g} < value ≤ {hi:g}"
        reason = f"{value:g} {shown} is out of range for {fault}: {bound} {shown}"
        return Issue("value", reason, value)
    return None


def after_error(after_s: float | None) -> Issue | None:
    """What is wrong with a drill's delay, an issue on ``after_s``; None if fine."""
    if after_s is None:
        return None
    if not (math.isfinite(after_s) and 0.0 <= after_s <= MAX_AFTER_S):
        return Issue("after_s", f"must be 0 to {MAX_AFTER_S:g} s (got {after_s})", after_s)
    return None


def check_fault(fault: str, value: float | None, after_s: float | None) -> None:
    """ValueError ``"field: reason"`` for a drill the simulated cell cannot run (SI values)."""
    if fault not in FAULTS:
        raise ValueError(f"fault: {fault!r} is not one of {', '.join(FAULT_NAMES)}")
    errors = [e for e in (value_error(fault, value), after_error(after_s)) if e is not None]
    if errors:
        raise ValueError("; ".join(errors))
