"""The service's tables as SQLAlchemy 2 typed models.

The schema is created and changed only by the Alembic migrations under ``migrations/``; a test
checks that the migrated database equals these models. Poses are in the robot base frame, in
millimetres and a rotation vector in radians (the UR pendant's convention). Timestamps are
timezone-aware UTC.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    DateTime,
    Dialect,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

ROLES = ("operator", "engineer", "admin", "mes")
MESH_FORMATS = ("stl", "obj", "ply")
MESH_UNITS = ("mm", "m")
WAYPOINT_SOURCES = ("hand_guided", "clicked", "typed", "imported")
JOB_STATES = (
    "draft",
    "ready",
    "running",
    "done",
    "stopped",
    "failed",
    "interrupted",
    "cancelled",
)

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC timestamp on every backend (SQLite stores no offset)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value.isoformat()}: timestamps must be aware")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UTCDateTime(), dict[str, Any]: JSON()}  # noqa: RUF012


def _created() -> Mapped[datetime]:
    return mapped_column(UTCDateTime(), default=utcnow)


class User(Base):
    __tablename__ = "users"
    __table_args__ = (CheckConstraint(_in("role", ROLES), name="role"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[datetime] = _created()

    tokens: Mapped[list[ApiToken]] = relationship(
        back_populates="user", cascade="all, delete-orphan", passive_deletes=True
    )


class ApiToken(Base):
    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(128))
    token_hash: Mapped[str] = mapped_column(String(128), unique=True)
    # Space-separated scope names.
    scopes: Mapped[str] = mapped_column(Text, default="")
    expires_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]
    created_at: Mapped[datetime] = _created()
    last_used_at: Mapped[datetime | None]

    user: Mapped[User] = relationship(back_populates="tokens")


class Workpiece(Base):
    """An uploaded mesh and where it sits in the base frame (mm, rotation vector in rad)."""

    __tablename__ = "workpieces"
    __table_args__ = (
        CheckConstraint(_in("format", MESH_FORMATS), name="format"),
        CheckConstraint(_in("units", MESH_UNITS), name="units"),
        CheckConstraint("size_bytes >= 0", name="size_bytes"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(255))
    # Hex SHA-256 of the mesh file's bytes: the file is stored once under this name, however
    # many workpieces (poses of the same part) refer to it.
    mesh_sha256: Mapped[str] = mapped_column(String(64), index=True)
    original_filename: Mapped[str] = mapped_column(String(255))
    format: Mapped[str] = mapped_column(String(8))
    units: Mapped[str] = mapped_column(String(4))
    size_bytes: Mapped[int] = mapped_column(Integer)
    pose_x_mm: Mapped[float] = mapped_column(Float, default=0.0)
    pose_y_mm: Mapped[float] = mapped_column(Float, default=0.0)
    pose_z_mm: Mapped[float] = mapped_column(Float, default=0.0)
    pose_rx_rad: Mapped[float] = mapped_column(Float, default=0.0)
    pose_ry_rad: Mapped[float] = mapped_column(Float, default=0.0)
    pose_rz_rad: Mapped[float] = mapped_column(Float, default=0.0)
    n_vertices: Mapped[int] = mapped_column(Integer, default=0)
    n_faces: Mapped[int] = mapped_column(Integer, default=0)
    watertight: Mapped[bool] = mapped_column(Boolean, default=False)
    # Axis-aligned bounds in the mesh's own frame, mm: [[xmin, ymin, zmin], [xmax, ymax, zmax]].
    bounds_mm: Mapped[list[list[float]] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = _created()
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)
    version: Mapped[int] = mapped_column(Integer, default=1)

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012


class TaughtPath(Base):
    """A taught path; ``version`` increments on every change (optimistic concurrency)."""

    __tablename__ = "paths"
    __table_args__ = (CheckConstraint("version >= 1", name="version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(255))
    workpiece_id: Mapped[int | None] = mapped_column(
        ForeignKey("workpieces.id", ondelete="SET NULL"), index=True
    )
    created_at: Mapped[datetime] = _created()
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)
    version: Mapped[int] = mapped_column(Integer, default=1)

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012

    waypoints: Mapped[list[Waypoint]] = relationship(
        back_populates="path",
        order_by="Waypoint.index",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )


class Waypoint(Base):
    """One taught TCP pose of a path: mm and a rotation vector in rad, base frame."""

    __tablename__ = "waypoints"
    __table_args__ = (
        UniqueConstraint("path_id", "index"),
        CheckConstraint('"index" >= 0', name="index"),
        CheckConstraint(_in("source", WAYPOINT_SOURCES), name="source"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    path_id: Mapped[int] = mapped_column(ForeignKey("paths.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    rx: Mapped[float] = mapped_column(Float)
    ry: Mapped[float] = mapped_column(Float)
    rz: Mapped[float] = mapped_column(Float)
    source: Mapped[str] = mapped_column(String(16))

    path: Mapped[TaughtPath] = relationship(back_populates="waypoints")


class Recipe(Base):
    __tablename__ = "recipes"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(255), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = _created()

    versions: Mapped[list[RecipeVersion]] = relationship(
        back_populates="recipe", order_by="RecipeVersion.version"
    )


class RecipeVersion(Base):
    """The process parameters of one recipe version; ``locked`` once a job has used it."""

    __tablename__ = "recipe_versions"
    __table_args__ = (
        UniqueConstraint("recipe_id", "version"),
        CheckConstraint("version >= 1", name="version"),
        CheckConstraint("passes >= 1", name="passes"),
        CheckConstraint("v_max_mm_per_s IS NULL OR duration_s IS NULL", name="speed_or_duration"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    recipe_id: Mapped[int] = mapped_column(ForeignKey("recipes.id"))
    version: Mapped[int] = mapped_column(Integer)
    force_n: Mapped[float] = mapped_column(Float)
    v_max_mm_per_s: Mapped[float | None] = mapped_column(Float)
    duration_s: Mapped[float | None] = mapped_column(Float)
    t_acc_s: Mapped[float] = mapped_column(Float)
    t_dec_s: Mapped[float] = mapped_column(Float)
    abrasive_grit: Mapped[int] = mapped_column(Integer)
    air_pressure_bar: Mapped[float] = mapped_column(Float)
    tool_speed_rpm: Mapped[float] = mapped_column(Float)
    controller: Mapped[str] = mapped_column(String(64))
    controller_gains: Mapped[dict[str, Any]] = mapped_column(JSON)
    ke_nominal_n_per_m: Mapped[float] = mapped_column(Float)
    approach_speed_mm_per_s: Mapped[float] = mapped_column(Float)
    contact_threshold_n: Mapped[float] = mapped_column(Float)
    force_ramp_s: Mapped[float] = mapped_column(Float)
    retract_mm: Mapped[float] = mapped_column(Float)
    passes: Mapped[int] = mapped_column(Integer, default=1)
    locked: Mapped[bool] = mapped_column(Boolean, default=False)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id"))
    created_at: Mapped[datetime] = _created()

    recipe: Mapped[Recipe] = relationship(back_populates="versions")


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (CheckConstraint(_in("state", JOB_STATES), name="state"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    path_id: Mapped[int] = mapped_column(ForeignKey("paths.id"), index=True)
    # The path as the job was created: later edits of the path do not change what it runs.
    path_version: Mapped[int] = mapped_column(Integer)
    # [[x, y, z, rx, ry, rz], ...] in mm and rad, base frame.
    waypoints: Mapped[list[list[float]]] = mapped_column(JSON)
    # Planner options (fit, degree, timing, spin, rate_hz) the job is planned with.
    plan_options: Mapped[dict[str, Any]] = mapped_column(JSON)
    # The plan's summary when the job was validated: length_mm, duration_s, samples, warnings.
    plan_summary: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    cell: Mapped[str] = mapped_column(String(64), default="sim", index=True)
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id"))
    recipe_version_id: Mapped[int] = mapped_column(ForeignKey("recipe_versions.id"), index=True)
    state: Mapped[str] = mapped_column(String(16), default="draft", index=True)
    phase: Mapped[str | None] = mapped_column(String(32))
    reason: Mapped[str | None] = mapped_column(Text)
    mes_reference: Mapped[str | None] = mapped_column(String(255), index=True)
    idempotency_key: Mapped[str | None] = mapped_column(String(255), unique=True)
    # Hash of the request that created the job: a replayed key with another body is refused.
    request_hash: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = _created()
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSON)

    transitions: Mapped[list[JobTransition]] = relationship(
        back_populates="job",
        order_by="JobTransition.id",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )


class JobTransition(Base):
    __tablename__ = "job_transitions"
    __table_args__ = (
        CheckConstraint(
            f"from_state IS NULL OR {_in('from_state', JOB_STATES)}", name="from_state"
        ),
        CheckConstraint(_in("to_state", JOB_STATES), name="to_state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    from_state: Mapped[str | None] = mapped_column(String(16))
    to_state: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str | None] = mapped_column(Text)
    at: Mapped[datetime] = _created()

    job: Mapped[Job] = relationship(back_populates="transitions")


class WebSession(Base):
    """A browser login: the cookie carries a random id, only its SHA-256 is stored.

    Server-side so that logging out (or an admin deactivating the user) revokes a cookie
    someone copied; the signed cookie alone could not be revoked before it expires.
    """

    __tablename__ = "web_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    session_hash: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = _created()
    expires_at: Mapped[datetime]
    last_seen_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]


class CellLimits(Base):
    """The engineer's limits every recipe is validated against, and the cell model used by the
    stability check. One row (id 1); ``version`` for optimistic concurrency."""

    __tablename__ = "cell_limits"
    __table_args__ = (CheckConstraint("id = 1", name="single_row"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    max_force_n: Mapped[float] = mapped_column(Float, default=100.0)
    max_speed_mm_per_s: Mapped[float] = mapped_column(Float, default=250.0)
    max_approach_speed_mm_per_s: Mapped[float] = mapped_column(Float, default=50.0)
    max_tool_speed_rpm: Mapped[float] = mapped_column(Float, default=12000.0)
    max_air_pressure_bar: Mapped[float] = mapped_column(Float, default=7.0)
    max_passes: Mapped[int] = mapped_column(Integer, default=20)
    max_retract_mm: Mapped[float] = mapped_column(Float, default=200.0)
    control_rate_hz: Mapped[float] = mapped_column(Float, default=500.0)
    servo_delay_s: Mapped[float] = mapped_column(Float, default=0.024)
    servo_lag_s: Mapped[float] = mapped_column(Float, default=0.010)
    # The stability check covers K_e from min_factor to max_factor times the recipe's nominal.
    ke_min_factor: Mapped[float] = mapped_column(Float, default=0.5)
    ke_max_factor: Mapped[float] = mapped_column(Float, default=2.0)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)
    version: Mapped[int] = mapped_column(Integer, default=1)

    __mapper_args__ = {"version_id_col": version}  # noqa: RUF012


class AuditLog(Base):
    """Append-only: the migration installs triggers that refuse UPDATE and DELETE."""

    __tablename__ = "audit_log"
    __table_args__ = (Index(None, "object_type", "object_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    actor_id: Mapped[int | None] = mapped_column(ForeignKey("users.id"), index=True)
    action: Mapped[str] = mapped_column(String(64))
    object_type: Mapped[str] = mapped_column(String(64))
    object_id: Mapped[str | None] = mapped_column(String(64))
    before: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    after: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class TelemetryChunk(Base):
    """About 0.2 s of a job's per-tick telemetry, as the worker's writer committed it.

    ``data`` is an ``n × len(columns)`` little-endian float64 matrix (row-major); ``columns``
    names its columns, comma-separated (see :mod:`app.worker.telemetry`). ``seq`` counts the
    job's chunks from 0; ``t0_s`` and ``t1_s`` are the first and last tick's time, s.
    """

    __tablename__ = "telemetry_chunks"
    __table_args__ = (
        UniqueConstraint("job_id", "seq"),
        CheckConstraint("seq >= 0", name="seq"),
        CheckConstraint("n >= 1", name="n"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    t0_s: Mapped[float] = mapped_column(Float)
    t1_s: Mapped[float] = mapped_column(Float)
    n: Mapped[int] = mapped_column(Integer)
    columns: Mapped[str] = mapped_column(Text)
    data: Mapped[bytes] = mapped_column(LargeBinary)


#: Roughness metrics and measuring stages (:mod:`core.roughness`); height maps have two stages.
ROUGHNESS_METRICS = ("Ra", "Rz")
ROUGHNESS_STAGES = ("before", "baseline", "after")
HEIGHT_MAP_STAGES = ("before", "after")


class RoughnessMeasurement(Base):
    """One roughness sub-measurement of a job's part, µm (:mod:`app.services.reports`).

    ``point`` is the measuring point's label and ``point_order`` its place in the table (the
    order the points were given in); ``index`` is the sub-measurement, the same location and
    scan in every stage of a point and metric (the pairing of the paired t-test).
    """

    __tablename__ = "roughness_measurements"
    __table_args__ = (
        UniqueConstraint("job_id", "point", "metric", "stage", "index"),
        CheckConstraint(_in("metric", ROUGHNESS_METRICS), name="metric"),
        CheckConstraint(_in("stage", ROUGHNESS_STAGES), name="stage"),
        CheckConstraint('"index" >= 0', name="index"),
        CheckConstraint("point_order >= 0", name="point_order"),
        CheckConstraint("value_um >= 0", name="value_um"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    point: Mapped[str] = mapped_column(String(64))
    point_order: Mapped[int] = mapped_column(Integer)
    metric: Mapped[str] = mapped_column(String(8))
    stage: Mapped[str] = mapped_column(String(16))
    index: Mapped[int] = mapped_column(Integer)
    value_um: Mapped[float] = mapped_column(Float)


class JobHeightMap(Base):
    """A height map of a job's part, before or after polishing (:mod:`app.formats.roughness_csv`).

    ``z`` is the ``ny × nx`` matrix of heights in mm as little-endian float64, row-major
    (``z[j, i]`` at ``(x0 + i·dx, y0 + j·dy)``). ``time_s`` is the polishing time the MRR is
    computed with, s, the same on both maps of a job; None: the job's polish-phase duration
    from its telemetry.
    """

    __tablename__ = "height_maps"
    __table_args__ = (
        UniqueConstraint("job_id", "stage"),
        CheckConstraint(_in("stage", HEIGHT_MAP_STAGES), name="stage"),
        CheckConstraint("nx >= 2", name="nx"),
        CheckConstraint("ny >= 2", name="ny"),
        CheckConstraint("dx_mm > 0", name="dx_mm"),
        CheckConstraint("dy_mm > 0", name="dy_mm"),
        CheckConstraint("time_s IS NULL OR time_s > 0", name="time_s"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    stage: Mapped[str] = mapped_column(String(8))
    filename: Mapped[str] = mapped_column(String(255), default="")
    x0_mm: Mapped[float] = mapped_column(Float)
    y0_mm: Mapped[float] = mapped_column(Float)
    dx_mm: Mapped[float] = mapped_column(Float)
    dy_mm: Mapped[float] = mapped_column(Float)
    nx: Mapped[int] = mapped_column(Integer)
    ny: Mapped[int] = mapped_column(Integer)
    z: Mapped[bytes] = mapped_column(LargeBinary)
    time_s: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = _created()
