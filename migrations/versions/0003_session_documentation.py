"""session documentation: notes, patient ratings, adverse events and the clinician's sign-off

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 21:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.schema import SchemaItem

import server.db.models

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_UTC = server.db.models.UTCDateTime(timezone=True)


def _common(table: str) -> list[SchemaItem]:
    """The columns and constraints every documentation entry has."""
    return [
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("at", _UTC, nullable=False),
        sa.Column("session_time_s", sa.Float(), nullable=True),
        sa.Column("author", sa.String(length=64), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.id"], name=op.f(f"fk_{table}_session_id_sessions"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f(f"pk_{table}")),
    ]


def upgrade() -> None:
    op.create_table(
        "session_notes",
        *_common("session_notes"),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("text", sa.Text(), nullable=False),
    )
    op.create_table(
        "session_ratings",
        *_common("session_ratings"),
        sa.Column("point", sa.String(length=16), nullable=False),
        sa.Column("comfort_0_to_10", sa.Integer(), nullable=True),
        sa.Column("borg_rpe_6_to_20", sa.Integer(), nullable=True),
    )
    op.create_table(
        "adverse_events",
        *_common("adverse_events"),
        sa.Column("category", sa.String(length=16), nullable=False),
        sa.Column("severity", sa.String(length=16), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
    )
    for table in ("session_notes", "session_ratings", "adverse_events"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.create_index(batch_op.f(f"ix_{table}_session_id"), ["session_id"], unique=False)
    op.create_table(
        "session_sign_offs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("signed_by", sa.String(length=64), nullable=False),
        sa.Column("signed_at", _UTC, nullable=False),
        sa.Column("statement", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.id"], name=op.f("fk_session_sign_offs_session_id_sessions"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_session_sign_offs")),
        sa.UniqueConstraint("session_id", name=op.f("uq_session_sign_offs_session_id")),
    )


def downgrade() -> None:
    op.drop_table("session_sign_offs")
    for table in ("adverse_events", "session_ratings", "session_notes"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_index(batch_op.f(f"ix_{table}_session_id"))
        op.drop_table(table)
