"""leaderboard cells keyed by scan limit, and grouped as the ablation tables are (a twin by the
dataset it stands for)

Until now every twin of a catalogue family was one dataset (``synthetic_short``), so the
leaderboard averaged a campus walk with a forest drive, and a cell summed runs of different scan
limits (the same sequence counted once per limit). Cells are rebuilt from the stored results, each
run under ``service.palette.dataset_group`` (e.g. ``hilti_2022 twin``) and its scan limit.

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def _create_cells(keyed_by_scans: bool) -> None:
    columns = [
        sa.Column("metric", sa.String(length=64), nullable=False),
        sa.Column("config_key", sa.String(length=64), nullable=False),
        sa.Column("dataset", sa.String(length=100), nullable=False),
        *([sa.Column("scans", sa.Integer(), nullable=False)] if keyed_by_scans else []),
        sa.Column("pipeline", sa.String(length=32), nullable=False),
        sa.Column("total", sa.Float(), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
    ]
    key = ("metric", "config_key", "dataset", "scans") if keyed_by_scans else ("metric", "config_key", "dataset")
    op.create_table("leaderboard_cells", *columns, sa.PrimaryKeyConstraint(*key))


def upgrade() -> None:
    from service.palette import dataset_group

    connection = op.get_bind()
    op.drop_table("leaderboard_cells")
    _create_cells(keyed_by_scans=True)
    # a few hundred distinct sequences at most: grouped here, joined in SQL
    pairs = connection.execute(sa.text("SELECT DISTINCT sequence, dataset FROM runs")).all()
    op.create_table("sequence_groups", sa.Column("sequence", sa.String(200)), sa.Column("dataset", sa.String(100)),
                    sa.Column("grp", sa.String(100)))
    groups = sa.table("sequence_groups", sa.column("sequence", sa.String), sa.column("dataset", sa.String),
                      sa.column("grp", sa.String))
    if pairs:
        op.bulk_insert(groups, [{"sequence": s, "dataset": d, "grp": dataset_group(s, d)} for s, d in pairs])
    op.execute(
        "INSERT INTO leaderboard_cells (metric, config_key, dataset, scans, pipeline, total, count) "
        "SELECT m.name, r.config_key, g.grp, r.scans, MIN(r.pipeline), SUM(m.value), COUNT(*) "
        "FROM metrics m JOIN runs r ON r.id = m.run_id "
        "JOIN sequence_groups g ON g.sequence = r.sequence AND g.dataset = r.dataset "
        "WHERE r.state = 'done' AND m.value IS NOT NULL "
        "GROUP BY m.name, r.config_key, g.grp, r.scans")
    op.drop_table("sequence_groups")


def downgrade() -> None:
    op.drop_table("leaderboard_cells")
    _create_cells(keyed_by_scans=False)
    op.execute(
        "INSERT INTO leaderboard_cells (metric, config_key, dataset, pipeline, total, count) "
        "SELECT m.name, r.config_key, r.dataset, MIN(r.pipeline), SUM(m.value), COUNT(*) "
        "FROM metrics m JOIN runs r ON r.id = m.run_id "
        "WHERE r.state = 'done' AND m.value IS NOT NULL "
        "GROUP BY m.name, r.config_key, r.dataset")
