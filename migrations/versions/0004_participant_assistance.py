"""participants: assistance settings ("lower assistance when unsure", assistance profile, swing DF floor)

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15 21:10:00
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
    with op.batch_alter_table("participants") as batch:
        batch.add_column(sa.Column("lower_gain_when_unsure", sa.Boolean(), nullable=False, server_default=sa.false()))
        batch.add_column(sa.Column("unsure_strides", sa.Integer(), nullable=False, server_default=sa.text("3")))
        batch.add_column(
            sa.Column("assistance_profile", sa.String(length=16), nullable=False, server_default="proportional")
        )
        batch.add_column(sa.Column("swing_df_floor_nm", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("participants") as batch:
        for column in ("swing_df_floor_nm", "assistance_profile", "unsure_strides", "lower_gain_when_unsure"):
            batch.drop_column(column)
