"""Bodies of the fault-drill router: a drill in the API's units (mm for the surface shift, N,
Hz, s) and the simulated cell's drills as it reports them."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from app.worker.commands import SimFaultsReported
from drivers.base import FaultName
from drivers.sim.faults import FAULTS, MAX_AFTER_S

#: Far beyond every fault's own range (checked with a message naming the fault's bound): this
#: bound only keeps the arithmetic finite.
MAX_VALUE = 1e6


class SimFaultBody(BaseModel):
    """A fault drill: ``fault`` now, or ``after_s`` seconds from now on the cell's clock."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"fault": "surface_shift", "value": 3.0},
                {"fault": "sensor_silent", "after_s": 2.0},
                {"fault": "force_spike", "value": 80.0},
            ]
        },
    )

    fault: FaultName = Field(
        description="; ".join(
            f"{name}: {spec.meaning}" + (f" (value in {spec.shown_unit})" if spec.unit else "")
            for name, spec in FAULTS.items()
        )
    )
    #: In the fault's unit: Hz (sensor_rate), N (force_spike), mm (surface_shift); none else.
    value: Annotated[float, Field(allow_inf_nan=False, ge=-MAX_VALUE, le=MAX_VALUE)] | None = None
    after_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=MAX_AFTER_S)] | None = None


class SimFaultPublic(BaseModel):
    fault: str
    #: In :attr:`unit` (None for a fault without a value).
    value: float | None
    unit: str | None
    #: The delay from the injection, s.
    after_s: float
    #: The fault has taken effect.
    active: bool
    #: What it does, for an operator.
    meaning: str


class SimFaultsPublic(BaseModel):
    """The simulated cell's armed drills and the true contact force of its spring surface."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "faults": [
                        {
                            "fault": "surface_shift",
                            "value": 3.0,
                            "unit": "mm",
                            "after_s": 0.0,
                            "active": True,
                            "meaning": FAULTS["surface_shift"].meaning,
                        }
                    ],
                    "force_true_n": 0.0,
                }
            ]
        }
    )

    faults: list[SimFaultPublic]
    #: The spring's true force along the tool axis last cycle, N: ~0 once the tool backed off.
    force_true_n: float | None

    @classmethod
    def of(cls, report: SimFaultsReported) -> SimFaultsPublic:
        faults = []
        for d in report.faults:
            spec = FAULTS[d.fault]
            value = None if d.value is None else d.value * spec.api_per_si
            faults.append(
                SimFaultPublic(
                    fault=d.fault,
                    value=value,
                    unit=spec.shown_unit,
                    after_s=d.after_s,
                    active=d.active,
                    meaning=spec.meaning,
                )
            )
        force = report.force_true_n
        return cls(faults=faults, force_true_n=force if math.isfinite(force) else None)
