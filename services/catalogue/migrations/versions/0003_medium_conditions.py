"""a medium's measurement conditions

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17

``catalogue_media.conditions``: the set fields of the medium's MeasurementConditions (dilution,
temperature_c, base, notes, camera) as JSON; NULL for the media recorded before, and whenever none
are known.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("catalogue_media", sa.Column("conditions", sa.JSON(), nullable=True))


def downgrade() -> None:
    # batch mode: SQLite before 3.35 cannot drop a column in place
    with op.batch_alter_table("catalogue_media") as batch:
        batch.drop_column("conditions")
