"""leaderboard cells grouped as the ablation tables are: a twin by the dataset it stands for

Until now every twin of a catalogue family was one dataset (``synthetic_short``), so the
leaderboard averaged a campus walk with a forest drive. Cells are rebuilt from the stored
results, each run under ``service.palette.dataset_group`` (e.g. ``hilti_2022 twin``).

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

_REBUILD = (
    "INSERT INTO leaderboard_cells (metric, config_key, dataset, pipeline, total, count) "
    "SELECT m.name, r.config_key, {group}, MIN(r.pipeline), SUM(m.value), COUNT(*) "
    "FROM metrics m JOIN runs r ON r.id = m.run_id {join}"
    "WHERE r.state = 'done' AND m.value IS NOT NULL "
    "GROUP BY m.name, r.config_key, {group}"
)


def upgrade() -> None:
    from service.palette import dataset_group

    connection = op.get_bind()
    # a few hundred distinct sequences at most: grouped here, joined in SQL
    pairs = connection.execute(sa.text("SELECT DISTINCT sequence, dataset FROM runs")).all()
    groups = sa.table("sequence_groups", sa.column("sequence", sa.String), sa.column("dataset", sa.String),
                      sa.column("grp", sa.String))
    op.create_table("sequence_groups", sa.Column("sequence", sa.String(200)), sa.Column("dataset", sa.String(100)),
                    sa.Column("grp", sa.String(100)))
    if pairs:
        op.bulk_insert(groups, [{"sequence": s, "dataset": d, "grp": dataset_group(s, d)} for s, d in pairs])
    op.execute("DELETE FROM leaderboard_cells")
    op.execute(_REBUILD.format(group="g.grp", join="JOIN sequence_groups g ON g.sequence = r.sequence "
                                                     "AND g.dataset = r.dataset "))
    op.drop_table("sequence_groups")


def downgrade() -> None:
    op.execute("DELETE FROM leaderboard_cells")
    op.execute(_REBUILD.format(group="r.dataset", join=""))
