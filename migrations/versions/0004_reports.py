"""What a job's report is judged by besides its telemetry: roughness and height maps.

- ``roughness_measurements``: one roughness sub-measurement a row (µm), by job (deleted with
  it), measuring point (label and place in the table), metric ``Ra`` | ``Rz``, stage
  ``before`` | ``baseline`` | ``after`` and sub-measurement index; unique per job, point,
  metric, stage and index.
- ``height_maps``: the before and after height maps of a job (one each, deleted with it): the
  grid (origin and spacings in mm, nodes along x and y), the heights as a little-endian float64
  matrix and the polishing time the MRR uses (NULL: the job's polish-phase duration).

Revision ID: 0004
Revises: 0003
Create Date: 2027-01-10 10:00:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "roughness_measurements",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("point", sa.String(length=64), nullable=False),
        sa.Column("point_order", sa.Integer(), nullable=False),
        sa.Column("metric", sa.String(length=8), nullable=False),
        sa.Column("stage", sa.String(length=16), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("value_um", sa.Float(), nullable=False),
        sa.CheckConstraint("metric IN ('Ra', 'Rz')", name=op.f("ck_roughness_measurements_metric")),
        sa.CheckConstraint(
            "stage IN ('before', 'baseline', 'after')",
            name=op.f("ck_roughness_measurements_stage"),
        ),
        sa.CheckConstraint('"index" >= 0', name=op.f("ck_roughness_measurements_index")),
        sa.CheckConstraint("point_order >= 0", name=op.f("ck_roughness_measurements_point_order")),
        sa.CheckConstraint("value_um >= 0", name=op.f("ck_roughness_measurements_value_um")),
        sa.ForeignKeyConstraint(
            ["job_id"],
            ["jobs.id"],
            name=op.f("fk_roughness_measurements_job_id_jobs"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_roughness_measurements")),
        sa.UniqueConstraint(
            "job_id",
            "point",
            "metric",
            "stage",
            "index",
            name=op.f("uq_roughness_measurements_job_id_point_metric_stage_index"),
        ),
    )
    op.create_table(
        "height_maps",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("stage", sa.String(length=8), nullable=False),
        sa.Column("filename", sa.String(length=255), nullable=False),
        sa.Column("x0_mm", sa.Float(), nullable=False),
        sa.Column("y0_mm", sa.Float(), nullable=False),
        sa.Column("dx_mm", sa.Float(), nullable=False),
        sa.Column("dy_mm", sa.Float(), nullable=False),
        sa.Column("nx", sa.Integer(), nullable=False),
        sa.Column("ny", sa.Integer(), nullable=False),
        sa.Column("z", sa.LargeBinary(), nullable=False),
        sa.Column("time_s", sa.Float(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("stage IN ('before', 'after')", name=op.f("ck_height_maps_stage")),
        sa.CheckConstraint("nx >= 2", name=op.f("ck_height_maps_nx")),
        sa.CheckConstraint("ny >= 2", name=op.f("ck_height_maps_ny")),
        sa.CheckConstraint("dx_mm > 0", name=op.f("ck_height_maps_dx_mm")),
        sa.CheckConstraint("dy_mm > 0", name=op.f("ck_height_maps_dy_mm")),
        sa.CheckConstraint("time_s IS NULL OR time_s > 0", name=op.f("ck_height_maps_time_s")),
        sa.ForeignKeyConstraint(
            ["job_id"],
            ["jobs.id"],
            name=op.f("fk_height_maps_job_id_jobs"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_height_maps")),
        sa.UniqueConstraint("job_id", "stage", name=op.f("uq_height_maps_job_id_stage")),
    )


def downgrade() -> None:
    op.drop_table("height_maps")
    op.drop_table("roughness_measurements")
