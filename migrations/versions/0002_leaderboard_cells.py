"""leaderboard cells: per (metric, configuration, dataset) sums kept by run completion

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "leaderboard_cells",
        sa.Column("metric", sa.String(length=64), nullable=False),
        sa.Column("config_key", sa.String(length=64), nullable=False),
        sa.Column("dataset", sa.String(length=100), nullable=False),
        sa.Column("pipeline", sa.String(length=32), nullable=False),
        sa.Column("total", sa.Float(), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("metric", "config_key", "dataset"),
    )
    # the runs finished before this revision
    op.execute(
        "INSERT INTO leaderboard_cells (metric, config_key, dataset, pipeline, total, count) "
        "SELECT m.name, r.config_key, r.dataset, MIN(r.pipeline), SUM(m.value), COUNT(*) "
        "FROM metrics m JOIN runs r ON r.id = m.run_id "
        "WHERE r.state = 'done' AND m.value IS NOT NULL "
        "GROUP BY m.name, r.config_key, r.dataset"
    )


def downgrade() -> None:
    op.drop_table("leaderboard_cells")
