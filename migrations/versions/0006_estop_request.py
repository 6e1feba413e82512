"""events: an e-stop's request_id (its resends are one e-stop) and the time the operator tapped it

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-23 15:50:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import server.db.models

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("events") as batch:
        batch.add_column(sa.Column("request_id", sa.String(length=64), nullable=True))
        batch.add_column(sa.Column("tapped_at", server.db.models.UTCDateTime(timezone=True), nullable=True))
        batch.create_index("ix_events_session_request", ["session_id", "request_id"], unique=True)


def downgrade() -> None:
    with op.batch_alter_table("events") as batch:
        batch.drop_index("ix_events_session_request")
        batch.drop_column("tapped_at")
        batch.drop_column("request_id")
