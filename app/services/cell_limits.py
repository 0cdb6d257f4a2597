"""The engineer's cell limits: one row (id 1) every recipe is checked against.

The limits cap what a recipe may ask for (force, speeds, tool speed, air pressure, passes,
retract distance) and describe the cell for the stability check (control rate, servo delay
and lag, the range of ``K_e`` around a recipe's nominal to cover). The row is created with the
model's defaults when the service starts (:func:`fit_to_caps`, lowered to the served cell
file's caps) or the first time anything reads it: that is not a user's change, so it is not
audited. A change (:func:`update_limits`) replaces every value, needs the version it is based
on and is audited with the values before and after.

The engineer narrows the cell file, never widens it: a limit that has a counterpart in the
served cell file's ``[limits]`` (:class:`CellCaps`) may not exceed it. A recipe force above
the file's force cap would fault every job in its ramp; a speed above the file's command-speed
cap would fault every job as a jump.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session
from sqlalchemy.orm.exc import StaleDataError

from app.config.cell import LIMIT_KEYS, CellSpec
from app.db import WRITE_OPTION, session_scope
from app.models import CellLimits, User, utcnow
from app.services.common import (
    InvalidInputError,
    Loc,
    VersionConflictError,
    audit,
    require,
)
from core.stability import MAX_DELAY_SAMPLES

READ_ROLES = ("operator", "engineer", "admin", "mes")
WRITE_ROLES = ("engineer", "admin")
OBJECT_TYPE = "cell_limits"
LIMITS_ID = 1

#: The planner samples at most this fast (app.api.path_schemas caps rate_hz the same way).
MAX_CONTROL_RATE_HZ = 10_000.0
#: More passes than this is a typing slip; PostgreSQL's INTEGER also ends at 2³¹ - 1.
MAX_PASSES_CAP = 10_000


@dataclass(frozen=True)
class LimitsData:
    """Every editable value of :class:`~app.models.CellLimits` (mm, s, N, bar, rpm, Hz)."""

    max_force_n: float
    max_speed_mm_per_s: float
    max_approach_speed_mm_per_s: float
    max_tool_speed_rpm: float
    max_air_pressure_bar: float
    max_passes: int
    max_retract_mm: float
    control_rate_hz: float
    servo_delay_s: float
    servo_lag_s: float
    ke_min_factor: float
    ke_max_factor: float


LIMIT_FIELDS = tuple(f.name for f in fields(LimitsData))
# An ideal robot (no transport delay, no lag) is a legitimate cell model: zero is allowed.
_NON_NEGATIVE = ("servo_delay_s", "servo_lag_s")


@dataclass(frozen=True)
class Cap:
    """One cap of the cell file, in the limit's unit (N, mm/s), and where it comes from."""

    value: float
    unit: str
    key: str


@dataclass(frozen=True)
class CellCaps:
    """The served cell file's caps, by the name of the engineer's limit each one bounds."""

    caps: dict[str, Cap]
    source: str

    @classmethod
    def of(cls, cell: CellSpec) -> CellCaps:
        keys = {name: key for key, name in LIMIT_KEYS.items()}
        lim = cell.limits
        command_mm_per_s = lim.max_command_speed_m_per_s * 1000.0
        command_key = keys["max_command_speed_m_per_s"]
        return cls(
            caps={
                "max_force_n": Cap(lim.force_cap_n, "N", keys["force_cap_n"]),
                "max_speed_mm_per_s": Cap(command_mm_per_s, "mm/s", command_key),
                "max_approach_speed_mm_per_s": Cap(command_mm_per_s, "mm/s", command_key),
            },
            source=cell.source,
        )


def cap_errors(data: LimitsData, caps: CellCaps) -> list[tuple[Loc, str]]:
    """The limits of ``data`` above the cell file's caps: ``[(loc, message)]``."""
    errors: list[tuple[Loc, str]] = []
    for name, cap in caps.caps.items():
        value = getattr(data, name)
        if value > cap.value:
            errors.append(
                (
                    (name,),
                    f"{name}: {value:g} {cap.unit} is above the cell file's cap of "
                    f"{cap.value:g} {cap.unit} ([limits] {cap.key} in {caps.source})",
                )
            )
    return errors


def state(limits: CellLimits) -> dict[str, Any]:
    return {**{name: getattr(limits, name) for name in LIMIT_FIELDS}, "version": limits.version}


def check(data: LimitsData) -> list[tuple[Loc, str]]:
    """Why ``data`` are not usable limits, ``[(loc, message)]``; empty when they are."""
    errors: list[tuple[Loc, str]] = []
    for name in LIMIT_FIELDS:
        value = getattr(data, name)
        if name == "max_passes":
            if isinstance(value, bool) or not isinstance(value, int):
                errors.append(((name,), f"{name}: must be an integer (got {value!r})"))
            elif not 1 <= value <= MAX_PASSES_CAP:
                errors.append(((name,), f"{name}: must be 1 to {MAX_PASSES_CAP} (got {value})"))
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            errors.append(((name,), f"{name}: must be a number (got {value!r})"))
        elif not math.isfinite(value):
            errors.append(((name,), f"{name}: must be finite (got {value})"))
        elif name in _NON_NEGATIVE and value < 0:
            errors.append(((name,), f"{name}: must be zero or positive (got {value:g})"))
        elif name not in _NON_NEGATIVE and value <= 0:
            errors.append(((name,), f"{name}: must be positive (got {value:g})"))
    bad = {loc[0] for loc, _ in errors}
    if "ke_min_factor" not in bad and data.ke_min_factor > 1:
        errors.append(
            (
                ("ke_min_factor",),
                f"ke_min_factor: must be at most 1, the nominal K_e (got {data.ke_min_factor:g})",
            )
        )
    if "ke_max_factor" not in bad and data.ke_max_factor < 1:
        errors.append(
            (
                ("ke_max_factor",),
                f"ke_max_factor: must be at least 1, the nominal K_e (got {data.ke_max_factor:g})",
            )
        )
    if "control_rate_hz" not in bad and data.control_rate_hz > MAX_CONTROL_RATE_HZ:
        errors.append(
            (
                ("control_rate_hz",),
                f"control_rate_hz: at most {MAX_CONTROL_RATE_HZ:g} Hz "
                f"(got {data.control_rate_hz:g})",
            )
        )
    bad = {loc[0] for loc, _ in errors}
    if not bad & {"servo_delay_s", "control_rate_hz"}:
        # The stability check builds a state per delay sample; past this it refuses.
        samples = data.servo_delay_s * data.control_rate_hz
        if samples > MAX_DELAY_SAMPLES:
            errors.append(
                (
                    ("servo_delay_s",),
                    f"servo_delay_s: {data.servo_delay_s:g} s is {samples:.0f} samples at "
                    f"{data.control_rate_hz:g} Hz, more than the {MAX_DELAY_SAMPLES} the "
                    "stability check supports (seconds, not milliseconds?)",
                )
            )
    return errors


def _default_values() -> dict[str, Any]:
    values: dict[str, Any] = {}
    for column in CellLimits.__table__.columns:
        default = column.default
        if default is not None and getattr(default, "is_scalar", False):
            values[column.name] = getattr(default, "arg")  # noqa: B009
    values.update(id=LIMITS_ID, updated_at=utcnow(), version=1)
    return values


def current(session: Session) -> CellLimits:
    """The limits row, created with the model's defaults if there is none yet (no role check,
    no audit: for the services that check against the limits)."""
    limits = session.get(CellLimits, LIMITS_ID)
    if limits is not None:
        return limits
    # Two first readers at once must not both insert: whoever comes second does nothing.
    dialect = session.get_bind().dialect.name
    insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
    session.execute(
        insert(CellLimits).values(**_default_values()).on_conflict_do_nothing(index_elements=["id"])
    )
    limits = session.get(CellLimits, LIMITS_ID)
    assert limits is not None
    return limits


def fit_to_caps(engine: Engine, caps: CellCaps) -> dict[str, tuple[float, float]]:
    """Lower every stored limit above the served cell file's cap to the cap; what changed.

    Run when the service starts, before any recipe is checked: a row made under an earlier
    cell file with larger caps, or the model's defaults, can be above this file's caps, and a
    limit above a cap lets recipes validate that fault every job. A missing row is made here
    (the defaults, fitted; not audited, as :func:`current`); lowering a stored row is the
    service's change, audited with no actor and the reason. Never a widening.
    """
    lowered: dict[str, tuple[float, float]] = {}
    with session_scope(engine.execution_options(**{WRITE_OPTION: True})) as session:
        existed = session.get(CellLimits, LIMITS_ID) is not None
        limits = current(session)
        before = state(limits)
        for name, cap in caps.caps.items():
            value = float(getattr(limits, name))
            if value > cap.value:
                setattr(limits, name, cap.value)
                lowered[name] = (value, cap.value)
        if lowered and existed:
            limits.updated_at = utcnow()
            session.flush()
            after = {**state(limits), "reason": f"lowered to the caps of {caps.source}"}
            audit(session, None, "limits.fit_to_cell", OBJECT_TYPE, LIMITS_ID, before, after)
    return lowered


def get_limits(session: Session, actor: User) -> CellLimits:
    require(actor, READ_ROLES)
    return current(session)


def update_limits(
    session: Session,
    actor: User,
    data: LimitsData,
    *,
    expected_version: int,
    caps: CellCaps | None,
) -> CellLimits:
    """Replace every value; ``expected_version`` is the version the change is based on, and
    ``caps`` the served cell file's (None only where no cell is served)."""
    require(actor, WRITE_ROLES)
    errors = check(data)
    if not errors and caps is not None:
        errors = cap_errors(data, caps)
    if errors:
        raise InvalidInputError(errors)
    limits = current(session)
    if expected_version != limits.version:
        raise VersionConflictError(
            f"the cell limits are at version {limits.version}, not {expected_version}: "
            "reload and retry"
        )
    before = state(limits)
    for name, value in asdict(data).items():
        setattr(limits, name, float(value) if name != "max_passes" else int(value))
    limits.updated_at = utcnow()
    try:
        session.flush()
    except StaleDataError:
        raise VersionConflictError(
            "the cell limits were changed by someone else meanwhile: reload and retry"
        ) from None
    audit(session, actor, "limits.update", OBJECT_TYPE, LIMITS_ID, before, state(limits))
    return limits


def data_of(limits: CellLimits) -> LimitsData:
    return LimitsData(**{name: getattr(limits, name) for name in LIMIT_FIELDS})
