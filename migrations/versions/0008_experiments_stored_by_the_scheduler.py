"""experiments.state, error and runs_digest: a large spec is answered once checked, and its runs stored by the scheduler

Storing 100,000 runs takes PostgreSQL seconds however it is written (docs/benchmarks.md, issue 20), so
a spec above ``LOBENCH_STORE_INLINE_RUNS`` runs is answered when every grid point is checked, as an
experiment ``storing``; the scheduler (``lobench.store``) writes its runs and members and makes it
``stored``, or ``failed`` with the error. ``runs_digest`` (``service.ablation.Grid.runs_digest``) finds
such a spec submitted again without expanding it. Experiments stored before are ``stored``.

Revision ID: 0008
Revises: 0007
"""

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

STATES = ("storing", "stored", "failed")


def upgrade() -> None:
    state = sa.Enum(*STATES, name="experiment_state")
    state.create(op.get_bind(), checkfirst=True)
    with op.batch_alter_table("experiments") as batch_op:
        batch_op.add_column(sa.Column("runs_digest", sa.String(64), nullable=True))
        batch_op.add_column(sa.Column("state", state, nullable=False, server_default="stored"))
        batch_op.add_column(sa.Column("error", sa.Text(), nullable=True))
        batch_op.create_index("ix_experiments_runs_digest", ["runs_digest"])


def downgrade() -> None:
    with op.batch_alter_table("experiments") as batch_op:
        batch_op.drop_index("ix_experiments_runs_digest")
        batch_op.drop_column("error")
        batch_op.drop_column("state")
        batch_op.drop_column("runs_digest")
    sa.Enum(name="experiment_state").drop(op.get_bind(), checkfirst=True)
