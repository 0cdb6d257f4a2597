"""Process recipes and their versions: the operations the API and the jobs service share.

A recipe is a name and a description with numbered versions (1, 2, …). A version holds the
process parameters (mm, s, N, bar, rpm; controller gains in core's SI names). A version that a
job has used is locked (:func:`lock_version`) and immutable: a change is a new version.

Checks come in two kinds:

- **hard** (:func:`hard_errors`): a version that fails them is not stored (422 naming the
  field): finite numbers, positive where physical, exactly one of speed and duration, a known
  controller whose gains construct it, and nothing past the current cell limits;
- **soft** (:func:`validate_data`, :func:`validate_version`): a report, not a refusal —
  feasibility (the ramps against the duration, the contact threshold against the force, the
  approach speed against the guarded-contact limit, and with a path the plan itself) and the
  stability of the force loop behind the cell's servo (:func:`stability`).

:func:`runnable` is both kinds at once, path-free: what the jobs service asks before a job
may use a version; it hands the start of a job the recipe it checked. Every change writes
an audit row in the same session.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app import labels
from app.models import CellLimits, Recipe, RecipeVersion, TaughtPath, User, utcnow
from app.services import cell_limits, paths, recipe_fields
from app.services.common import (
    ConflictError,
    InvalidInputError,
    Loc,
    NotFoundError,
    PreconditionRequiredError,
    VersionConflictError,
    audit,
    page,
    require,
)
from app.services.recipe_ranges import RANGES, range_error
from core import control
from core.control import (
    CONTROLLERS,
    DEFAULT_GAINS,
    GAIN_NAMES,
    Abbifc,
    AdaptiveVariableImpedance,
    ConstantImpedance,
    ForceController,
    PolishcellController,
)
from core.job import JobRecipe
from core.poses import MM_PER_M
from core.stability import (
    LOW_DAMPING_RATIO,
    StabilityInput,
    check_stability,
    polishcell_k_hats,
    scan_polishcell,
)
from core.validation import issue_fields

READ_ROLES = ("operator", "engineer", "admin", "mes")
WRITE_ROLES = ("engineer", "admin")
RECIPE_OBJECT = "recipe"
VERSION_OBJECT = "recipe_version"
MAX_NAME_CHARS = 255
MAX_TEXT_CHARS = 10_000
MAX_CONTROLLER_CHARS = 64
#: PostgreSQL's INTEGER: an id or number past it cannot exist (and would not bind).
INT32_MAX = 2**31 - 1
#: core.job.JobRecipe.validate refuses a guarded contact move faster than this.
GUARDED_CONTACT_MAX_MM_PER_S = 10.0
#: Gains of these controllers that the recipe's own ``ke_nominal_n_per_m`` sets.
_KE_FROM_RECIPE = "ke_nominal_n_per_m"


class RecipeNotFoundError(NotFoundError):
    pass


class LockedVersionError(ConflictError):
    """409: the version was used by a job."""


@dataclass(frozen=True)
class VersionData:
    """The parameters of one recipe version, as the API speaks them (mm, s, N, bar, rpm).

    Exactly one of ``v_max_mm_per_s`` (cruise speed) and ``duration_s`` (time for the whole
    path) is set. ``controller_gains`` are keyword arguments of ``CONTROLLERS[controller]``
    in core's SI names; missing ones take the controller's defaults.
    """

    force_n: float
    t_acc_s: float
    t_dec_s: float
    abrasive_grit: int
    air_pressure_bar: float
    tool_speed_rpm: float
    controller: str
    ke_nominal_n_per_m: float
    approach_speed_mm_per_s: float
    contact_threshold_n: float
    force_ramp_s: float
    retract_mm: float
    v_max_mm_per_s: float | None = None
    duration_s: float | None = None
    controller_gains: Mapping[str, float] = field(default_factory=dict)
    passes: int = 1
    notes: str = ""


#: The fields of a version, in the table's order (app.services.recipe_fields).
VERSION_FIELDS = recipe_fields.NAMES
#: The numbers of a version; each has a physical range (app.services.recipe_ranges.RANGES).
_NUMBERS = tuple(f.name for f in recipe_fields.FIELDS if f.kind == "number")
_INTEGERS = tuple(f.name for f in recipe_fields.FIELDS if f.kind == "integer")
_NULLABLE = frozenset(f.name for f in recipe_fields.FIELDS if f.nullable)


def _unit(name: str) -> str:
    """`` N`` for a field in newtons, ``""`` for a count: a limit's message says its unit."""
    words = labels.FIELDS[name]
    return f" {words.unit}" if words.unit else ""


#: Recipe field → the cell limit it may not exceed.
_LIMITED = {f.name: f.limit for f in recipe_fields.FIELDS if f.limit is not None}


# --- report types -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Finding:
    """An error of a report: where (a field path) and why (``"field: reason"``)."""

    loc: Loc
    message: str


@dataclass(frozen=True)
class Notice:
    """A warning of a report: worth knowing, not a reason to refuse the version."""

    loc: Loc | None
    code: str
    message: str


@dataclass(frozen=True)
class StabilityResult:
    """The stability check of one version behind the cell's servo.

    ``ke_limit_n_per_m`` is the largest ``K_e`` up to which the loop stays stable (``inf``
    when none was found up to 1000 × the range's top, 0 when unstable at its bottom);
    ``ke_margin = ke_limit / ke_max``. ``worst_case`` names the controller state (frozen
    stiffness or damping) that gave the lowest limit.
    """

    model: str
    stable: bool
    ke_min_n_per_m: float
    ke_max_n_per_m: float
    ke_limit_n_per_m: float
    ke_margin: float
    damping_ratio: float
    spectral_radius: float
    worst_case: str
    messages: tuple[str, ...]


@dataclass(frozen=True)
class PlanResult:
    points: int
    length_mm: float
    duration_s: float
    samples: int
    peak_speed_mm_per_s: float
    warnings: tuple[Notice, ...]


@dataclass
class Report:
    """``job_recipe``: the version as the job will run it, once its own check
    (:meth:`core.job.JobRecipe.validate`) has passed; None before or if it refused."""

    errors: list[Finding] = field(default_factory=list)
    warnings: list[Notice] = field(default_factory=list)
    stability: StabilityResult | None = None
    plan: PlanResult | None = None
    job_recipe: JobRecipe | None = None

    @property
    def ok(self) -> bool:
        return not self.errors


# --- conversion -------------------------------------------------------------------------------


def data_of(version: RecipeVersion) -> VersionData:
    values = {name: getattr(version, name) for name in VERSION_FIELDS}
    values["controller_gains"] = dict(version.controller_gains or {})
    return VersionData(**values)


def _version_state(version: RecipeVersion) -> dict[str, Any]:
    return {
        "recipe_id": version.recipe_id,
        "version": version.version,
        **{name: getattr(version, name) for name in VERSION_FIELDS},
        "controller_gains": dict(version.controller_gains or {}),
        "locked": version.locked,
    }


#: What :func:`version_etag` looks like: 16 hex digits.
ETAG_PATTERN = re.compile("[0-9a-f]{16}")


def version_etag(version: RecipeVersion) -> str:
    """The version's ETag: a digest of everything a client reads of it.

    Recipe versions have no revision column (and a migration for one would buy nothing): the
    digest changes exactly when a stored field does, so a client that read the version before
    someone else's change holds a stale tag. Numbers are normalised (``12`` and ``12.0`` are
    one value) so a reader and the writer compute the same digest.
    """
    state: dict[str, Any] = {
        "recipe_id": version.recipe_id,
        "version": version.version,
        "locked": bool(version.locked),
    }
    for name in VERSION_FIELDS:
        value = getattr(version, name)
        if name in _INTEGERS:
            value = int(value)
        elif name in _NUMBERS:
            value = None if value is None else float(value)
        elif name == "controller_gains":
            value = {str(k): float(v) for k, v in (value or {}).items()}
        state[name] = value
    text = json.dumps(state, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _recipe_state(recipe: Recipe) -> dict[str, Any]:
    return {"name": recipe.name, "description": recipe.description}


def controller_kwargs(data: VersionData) -> dict[str, float]:
    """The keywords ``CONTROLLERS[data.controller]`` is built with: the gains, plus the
    recipe's ``ke_nominal_n_per_m`` for a controller that takes it (ABBIFC)."""
    kwargs = {k: float(v) for k, v in data.controller_gains.items()}
    if _KE_FROM_RECIPE in GAIN_NAMES.get(data.controller, ()):
        kwargs[_KE_FROM_RECIPE] = float(data.ke_nominal_n_per_m)
    return kwargs


def build_controller(data: VersionData) -> ForceController:
    """The version's controller (:func:`core.control.build_controller`); raises ``ValueError``
    carrying an :class:`core.validation.Issue` for gains it refuses."""
    return control.build_controller(data.controller, controller_kwargs(data))


def job_recipe(data: VersionData) -> JobRecipe:
    """The version as :class:`core.job.JobRecipe` (SI).

    The recipe's approach speed is the speed the tool approaches the surface with: both the
    free-space move to the standoff point and the guarded contact move, so JobRecipe's limit on
    the guarded move (10 mm/s) applies to it. The ramp timeout is the default 10 s counted
    after the recipe's force ramp, so a long ramp does not time out by itself.
    """
    default = JobRecipe(force_n=1.0)
    return JobRecipe(
        force_n=float(data.force_n),
        contact_threshold_n=float(data.contact_threshold_n),
        approach_speed_m_per_s=float(data.approach_speed_mm_per_s) / MM_PER_M,
        contact_speed_m_per_s=float(data.approach_speed_mm_per_s) / MM_PER_M,
        ramp_s=float(data.force_ramp_s),
        ramp_timeout_s=float(data.force_ramp_s) + default.ramp_timeout_s,
        retract_m=float(data.retract_mm) / MM_PER_M,
    )


# --- hard checks ------------------------------------------------------------------------------


def _text_errors(name: str, value: object, max_chars: int) -> list[tuple[Loc, str]]:
    # PostgreSQL text cannot hold NUL: refuse it here rather than fail in the INSERT.
    if not isinstance(value, str) or len(value) > max_chars or "\x00" in value:
        return [((name,), f"{name}: text of at most {max_chars} characters, without NUL")]
    return []


def _number_error(name: str, value: object) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{name}: must be a number (got {value!r})"
    if not math.isfinite(value):
        return f"{name}: must be finite (got {value})"
    return range_error(name, value)


def _gain_errors(data: VersionData, bad: set[str]) -> list[tuple[Loc, str]]:
    name = data.controller
    if not isinstance(name, str) or name not in CONTROLLERS:
        return [
            (
                ("controller",),
                f"controller: must be one of {', '.join(CONTROLLERS)} (got {name!r})",
            )
        ]
    gains = data.controller_gains
    allowed = GAIN_NAMES[name]
    errors: list[tuple[Loc, str]] = []
    for key, value in gains.items():
        loc: Loc = ("controller_gains", str(key))
        if key == _KE_FROM_RECIPE and key in allowed:
            errors.append(
                (loc, f"{key}: set by the recipe's ke_nominal_n_per_m, not as a gain of {name}")
            )
        elif key not in allowed:
            errors.append((loc, f"{key}: not a gain of {name}; its gains are {', '.join(allowed)}"))
        elif isinstance(value, bool) or not isinstance(value, int | float):
            errors.append((loc, f"{key}: must be a number (got {value!r})"))
        elif not math.isfinite(value):
            errors.append((loc, f"{key}: must be finite (got {value})"))
    if errors or (_KE_FROM_RECIPE in allowed and "ke_nominal_n_per_m" in bad):
        return errors
    try:
        build_controller(data)
    except ValueError as exc:
        errors.append((("controller_gains",), f"controller_gains: {control.controller_issue(exc)}"))
    return errors


def hard_errors(data: VersionData, limits: CellLimits) -> list[tuple[Loc, str]]:
    """Why ``data`` may not be stored under ``limits``: ``[(loc, message)]``, loc a field."""
    errors: list[tuple[Loc, str]] = []
    for name in _NUMBERS:
        value = getattr(data, name)
        if value is None and name in _NULLABLE:
            continue
        message = _number_error(name, value)
        if message is not None:
            errors.append(((name,), message))
    for name in _INTEGERS:
        value = getattr(data, name)
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(((name,), f"{name}: must be an integer (got {value!r})"))
        elif (message := range_error(name, value)) is not None:
            errors.append(((name,), message))
    if (data.v_max_mm_per_s is None) == (data.duration_s is None):
        message = (
            "v_max_mm_per_s, duration_s: give exactly one (a cruise speed or a duration), "
            f"got {'both' if data.v_max_mm_per_s is not None else 'neither'}"
        )
        errors.extend(((name,), message) for name in ("v_max_mm_per_s", "duration_s"))
    errors.extend(_text_errors("notes", data.notes, MAX_TEXT_CHARS))
    bad = {str(loc[0]) for loc, _ in errors}
    for name, limit_name in _LIMITED.items():
        value = getattr(data, name)
        limit = getattr(limits, limit_name)
        if name not in bad and value is not None and value > limit:
            errors.append(
                (
                    (name,),
                    f"{name}: {value:g}{_unit(name)} is above the cell's {limit_name} of "
                    f"{limit:g}{_unit(name)} (its limit for the {labels.FIELDS[name].text})",
                )
            )
    errors.extend(_gain_errors(data, bad))
    return errors


def _check(data: VersionData, limits: CellLimits, prefix: Loc = ()) -> None:
    errors = hard_errors(data, limits)
    if errors:
        raise InvalidInputError([((*prefix, *loc), message) for loc, message in errors])


# --- stability --------------------------------------------------------------------------------


FloatArray = npt.NDArray[np.float64]


def _ke_range(data: VersionData, limits: CellLimits) -> tuple[float, float]:
    ke = float(data.ke_nominal_n_per_m)
    return ke * limits.ke_min_factor, ke * limits.ke_max_factor


def _admittance_cases(
    ctrl: ForceController,
) -> tuple[str, list[tuple[str, float, float, float, str]]]:
    """The model's name and ``(label, M, C, K, damping)`` of each frozen state to check."""
    if isinstance(ctrl, ConstantImpedance):
        damping = "absolute" if ctrl.absolute else "relative"
        return (
            "admittance, constant gains",
            [(f"K = {ctrl.k:g} N/m", ctrl.m, ctrl.c, ctrl.k, damping)],
        )
    if isinstance(ctrl, Abbifc):
        # K̂ is guarded into [0, stiffness_max]; it is 0 whenever F_ref < 2 F_d (the usual
        # case), so both ends and a few stiffnesses between them are checked frozen.
        k_max = ctrl.k_max
        stiffnesses = [0.0] if k_max <= 0 else [0.0, k_max / 100, k_max / 10, k_max]
        return (
            "admittance, adaptive stiffness K̂ frozen in [0, stiffness_max]",
            [(f"K̂ = {k:g} N/m", ctrl.m, ctrl.c, k, "relative") for k in stiffnesses],
        )
    if isinstance(ctrl, AdaptiveVariableImpedance):
        # C + ΔC is kept at or above c_min; less damping is the side that goes unstable.
        dampings = sorted({ctrl.c, ctrl.c_min}, reverse=True)
        return (
            "admittance, adaptive damping frozen at C and at its floor",
            [(f"C = {c:g} N·s/m", ctrl.m, c, 0.0, "relative") for c in dampings],
        )
    raise TypeError(f"no admittance model for {type(ctrl).__name__}")


def _polishcell_stability(
    ctrl: PolishcellController, ke_lo: float, ke_hi: float, limits: CellLimits
) -> StabilityResult:
    g = ctrl.gains
    ts = 1.0 / limits.control_rate_hz
    scan = scan_polishcell(g, ke_lo, ke_hi, ts, limits.servo_delay_s, limits.servo_lag_s)
    stable, limit, rho = scan.stable, scan.ke_limit_n_per_m, scan.spectral_radius
    ke_worst, zeta = scan.worst_ke_n_per_m, scan.damping_ratio
    ratio = ke_worst / min(polishcell_k_hats(g, ke_worst))
    messages = [_summary(stable, limit, ke_lo, ke_hi, rho)]
    if stable and zeta < LOW_DAMPING_RATIO:
        messages.append(f"lightly damped: ζ = {zeta:.3g} (below {LOW_DAMPING_RATIO:g})")
    if not stable:
        messages.append(
            f"K_e/K̂ reaches {ratio:.3g} at K_e = {ke_worst:.4g} N/m: K̂ is capped at "
            f"ke_max_n_per_m = {g.ke_max_n_per_m:g}; raise it to cover the recipe's K_e"
        )
    return StabilityResult(
        model="polishcell target-offset loop, K̂ frozen at its start and identified values",
        stable=stable,
        ke_min_n_per_m=ke_lo,
        ke_max_n_per_m=ke_hi,
        ke_limit_n_per_m=limit,
        ke_margin=limit / ke_hi,
        damping_ratio=zeta,
        spectral_radius=rho,
        worst_case=f"K_e/K̂ = {ratio:.3g}",
        messages=tuple(messages),
    )


def _summary(stable: bool, limit: float, ke_lo: float, ke_hi: float, rho: float) -> str:
    if limit == 0.0:
        return f"unstable already at K_e = {ke_lo:.4g} N/m"
    if not stable:
        return f"unstable above K_e = {limit:.4g} N/m (range up to {ke_hi:.4g} N/m)"
    if math.isinf(limit):
        return f"stable over {ke_lo:.4g}–{ke_hi:.4g} N/m and far beyond, worst ρ = {rho:.4g}"
    return (
        f"stable over {ke_lo:.4g}–{ke_hi:.4g} N/m with K_e margin {limit / ke_hi:.3g}, "
        f"worst ρ = {rho:.4g}"
    )


def stability(data: VersionData, limits: CellLimits) -> StabilityResult:
    """The force loop of ``data``'s controller behind the cell's servo over ``K_e`` from
    ``ke_min_factor`` to ``ke_max_factor`` times the nominal (see docs/recipes.md).

    ``data`` must pass :func:`hard_errors`; raises ``ValueError`` if the model refuses it.
    """
    ctrl = build_controller(data)
    ke_lo, ke_hi = _ke_range(data, limits)
    if isinstance(ctrl, PolishcellController):
        return _polishcell_stability(ctrl, ke_lo, ke_hi, limits)
    model, cases = _admittance_cases(ctrl)
    results = []
    for label, m, c, k, damping in cases:
        inp = StabilityInput(
            mass_kg=m,
            damping_n_s_per_m=c,
            stiffness_n_per_m=k,
            ke_min_n_per_m=ke_lo,
            ke_max_n_per_m=ke_hi,
            sample_time_s=1.0 / limits.control_rate_hz,
            delay_s=limits.servo_delay_s,
            lag_s=limits.servo_lag_s,
            damping=damping,  # type: ignore[arg-type]
        )
        results.append((label, check_stability(inp)))
    label, worst = min(results, key=lambda lr: (lr[1].ke_limit_n_per_m, -lr[1].spectral_radius))
    messages = [f"{lab}: {msg}" for lab, rep in results for msg in rep.messages]
    return StabilityResult(
        model=model,
        stable=all(rep.stable for _lab, rep in results),
        ke_min_n_per_m=ke_lo,
        ke_max_n_per_m=ke_hi,
        ke_limit_n_per_m=worst.ke_limit_n_per_m,
        ke_margin=worst.ke_margin,
        damping_ratio=min(rep.damping_ratio for _lab, rep in results),
        spectral_radius=max(rep.spectral_radius for _lab, rep in results),
        worst_case=label,
        messages=tuple(messages),
    )


# --- the report -------------------------------------------------------------------------------


_JOB_FIELD = {
    "force_n": "force_n",
    "contact_threshold_n": "contact_threshold_n",
    "approach_speed_m_per_s": "approach_speed_mm_per_s",
    "contact_speed_m_per_s": "approach_speed_mm_per_s",
    "ramp_s": "force_ramp_s",
    "ramp_timeout_s": "force_ramp_s",
    "retract_m": "retract_mm",
}


MIN_PATH_LENGTH = "min_path_length"


def min_path_length_mm(data: VersionData) -> float | None:
    """The shortest path on which the version reaches its speed (mm): the ramps' distance.
    None for a version given by duration (its speed follows from the path)."""
    if data.v_max_mm_per_s is None:
        return None
    return data.v_max_mm_per_s * (data.t_acc_s + data.t_dec_s) / 2.0


def path_notices(notices: Iterable[Notice], data: VersionData, length_mm: float) -> list[Notice]:
    """The version's path-free notices for one planned path of ``length_mm``: the minimum
    path length only where the path is shorter (it came with every plan, even of a 286 mm
    path; the planner refuses a shorter path itself, naming the speed and the ramps)."""
    needed = min_path_length_mm(data)
    return [
        n
        for n in notices
        if not (n.code == MIN_PATH_LENGTH and (needed is None or length_mm >= needed))
    ]


def _feasibility(data: VersionData, report: Report) -> None:
    """The path-free checks of a version that passed :func:`hard_errors`."""
    errors = report.errors
    if data.duration_s is not None and data.t_acc_s + data.t_dec_s > data.duration_s:
        errors.append(
            Finding(
                ("duration_s",),
                f"duration_s: the ramps t_acc_s {data.t_acc_s:g} s + t_dec_s {data.t_dec_s:g} s "
                f"exceed the duration of {data.duration_s:g} s: lengthen it or shorten the ramps",
            )
        )
    needed = min_path_length_mm(data)
    if needed is not None:
        report.warnings.append(
            Notice(
                ("v_max_mm_per_s",),
                MIN_PATH_LENGTH,
                f"a path needs at least {needed:.4g} mm to reach {data.v_max_mm_per_s:g} mm/s "
                f"with ramps of {data.t_acc_s:g} s and {data.t_dec_s:g} s",
            )
        )
    if data.contact_threshold_n >= data.force_n:
        errors.append(
            Finding(
                ("contact_threshold_n",),
                f"contact_threshold_n: {data.contact_threshold_n:g} N must be below force_n "
                f"{data.force_n:g} N",
            )
        )
    if data.approach_speed_mm_per_s > GUARDED_CONTACT_MAX_MM_PER_S:
        errors.append(
            Finding(
                ("approach_speed_mm_per_s",),
                f"approach_speed_mm_per_s: the guarded contact move runs at the approach speed, "
                f"at most {GUARDED_CONTACT_MAX_MM_PER_S:g} mm/s "
                f"(got {data.approach_speed_mm_per_s:g})",
            )
        )
    # Whatever else the job's own check refuses (it is what the job will run with). It runs
    # here once: the report keeps the checked recipe for the start of a job.
    seen = {f.loc for f in errors}
    recipe = job_recipe(data)
    messages = recipe.validate()
    if not messages:
        report.job_recipe = recipe
    for message in messages:
        fields = issue_fields(message)
        head = fields[0] if fields else "recipe"
        loc: Loc = (_JOB_FIELD.get(head, head),)
        if loc not in seen:
            errors.append(Finding(loc, f"{loc[0]}: {message}"))
            seen.add(loc)


def _plan(
    session: Session,
    actor: User,
    data: VersionData,
    limits: CellLimits,
    path_id: int,
    version_id: int | None,
    report: Report,
) -> None:
    try:
        if version_id is not None:
            traj = paths.summarize(
                session,
                actor,
                path_id,
                recipe_version_id=version_id,
                rate_hz=limits.control_rate_hz,
            )
        else:
            traj = paths.summarize(
                session,
                actor,
                path_id,
                v_max_mm_per_s=data.v_max_mm_per_s,
                duration_s=data.duration_s,
                t_acc_s=data.t_acc_s,
                t_dec_s=data.t_dec_s,
                rate_hz=limits.control_rate_hz,
            )
    except InvalidInputError as exc:
        report.errors.extend(
            Finding(("path", *loc) if loc[:1] == ("waypoints",) else loc, message)
            for loc, message in exc.errors
        )
        return
    peak = traj.peak_speed_m_per_s * MM_PER_M
    notices = tuple(Notice(("path_id",), w.code, w.message) for w in traj.warnings)
    report.plan = PlanResult(
        points=int(traj.path.knots_s_m.shape[0]),
        length_mm=traj.length_m * MM_PER_M,
        duration_s=traj.duration_s,
        samples=traj.n_samples,
        peak_speed_mm_per_s=peak,
        warnings=notices,
    )
    report.warnings[:] = path_notices(report.warnings, data, report.plan.length_mm)
    report.warnings.extend(notices)
    if data.duration_s is not None and peak > limits.max_speed_mm_per_s * (1 + 1e-9):
        report.errors.append(
            Finding(
                ("duration_s",),
                f"duration_s: path {path_id} ({report.plan.length_mm:.1f} mm) in "
                f"{data.duration_s:g} s peaks at {peak:.4g} mm/s, above the cell's "
                f"max_speed_mm_per_s of {limits.max_speed_mm_per_s:g}: lengthen the duration",
            )
        )
    slowest = RANGES["v_max_mm_per_s"].low
    if data.duration_s is not None and peak < slowest:
        # A duration is a speed only on a path: this one would polish at one spot.
        report.errors.append(
            Finding(
                ("duration_s",),
                f"duration_s: path {path_id} ({report.plan.length_mm:.1f} mm) in "
                f"{data.duration_s:g} s peaks at {peak:.4g} mm/s, slower than {slowest:g} mm/s "
                "(the tool would dwell in contact): shorten the duration",
            )
        )


def _report(
    session: Session,
    actor: User | None,
    data: VersionData,
    *,
    path_id: int | None = None,
    version_id: int | None = None,
) -> Report:
    limits = cell_limits.current(session)
    report = Report()
    hard = hard_errors(data, limits)
    report.errors.extend(Finding(loc, message) for loc, message in hard)
    bad = {str(loc[0]) for loc, _ in hard}
    if not hard:
        _feasibility(data, report)
    if not bad & {"controller", "controller_gains", "ke_nominal_n_per_m"}:
        try:
            # Extreme (but finite) gains can overflow the model: a finding, not a crash.
            with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                report.stability = stability(data, limits)
        except (ValueError, ArithmeticError) as exc:
            report.errors.append(
                Finding(("controller_gains",), f"controller_gains: cannot check stability: {exc}")
            )
        else:
            s = report.stability
            if not s.stable:
                limit = "none" if s.ke_limit_n_per_m == 0 else f"{s.ke_limit_n_per_m:.4g} N/m"
                report.errors.append(
                    Finding(
                        ("controller_gains",),
                        f"controller_gains: the force loop is unstable behind the cell's servo "
                        f"for K_e in {s.ke_min_n_per_m:.4g}–{s.ke_max_n_per_m:.4g} N/m (stable "
                        f"up to {limit}; worst case {s.worst_case})",
                    )
                )
            elif s.damping_ratio < LOW_DAMPING_RATIO:
                report.warnings.append(
                    Notice(
                        ("controller_gains",),
                        "lightly_damped",
                        f"controller_gains: dominant poles have ζ = {s.damping_ratio:.3g}, "
                        f"below {LOW_DAMPING_RATIO:g}: expect force ringing",
                    )
                )
    timing = {"v_max_mm_per_s", "duration_s", "t_acc_s", "t_dec_s"}
    if path_id is not None and actor is not None and not bad & timing:
        _plan(session, actor, data, limits, path_id, version_id, report)
    return report


def _check_path_id(session: Session, path_id: int | None) -> None:
    if path_id is None:
        return
    known = (
        not isinstance(path_id, bool)
        and isinstance(path_id, int)
        and 1 <= path_id <= INT32_MAX
        and session.get(TaughtPath, path_id) is not None
    )
    if not known:
        raise InvalidInputError([(("path_id",), f"path_id: no path {path_id!r}")])


def validate_data(
    session: Session, actor: User, data: VersionData, *, path_id: int | None = None
) -> Report:
    """The report on an unsaved version (read-only: nothing stored, nothing audited)."""
    require(actor, READ_ROLES)
    _check_path_id(session, path_id)
    return _report(session, actor, data, path_id=path_id)


def validate_version(
    session: Session, actor: User, recipe_id: int, number: int, *, path_id: int | None = None
) -> Report:
    """The report on a stored version, against the limits as they are now."""
    version = get_version(session, actor, recipe_id, number)
    _check_path_id(session, path_id)
    return _report(session, actor, data_of(version), path_id=path_id, version_id=version.id)


# --- for the jobs service ---------------------------------------------------------------------


def version_report(session: Session, version: RecipeVersion) -> Report:
    """The path-free report on a stored version (hard checks, feasibility, stability)."""
    return _report(session, None, data_of(version))


@dataclass(frozen=True)
class Runnable:
    """Whether a job may run a version now: ``errors`` ``[(loc, message)]`` (empty: it may)
    and, when it may, ``job_recipe``: the version as :class:`core.job.JobRecipe`, already
    checked (its ``validate()`` has run and found nothing), for the start command."""

    errors: list[tuple[Loc, str]]
    job_recipe: JobRecipe | None


def runnable(session: Session, version: RecipeVersion) -> Runnable:
    """The hard checks against the current cell limits (which may have tightened since the
    version was stored), the path-free feasibility checks (:meth:`core.job.JobRecipe.validate`
    among them, run once) and the stability check."""
    report = _report(session, None, data_of(version))
    errors = [(f.loc, f.message) for f in report.errors]
    return Runnable(errors, report.job_recipe if not errors else None)


def runnable_errors(session: Session, version: RecipeVersion) -> list[tuple[Loc, str]]:
    """Why a job may not run ``version`` now (:func:`runnable`): ``[(loc, message)]``; empty:
    it may."""
    return runnable(session, version).errors


def lock_version(session: Session, actor: User, version: RecipeVersion) -> None:
    """Mark ``version`` as used by a job: immutable from now on. Idempotent (one audit row)."""
    # Take the row lock and re-read, so an edit committed meanwhile is either seen here or
    # waits for this transaction (PostgreSQL; SQLite serialises writers anyway).
    session.flush()
    session.refresh(version, with_for_update=True)
    if version.locked:
        return
    version.locked = True
    session.flush()
    audit(
        session,
        actor,
        "recipe.version.lock",
        VERSION_OBJECT,
        version.id,
        {"recipe_id": version.recipe_id, "version": version.version, "locked": False},
        {"recipe_id": version.recipe_id, "version": version.version, "locked": True},
    )


# --- reading ----------------------------------------------------------------------------------


def _recipe(session: Session, recipe_id: int, *, for_update: bool = False) -> Recipe:
    recipe = None
    if isinstance(recipe_id, int) and 1 <= recipe_id <= INT32_MAX:
        query = select(Recipe).where(Recipe.id == recipe_id)
        if for_update:
            query = query.with_for_update().execution_options(populate_existing=True)
        recipe = session.scalars(query).one_or_none()
    if recipe is None:
        raise RecipeNotFoundError(f"no recipe {recipe_id}")
    return recipe


def _version(
    session: Session, recipe: Recipe, number: int, *, for_update: bool = False
) -> RecipeVersion:
    version = None
    if isinstance(number, int) and 1 <= number <= INT32_MAX:
        query = select(RecipeVersion).where(
            RecipeVersion.recipe_id == recipe.id, RecipeVersion.version == number
        )
        if for_update:
            query = query.with_for_update().execution_options(populate_existing=True)
        version = session.scalars(query).one_or_none()
    if version is None:
        raise RecipeNotFoundError(f"recipe {recipe.id} has no version {number}")
    return version


def get_recipe(session: Session, actor: User, recipe_id: int) -> Recipe:
    require(actor, READ_ROLES)
    return _recipe(session, recipe_id)


def latest_versions(session: Session, recipe_ids: Sequence[int]) -> dict[int, int]:
    """Recipe id → its highest version number."""
    if not recipe_ids:
        return {}
    rows = session.execute(
        select(RecipeVersion.recipe_id, func.max(RecipeVersion.version))
        .where(RecipeVersion.recipe_id.in_(recipe_ids))
        .group_by(RecipeVersion.recipe_id)
    )
    return {int(rid): int(n) for rid, n in rows}


def list_recipes(
    session: Session, actor: User, *, limit: int = 50, offset: int = 0
) -> tuple[list[tuple[Recipe, int]], int]:
    """One page of recipes (oldest first) with each one's latest version number, and the
    total count."""
    require(actor, READ_ROLES)
    rows, total = page(session, select(Recipe).order_by(Recipe.id), limit=limit, offset=offset)
    latest = latest_versions(session, [r.id for r in rows])
    return [(r, latest.get(r.id, 0)) for r in rows], total


def list_versions(
    session: Session, actor: User, recipe_id: int, *, limit: int = 50, offset: int = 0
) -> tuple[list[RecipeVersion], int]:
    require(actor, READ_ROLES)
    recipe = _recipe(session, recipe_id)
    query = (
        select(RecipeVersion)
        .where(RecipeVersion.recipe_id == recipe.id)
        .order_by(RecipeVersion.version)
    )
    return page(session, query, limit=limit, offset=offset)


def get_version(session: Session, actor: User, recipe_id: int, number: int) -> RecipeVersion:
    require(actor, READ_ROLES)
    return _version(session, _recipe(session, recipe_id), number)


# --- changing ---------------------------------------------------------------------------------


def _name_errors(name: object) -> list[tuple[Loc, str]]:
    if not isinstance(name, str) or not name.strip():
        return [(("name",), f"name: 1 to {MAX_NAME_CHARS} characters, not blank")]
    return _text_errors("name", name, MAX_NAME_CHARS)


def _description_errors(description: object) -> list[tuple[Loc, str]]:
    return _text_errors("description", description, MAX_TEXT_CHARS)


def _name_taken(session: Session, name: str, other_than: int | None = None) -> None:
    query = select(Recipe.id).where(Recipe.name == name)
    if other_than is not None:
        query = query.where(Recipe.id != other_than)
    if session.scalar(query) is not None:
        raise ConflictError(f"name: a recipe named {name!r} exists already")


def _flush(session: Session, what: str) -> None:
    try:
        session.flush()
    except IntegrityError:
        # Someone stored the same name (or version number) between our check and our insert.
        raise ConflictError(f"{what} was taken meanwhile: reload and retry") from None


def _complete_gains(controller: str, gains: Mapping[str, float]) -> dict[str, float]:
    """The gains as sent, completed with the controller's defaults: what is stored is all a
    locked version needs, whatever later becomes of the defaults in core.control."""
    defaults = {k: v for k, v in DEFAULT_GAINS.get(controller, {}).items() if k != _KE_FROM_RECIPE}
    return {**defaults, **{k: float(v) for k, v in gains.items()}}


def _new_version_row(actor: User, recipe: Recipe, number: int, data: VersionData) -> RecipeVersion:
    values = {name: getattr(data, name) for name in VERSION_FIELDS}
    values["controller_gains"] = _complete_gains(data.controller, data.controller_gains)
    return RecipeVersion(
        recipe=recipe,
        version=number,
        locked=False,
        created_by_id=actor.id,
        created_at=utcnow(),
        **values,
    )


def create_recipe(
    session: Session, actor: User, name: str, data: VersionData, *, description: str = ""
) -> tuple[Recipe, RecipeVersion]:
    """A new recipe and its version 1 (errors of the version under ``("version", field)``)."""
    require(actor, WRITE_ROLES)
    limits = cell_limits.current(session)
    errors = _name_errors(name) + _description_errors(description)
    errors += [(("version", *loc), message) for loc, message in hard_errors(data, limits)]
    if errors:
        raise InvalidInputError(errors)
    _name_taken(session, name)
    recipe = Recipe(name=name, description=description, created_at=utcnow())
    session.add(recipe)
    version = _new_version_row(actor, recipe, 1, data)
    session.add(version)
    _flush(session, f"the name {name!r}")
    audit(session, actor, "recipe.create", RECIPE_OBJECT, recipe.id, None, _recipe_state(recipe))
    audit(
        session,
        actor,
        "recipe.version.create",
        VERSION_OBJECT,
        version.id,
        None,
        _version_state(version),
    )
    return recipe, version


def update_recipe(
    session: Session,
    actor: User,
    recipe_id: int,
    *,
    name: str | None = None,
    description: str | None = None,
) -> Recipe:
    require(actor, WRITE_ROLES)
    recipe = _recipe(session, recipe_id, for_update=True)
    errors = []
    if name is not None:
        errors += _name_errors(name)
    if description is not None:
        errors += _description_errors(description)
    if errors:
        raise InvalidInputError(errors)
    if name is not None and name != recipe.name:
        _name_taken(session, name, other_than=recipe.id)
    before = _recipe_state(recipe)
    if name is not None:
        recipe.name = name
    if description is not None:
        recipe.description = description
    _flush(session, f"the name {name!r}")
    audit(session, actor, "recipe.update", RECIPE_OBJECT, recipe.id, before, _recipe_state(recipe))
    return recipe


def add_version(session: Session, actor: User, recipe_id: int, data: VersionData) -> RecipeVersion:
    """Version n + 1 of the recipe, n its latest."""
    require(actor, WRITE_ROLES)
    # The recipe's row lock serialises two new versions of the same recipe (PostgreSQL).
    recipe = _recipe(session, recipe_id, for_update=True)
    _check(data, cell_limits.current(session))
    latest = latest_versions(session, [recipe.id]).get(recipe.id, 0)
    version = _new_version_row(actor, recipe, latest + 1, data)
    session.add(version)
    _flush(session, f"version {latest + 1} of recipe {recipe.id}")
    audit(
        session,
        actor,
        "recipe.version.create",
        VERSION_OBJECT,
        version.id,
        None,
        _version_state(version),
    )
    return version


def update_version(
    session: Session,
    actor: User,
    recipe_id: int,
    number: int,
    changes: Mapping[str, Any],
    *,
    expected_etag: str | None,
) -> RecipeVersion:
    """Change some fields of an unlocked version; the result is checked as a whole.

    ``expected_etag`` is the :func:`version_etag` the change is based on: None raises
    :class:`PreconditionRequiredError` (a change must say what it changes), another one
    :class:`VersionConflictError` (the version changed since the client read it). Both after
    the version is found and found unlocked (404 and 409 come first).
    """
    require(actor, WRITE_ROLES)
    unknown = [k for k in changes if k not in VERSION_FIELDS]
    if unknown:
        raise InvalidInputError([((k,), f"{k}: not a field of a recipe version") for k in unknown])
    version = _version(session, _recipe(session, recipe_id), number, for_update=True)
    if version.locked:
        raise LockedVersionError(
            f"version {version.version} of recipe {version.recipe_id} was used by a job and is "
            "immutable: create a new version"
        )
    if expected_etag is None:
        raise PreconditionRequiredError(
            f"send the ETag of version {version.version} of recipe {version.recipe_id} "
            "(GET it) as If-Match"
        )
    if expected_etag != version_etag(version):
        raise VersionConflictError(
            f"version {version.version} of recipe {version.recipe_id} was changed since "
            f"ETag {expected_etag}: reload and retry"
        )
    nulls = [k for k, v in changes.items() if v is None and k not in _NULLABLE]
    if nulls:
        raise InvalidInputError([((k,), f"{k}: may not be null") for k in nulls])
    changes = dict(changes)
    if "controller" in changes and "controller_gains" not in changes:
        # Another controller's gains mean nothing to this one: start from its defaults.
        changes["controller_gains"] = {}
    data = replace(data_of(version), **changes)
    _check(data, cell_limits.current(session))
    before = _version_state(version)
    for name in changes:
        value = getattr(data, name)
        if name == "controller_gains":
            value = _complete_gains(data.controller, value)
        setattr(version, name, value)
    session.flush()
    audit(
        session,
        actor,
        "recipe.version.update",
        VERSION_OBJECT,
        version.id,
        before,
        _version_state(version),
    )
    return version
