"""Live surveys' reads-so-far, and one unresolved alert per (shelf, item) enforced by the
database (a partial unique index, on SQLite and PostgreSQL alike).

Before the index is made, any duplicates an older version let through are folded: the
newest unresolved alert of each (shelf, epc) is kept, the older ones are resolved.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

UNRESOLVED = sa.text("status != 'resolved'")


def upgrade() -> None:
    with op.batch_alter_table("surveys") as b:
        b.add_column(sa.Column("reads_received", sa.Integer, nullable=True))
    op.execute(
        "UPDATE alerts SET status = 'resolved', "
        "resolved_at = COALESCE(resolved_at, created_at), "
        "acked_at = COALESCE(acked_at, created_at) "
        "WHERE status != 'resolved' AND id < (SELECT MAX(a2.id) FROM alerts a2 "
        "WHERE a2.shelf_id = alerts.shelf_id AND a2.epc = alerts.epc "
        "AND a2.status != 'resolved')")
    op.create_index("uq_alerts_unresolved", "alerts", ["shelf_id", "epc"], unique=True,
                    sqlite_where=UNRESOLVED, postgresql_where=UNRESOLVED)


def downgrade() -> None:
    op.drop_index("uq_alerts_unresolved", table_name="alerts")
    with op.batch_alter_table("surveys") as b:
        b.drop_column("reads_received")
