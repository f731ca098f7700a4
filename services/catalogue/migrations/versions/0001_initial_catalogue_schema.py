"""initial catalogue schema

Revision ID: 0001
Revises: (none)
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "catalogue_media",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("slug", sa.String(length=64), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("description", sa.Text(), nullable=True),
        sa.Column("coefficients", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_catalogue_media")),
        sa.UniqueConstraint("slug", name=op.f("uq_catalogue_media_slug")),
    )
    op.create_table(
        "catalogue_aliases",
        sa.Column("medium_id", sa.Integer(), nullable=False),
        sa.Column("channel", sa.String(length=1), nullable=False),
        sa.Column("name", sa.String(length=32), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["medium_id"],
            ["catalogue_media.id"],
            name=op.f("fk_catalogue_aliases_medium_id_catalogue_media"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("medium_id", "channel", "name", name=op.f("pk_catalogue_aliases")),
    )
    op.create_table(
        "catalogue_measurements",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("medium_id", sa.Integer(), nullable=False),
        sa.Column("campaign", sa.String(length=200), nullable=True),
        sa.Column("rig_id", sa.String(length=100), nullable=True),
        sa.Column("frame_set_id", sa.String(length=200), nullable=True),
        sa.Column("frame_sha256", sa.JSON(), nullable=False),
        sa.Column("calibration", sa.JSON(), nullable=True),
        sa.Column("calibration_sha256", sa.String(length=64), nullable=True),
        sa.Column("algorithm_version", sa.String(length=64), nullable=True),
        sa.Column("method", sa.String(length=32), nullable=True),
        sa.Column("parameters", sa.JSON(), nullable=False),
        sa.Column("quality_flags", sa.JSON(), nullable=False),
        sa.Column("diagnostics", sa.JSON(), nullable=False),
        sa.Column("result_key", sa.String(length=64), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["medium_id"],
            ["catalogue_media.id"],
            name=op.f("fk_catalogue_measurements_medium_id_catalogue_media"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_catalogue_measurements")),
    )
    with op.batch_alter_table("catalogue_measurements", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_catalogue_measurements_campaign"), ["campaign"], unique=False)
        batch_op.create_index(batch_op.f("ix_catalogue_measurements_medium_id"), ["medium_id"], unique=False)
        batch_op.create_index(
            "ix_catalogue_measurements_medium_result", ["medium_id", "result_key"], unique=False
        )
        batch_op.create_index(batch_op.f("ix_catalogue_measurements_rig_id"), ["rig_id"], unique=False)

    op.create_table(
        "catalogue_medium_tags",
        sa.Column("medium_id", sa.Integer(), nullable=False),
        sa.Column("tag", sa.String(length=40), nullable=False),
        sa.ForeignKeyConstraint(
            ["medium_id"],
            ["catalogue_media.id"],
            name=op.f("fk_catalogue_medium_tags_medium_id_catalogue_media"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("medium_id", "tag", name=op.f("pk_catalogue_medium_tags")),
    )
    with op.batch_alter_table("catalogue_medium_tags", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_catalogue_medium_tags_tag"), ["tag"], unique=False)

    op.create_table(
        "catalogue_phase_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("medium_id", sa.Integer(), nullable=False),
        sa.Column("channel", sa.String(length=1), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("retracted_reason", sa.Text(), nullable=True),
        sa.Column("content_sha256", sa.String(length=64), nullable=False),
        sa.Column("theta", sa.JSON(), nullable=False),
        sa.Column("values", sa.JSON(), nullable=False),
        sa.Column("sigma", sa.JSON(), nullable=True),
        sa.Column("measured", sa.JSON(), nullable=True),
        sa.Column("g", sa.Float(), nullable=False),
        sa.Column("fits", sa.JSON(), nullable=False),
        sa.Column("n_points", sa.Integer(), nullable=False),
        sa.Column("theta_measured_min", sa.Float(), nullable=True),
        sa.Column("theta_measured_max", sa.Float(), nullable=True),
        sa.Column("parent_version", sa.Integer(), nullable=True),
        sa.Column("measurement_id", sa.Integer(), nullable=True),
        sa.Column("provenance", sa.JSON(), nullable=True),
        sa.Column("preview_image_key", sa.String(length=1024), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("published_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("retracted_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["measurement_id"],
            ["catalogue_measurements.id"],
            name=op.f("fk_catalogue_phase_versions_measurement_id_catalogue_measurements"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["medium_id"],
            ["catalogue_media.id"],
            name=op.f("fk_catalogue_phase_versions_medium_id_catalogue_media"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_catalogue_phase_versions")),
        sa.UniqueConstraint(
            "medium_id", "channel", "content_sha256", name="uq_catalogue_phase_versions_content"
        ),
        sa.UniqueConstraint("medium_id", "channel", "version", name="uq_catalogue_phase_versions_number"),
    )
    with op.batch_alter_table("catalogue_phase_versions", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_catalogue_phase_versions_measurement_id"), ["measurement_id"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("catalogue_phase_versions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_catalogue_phase_versions_measurement_id"))

    op.drop_table("catalogue_phase_versions")
    with op.batch_alter_table("catalogue_medium_tags", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_catalogue_medium_tags_tag"))

    op.drop_table("catalogue_medium_tags")
    with op.batch_alter_table("catalogue_measurements", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_catalogue_measurements_rig_id"))
        batch_op.drop_index("ix_catalogue_measurements_medium_result")
        batch_op.drop_index(batch_op.f("ix_catalogue_measurements_medium_id"))
        batch_op.drop_index(batch_op.f("ix_catalogue_measurements_campaign"))

    op.drop_table("catalogue_measurements")
    op.drop_table("catalogue_aliases")
    op.drop_table("catalogue_media")
