"""When a live survey last received a chunk (its expiry: ``Settings.abandon_after_s``).

Surveys receiving at the upgrade count from when they were opened (the column is NULL
and the expiry reads ``COALESCE(last_chunk_at, created_at)``).

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("surveys") as b:
        b.add_column(sa.Column("last_chunk_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("surveys") as b:
        b.drop_column("last_chunk_at")
