"""Jobs: a taught path run with one recipe version, from creation to ``ready`` (and withdrawal).

The lifecycle (docs, architecture note)::

    draft → ready → running (approach → contact → ramp → polish → retract)
          → done | stopped | failed | interrupted
    draft | ready → cancelled

:func:`transition` is the only way a stored job changes state; it enforces
:data:`TRANSITIONS`, stores each transition with its time and reason, and sets
``started_at`` / ``finished_at``. The worker that runs jobs uses it too. Nothing moves a job
out of ``interrupted``, ``stopped`` or ``failed``: motion never resumes by itself.

A job is created from a snapshot: the path's version and waypoints, the planner options and the
plan's summary as validated then. Editing the path later does not change what the job runs.
Creating a job locks its recipe version (:func:`app.services.recipes.lock_version`).

An ``Idempotency-Key`` lets the MES retry a create safely: the same key with the same request
(same user, same validated body) answers the job created first, another request with that key
is a :class:`ConflictError`.

Every change writes its audit row (``job.create``, ``job.release``, ``job.cancel``) into the
same session as the change; a refused call changes nothing and audits nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from typing import Any, cast

from sqlalchemy import CursorResult, Select, inspect, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, selectinload
from sqlalchemy.orm.attributes import set_committed_value

from app.models import (
    JOB_STATES,
    Job,
    JobTransition,
    Recipe,
    RecipeVersion,
    TaughtPath,
    User,
    utcnow,
)
from app.planning import DEFAULT_RATE_HZ
from app.services import paths
from app.services.common import (
    ConflictError,
    InvalidInputError,
    Loc,
    NotFoundError,
    audit,
    has_control_characters,
    page,
    require,
)
from app.services.recipes import lock_version, runnable_errors
from core.planner import TrajectorySummary
from core.poses import MM_PER_M

READ_ROLES = ("operator", "engineer", "admin", "mes")
WRITE_ROLES = ("operator", "admin", "mes")
OBJECT_TYPE = "job"
DEFAULT_CELL = "sim"
CELL_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
MAX_REFERENCE_CHARS = 255
MAX_KEY_CHARS = 255
MAX_REASON_CHARS = 1000
#: Ids are 32-bit integers in the schema; a larger one cannot exist (and PostgreSQL would
#: refuse to compare it with an ``integer`` column rather than answer "no such row").
MAX_ID = 2**31 - 1

FITS = ("interpolate", "approximate", "composite")
TIMINGS = ("accurate", "quintic")
SPINS = ("fixed", "free")
MAX_RATE_HZ = 10_000.0

#: The states a job may go to from each state; a state missing here is final.
TRANSITIONS: dict[str, frozenset[str]] = {
    "draft": frozenset({"ready", "cancelled"}),
    "ready": frozenset({"running", "cancelled"}),
    "running": frozenset({"done", "stopped", "failed", "interrupted"}),
}
#: Reaching one of these sets ``finished_at``.
FINISHED_STATES = frozenset({"done", "stopped", "failed", "interrupted", "cancelled"})
CANCELLABLE_STATES = ("draft", "ready")

_VERB = {
    "draft": "created",
    "ready": "released",
    "running": "started",
    "done": "finished",
    "stopped": "stopped",
    "failed": "failed",
    "interrupted": "interrupted",
    "cancelled": "cancelled",
}


_VERSION_COLUMNS = tuple(inspect(RecipeVersion).column_attrs)


class JobNotFoundError(NotFoundError):
    pass


@dataclass(frozen=True)
class PlanOptions:
    """How the job's path is planned (the recipe version supplies speed and ramps)."""

    fit: str = "interpolate"
    degree: int | None = None
    timing: str = "accurate"
    spin: str = "fixed"
    rate_hz: float = DEFAULT_RATE_HZ


@dataclass(frozen=True)
class JobRequest:
    """What a client asks for when it creates a job (the validated body)."""

    path_id: int
    recipe_version_id: int
    mes_reference: str | None = None
    cell: str = DEFAULT_CELL
    plan: PlanOptions = field(default_factory=PlanOptions)


@dataclass(frozen=True)
class JobFilter:
    """``GET /jobs`` filters; None (or an empty ``states``) does not filter.

    ``created_after`` is inclusive, ``created_before`` exclusive; both must be aware.
    """

    states: tuple[str, ...] = ()
    path_id: int | None = None
    recipe_version_id: int | None = None
    recipe_id: int | None = None
    mes_reference: str | None = None
    cell: str | None = None
    created_after: datetime | None = None
    created_before: datetime | None = None


@dataclass(frozen=True)
class JobView:
    """A job with what its public form needs from other tables."""

    job: Job
    recipe_id: int
    recipe_version: int
    created_by: str | None
    #: The names beside the numbers, as people read them ("" for a path that is gone).
    recipe_name: str = ""
    path_name: str = ""


# --- helpers ----------------------------------------------------------------------------------


def _error(loc: Loc, message: str) -> InvalidInputError:
    return InvalidInputError([(loc, message)])


def _is_id(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_ID


def _check_request(req: JobRequest) -> None:
    errors: list[tuple[Loc, str]] = []
    for name in ("path_id", "recipe_version_id"):
        if not _is_id(getattr(req, name)):
            errors.append(((name,), f"{name}: must be an id from 1 to {MAX_ID}"))
    ref = req.mes_reference
    if ref is not None and (
        not isinstance(ref, str)
        or not ref.strip()
        or len(ref) > MAX_REFERENCE_CHARS
        or has_control_characters(ref)
    ):
        errors.append(
            (
                ("mes_reference",),
                f"mes_reference: 1 to {MAX_REFERENCE_CHARS} characters, not blank, "
                "no control characters",
            )
        )
    if not isinstance(req.cell, str) or not CELL_RE.fullmatch(req.cell):
        errors.append((("cell",), "cell: 1 to 64 characters A-Z a-z 0-9 _ . -"))
    p = req.plan
    for name, allowed in (("fit", FITS), ("timing", TIMINGS), ("spin", SPINS)):
        if getattr(p, name) not in allowed:
            errors.append((("plan", name), f"{name}: must be one of {', '.join(allowed)}"))
    if p.degree is not None and (
        isinstance(p.degree, bool) or not isinstance(p.degree, int) or p.degree < 1
    ):
        errors.append((("plan", "degree"), "degree: must be an integer of at least 1"))
    rate = p.rate_hz
    if (
        isinstance(rate, bool)
        or not isinstance(rate, int | float)
        or not math.isfinite(rate)
        or not 0 < rate <= MAX_RATE_HZ
    ):
        errors.append(
            (("plan", "rate_hz"), f"rate_hz: must be above 0 and at most {MAX_RATE_HZ:g}")
        )
    if errors:
        raise InvalidInputError(errors)


def _check_key(key: str | None) -> str | None:
    if key is None:
        return None
    if (
        not isinstance(key, str)
        or not 1 <= len(key) <= MAX_KEY_CHARS
        or not key.isascii()
        or not key.isprintable()
        or not key.strip()
    ):
        raise _error(
            ("header", "Idempotency-Key"),
            f"Idempotency-Key: 1 to {MAX_KEY_CHARS} printable ASCII characters",
        )
    return key


def request_hash(actor: User, req: JobRequest) -> str:
    """SHA-256 (hex) of the canonical JSON of the actor's id and the validated request."""
    canonical = json.dumps(
        {"actor_id": actor.id, "request": asdict(req)},
        sort_keys=True,
        separators=(",", ":"),
        ensure_ascii=True,
        allow_nan=False,
    )
    return hashlib.sha256(canonical.encode("ascii")).hexdigest()


def _by_key(session: Session, key: str) -> Job | None:
    return session.scalars(select(Job).where(Job.idempotency_key == key)).one_or_none()


def _replay(job: Job, key: str, digest: str) -> Job:
    if job.request_hash != digest:
        raise ConflictError(
            f"Idempotency-Key {key!r} was used for a different request: "
            "send a new key for a new job"
        )
    return job


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _summary(traj: TrajectorySummary) -> dict[str, Any]:
    return {
        "length_mm": _finite(traj.length_m * MM_PER_M),
        "duration_s": _finite(traj.duration_s),
        "samples": int(traj.n_samples),
        "fit_max_deviation_mm": _finite(traj.fit_max_deviation_m * MM_PER_M),
        "warnings": [
            {"code": w.code, "message": w.message, "value": _finite(w.value)} for w in traj.warnings
        ],
    }


def _runnable_path(session: Session, path_id: int) -> TaughtPath:
    path = session.get(TaughtPath, path_id)
    if path is None:
        raise _error(("path_id",), f"path_id: no path {path_id}")
    n = len(path.waypoints)
    if n < 2:
        raise _error(
            ("path_id",), f"path_id: path {path_id} has {n} waypoint(s), a job needs at least 2"
        )
    return path


def _may_not_run(version: RecipeVersion) -> str:
    return f"recipe version {version.id} may not run"


def _runnable_version(session: Session, version_id: int) -> RecipeVersion:
    version = session.get(RecipeVersion, version_id)
    if version is None:
        raise _error(("recipe_version_id",), f"recipe_version_id: no recipe version {version_id}")
    errors = runnable_errors(session, version)
    if errors:
        raise InvalidInputError(
            [
                (("recipe_version_id", *loc), f"recipe_version_id: {_may_not_run(version)}: {msg}")
                for loc, msg in errors
            ]
        )
    return version


def _parameters(version: RecipeVersion) -> dict[str, Any]:
    return {c.key: getattr(version, c.key) for c in _VERSION_COLUMNS if c.key != "locked"}


def _record(job: Job, from_state: str | None, to_state: str, reason: str, at: datetime) -> None:
    job.transitions.append(
        JobTransition(from_state=from_state, to_state=to_state, reason=reason, at=at)
    )


def _by(actor: User | None, to_state: str) -> str:
    who = "the service" if actor is None else actor.username
    return f"{_VERB[to_state]} by {who}"


def _state(job: Job) -> dict[str, Any]:
    return {"state": job.state, "reason": job.reason}


def _get(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id) if _is_id(job_id) else None
    if job is None:
        raise JobNotFoundError(f"no job {job_id}")
    return job


# --- the state machine ------------------------------------------------------------------------


def transition(
    session: Session,
    actor: User | None,
    job: Job,
    to_state: str,
    reason: str | None = None,
) -> JobTransition:
    """Move a stored ``job`` to ``to_state`` and store the transition with its time and reason.

    ``actor`` is the user who asked, None when the service itself moves the job (the worker,
    the start-up check that marks a job found running as ``interrupted``). ``reason`` defaults
    to "<verb> by <actor>" ("released by ada", "interrupted by the service").

    Raises :class:`ConflictError` when :data:`TRANSITIONS` does not allow the move, or when
    another transaction changed the job's state since it was loaded: the update is conditional
    on the state this call saw, so two concurrent moves cannot both succeed. Sets
    ``started_at`` on ``running``, ``finished_at`` on every final state, and ``reason`` (the
    latest transition's). Does not audit: the caller writes the audit row of its operation.
    """
    if to_state not in JOB_STATES:
        raise ValueError(f"unknown job state {to_state!r}")
    from_state = job.state
    allowed = TRANSITIONS.get(from_state, frozenset())
    if to_state not in allowed:
        then = f"only to {', '.join(sorted(allowed))}" if allowed else "it is final"
        raise ConflictError(f"job {job.id} is {from_state}: it cannot go to {to_state} ({then})")
    text = _by(actor, to_state) if reason is None else reason
    now = utcnow()
    values: dict[str, Any] = {"state": to_state, "reason": text}
    if to_state == "running":
        values["started_at"] = now
    if to_state in FINISHED_STATES:
        values["finished_at"] = now
    result = cast(
        "CursorResult[Any]",
        session.execute(
            update(Job)
            .where(Job.id == job.id, Job.state == from_state)
            .values(**values)
            .execution_options(synchronize_session=False)
        ),
    )
    if result.rowcount != 1:
        raise ConflictError(f"job {job.id} was changed by someone else meanwhile: reload and retry")
    # The row is written; keep the loaded object in step without a second UPDATE.
    for key, value in values.items():
        set_committed_value(job, key, value)
    row = JobTransition(
        job_id=job.id, from_state=from_state, to_state=to_state, reason=text, at=now
    )
    job.transitions.append(row)
    session.flush()
    return row


# --- reading ----------------------------------------------------------------------------------


def get_job(session: Session, actor: User, job_id: int) -> Job:
    require(actor, READ_ROLES)
    return _get(session, job_id)


def _filtered(f: JobFilter) -> Select[Job]:
    query = select(Job)
    errors: list[tuple[Loc, str]] = []
    unknown = [s for s in f.states if s not in JOB_STATES]
    if unknown:
        errors.append(
            (("state",), f"state: {', '.join(map(repr, unknown))} not in {', '.join(JOB_STATES)}")
        )
    for name in ("path_id", "recipe_version_id", "recipe_id"):
        value = getattr(f, name)
        if value is not None and not _is_id(value):
            errors.append(((name,), f"{name}: must be an id from 1 to {MAX_ID}"))
    for name in ("created_after", "created_before"):
        value = getattr(f, name)
        if value is not None and value.tzinfo is None:
            errors.append(((name,), f"{name}: needs a timezone (e.g. 2024-05-01T08:00:00Z)"))
    if errors:
        raise InvalidInputError(errors)
    if f.states:
        query = query.where(Job.state.in_(f.states))
    if f.path_id is not None:
        query = query.where(Job.path_id == f.path_id)
    if f.recipe_version_id is not None:
        query = query.where(Job.recipe_version_id == f.recipe_version_id)
    if f.recipe_id is not None:
        versions = select(RecipeVersion.id).where(RecipeVersion.recipe_id == f.recipe_id)
        query = query.where(Job.recipe_version_id.in_(versions))
    if f.mes_reference is not None:
        query = query.where(Job.mes_reference == f.mes_reference)
    if f.cell is not None:
        query = query.where(Job.cell == f.cell)
    if f.created_after is not None:
        query = query.where(Job.created_at >= f.created_after)
    if f.created_before is not None:
        query = query.where(Job.created_at < f.created_before)
    return query


def list_jobs(
    session: Session,
    actor: User,
    filters: JobFilter | None = None,
    *,
    limit: int = 50,
    offset: int = 0,
) -> tuple[list[Job], int]:
    """One page of jobs, newest first, and the count of all that match ``filters``."""
    require(actor, READ_ROLES)
    query = (
        _filtered(filters or JobFilter())
        .order_by(Job.id.desc())
        .options(selectinload(Job.transitions))
    )
    return page(session, query, limit=limit, offset=offset)


def views(session: Session, jobs: Sequence[Job]) -> list[JobView]:
    """``jobs`` with their recipe (id, name, version number), path name and creator's name,
    one query for each of the three."""
    version_ids = {j.recipe_version_id for j in jobs}
    user_ids = {j.created_by_id for j in jobs if j.created_by_id is not None}
    versions: dict[int, tuple[int, int, str]] = {}
    if version_ids:
        rows = session.execute(
            select(RecipeVersion.id, RecipeVersion.recipe_id, RecipeVersion.version, Recipe.name)
            .join(Recipe, Recipe.id == RecipeVersion.recipe_id)
            .where(RecipeVersion.id.in_(version_ids))
        )
        versions = {vid: (rid, number, name) for vid, rid, number, name in rows}
    path_ids = {j.path_id for j in jobs}
    path_names: dict[int, str] = {}
    if path_ids:
        found_paths = session.execute(
            select(TaughtPath.id, TaughtPath.name).where(TaughtPath.id.in_(path_ids))
        )
        path_names = {pid: name for pid, name in found_paths}
    names: dict[int, str] = {}
    if user_ids:
        found = session.execute(select(User.id, User.username).where(User.id.in_(user_ids)))
        names = {uid: name for uid, name in found}
    return [
        JobView(
            job=j,
            recipe_id=versions[j.recipe_version_id][0],
            recipe_version=versions[j.recipe_version_id][1],
            created_by=None if j.created_by_id is None else names.get(j.created_by_id),
            recipe_name=versions[j.recipe_version_id][2],
            path_name=path_names.get(j.path_id, ""),
        )
        for j in jobs
    ]


def waypoints_of(job: Job) -> list[list[float]]:
    """The job's snapshot of its path: ``[[x, y, z, rx, ry, rz], ...]`` mm and rad."""
    return job.waypoints


# --- changing ---------------------------------------------------------------------------------


def create_job(
    session: Session,
    actor: User,
    request: JobRequest,
    *,
    idempotency_key: str | None = None,
) -> tuple[Job, bool]:
    """A new ``draft`` job, or the job an earlier identical request created; ``(job, replayed)``.

    Refuses (:class:`InvalidInputError`, naming the field) an unknown path or one with fewer
    than 2 waypoints, an unknown recipe version or one :func:`runnable_errors` refuses, and a
    plan the planner refuses. A key used for another request is a :class:`ConflictError`.
    CPU-bound (it plans the path): call it off the event loop.
    """
    require(actor, WRITE_ROLES)
    _check_request(request)
    key = _check_key(idempotency_key)
    digest = request_hash(actor, request)
    if key is not None:
        existing = _by_key(session, key)
        if existing is not None:
            return _replay(existing, key, digest), True
    path = _runnable_path(session, request.path_id)
    version = _runnable_version(session, request.recipe_version_id)
    options = asdict(request.plan)
    traj = paths.summarize(session, actor, path.id, recipe_version_id=version.id, **options)
    snapshot = [[w.x, w.y, w.z, w.rx, w.ry, w.rz] for w in path.waypoints]
    now = utcnow()
    try:
        # Everything the create writes sits inside the savepoint, so a key taken meanwhile by a
        # concurrent request undoes all of it. (pysqlite opens no transaction before the first
        # write: there the savepoint is the transaction, and releasing it commits the lot.)
        with session.begin_nested():
            checked = _parameters(version)
            lock_version(session, actor, version)
            if _parameters(version) != checked:
                # lock_version re-read the row under its lock: an edit committed after the
                # checks above, which they did not see.
                raise ConflictError(
                    f"recipe version {version.id} was changed meanwhile: retry the request"
                )
            job = Job(
                path_id=path.id,
                path_version=path.version,
                waypoints=snapshot,
                plan_options=options,
                plan_summary=_summary(traj),
                cell=request.cell,
                created_by_id=actor.id,
                recipe_version_id=version.id,
                state="draft",
                reason=_by(actor, "draft"),
                mes_reference=request.mes_reference,
                idempotency_key=key,
                request_hash=digest,
                created_at=now,
            )
            session.add(job)
            _record(job, None, "draft", _by(actor, "draft"), now)
            session.flush()
            audit(
                session,
                actor,
                "job.create",
                OBJECT_TYPE,
                job.id,
                None,
                {
                    **_state(job),
                    "path_id": job.path_id,
                    "path_version": job.path_version,
                    "recipe_version_id": job.recipe_version_id,
                    "mes_reference": job.mes_reference,
                    "cell": job.cell,
                    "idempotency_key": key,
                },
            )
            session.flush()
    except IntegrityError:
        existing = None if key is None else _by_key(session, key)
        if existing is None:
            # Not the key: the path or recipe version went away between the checks and the
            # insert (a foreign key).
            raise ConflictError(
                "the path or the recipe version changed meanwhile: retry the request"
            ) from None
        return _replay(existing, cast("str", key), digest), True
    return job, False


def release_job(session: Session, actor: User, job_id: int) -> Job:
    """``draft`` → ``ready``, if the recipe version still passes the cell's current limits.

    The job keeps running its snapshot; if the path has been edited since, the transition's
    reason says so.
    """
    require(actor, WRITE_ROLES)
    job = _get(session, job_id)
    if job.state != "draft":
        raise ConflictError(f"job {job.id} is {job.state}: only a draft job can be released")
    version = session.get(RecipeVersion, job.recipe_version_id)
    assert version is not None  # a foreign key
    errors = runnable_errors(session, version)
    if errors:
        raise ConflictError(
            f"job {job.id} cannot be released: {_may_not_run(version)}: "
            + "; ".join(dict.fromkeys(msg for _loc, msg in errors))
        )
    reason = _by(actor, "ready")
    path = session.get(TaughtPath, job.path_id)
    if path is not None and path.version != job.path_version:
        reason += (
            f"; path {path.id} is now at version {path.version}, "
            f"the job runs its snapshot of version {job.path_version}"
        )
    before = _state(job)
    transition(session, actor, job, "ready", reason)
    audit(session, actor, "job.release", OBJECT_TYPE, job.id, before, _state(job))
    return job


def cancel_job(session: Session, actor: User, job_id: int, reason: str | None = None) -> Job:
    """``draft`` or ``ready`` → ``cancelled``; any other state is a :class:`ConflictError`."""
    require(actor, WRITE_ROLES)
    job = _get(session, job_id)
    if reason is not None and (
        not isinstance(reason, str)
        or not reason.strip()
        or len(reason) > MAX_REASON_CHARS
        or "\x00" in reason
    ):
        raise _error(("reason",), f"reason: 1 to {MAX_REASON_CHARS} characters, not blank, no NUL")
    if job.state not in CANCELLABLE_STATES:
        raise ConflictError(
            f"job {job.id} is {job.state}: only a draft or ready job can be cancelled"
        )
    text = _by(actor, "cancelled") + ("" if reason is None else f": {reason.strip()}")
    before = _state(job)
    transition(session, actor, job, "cancelled", text)
    audit(session, actor, "job.cancel", OBJECT_TYPE, job.id, before, _state(job))
    return job
