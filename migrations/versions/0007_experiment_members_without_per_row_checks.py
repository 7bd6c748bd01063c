"""experiment_runs without foreign keys: a submission's members are checked by the join that makes them

PostgreSQL checks a foreign key row by row, with a trigger that locks the referenced row. A
10,000-run submission spent 70% of its member insert in those two triggers (0.19 of 0.26 s; 2.8 of
4.3 s at 100,000 runs: docs/benchmarks.md, issue 20). Members are only ever written by one
``INSERT .. SELECT .. JOIN runs`` in the transaction that creates their experiment
(``service.crud._join_incoming_members``, and its SQLite twin with the ids it just read), so each names an
existing run and experiment by construction, and nothing deletes runs or experiments.

Revision ID: 0007
Revises: 0006
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

#: PostgreSQL's names for the two constraints 0001 created unnamed; SQLite's, reflected, under this convention
FOREIGN_KEYS = {"experiment_id": ("experiments", "experiment_runs_experiment_id_fkey", "CASCADE"),
                "run_id": ("runs", "experiment_runs_run_id_fkey", None)}
SQLITE_NAMES = {"fk": "%(table_name)s_%(column_0_name)s_fkey"}


def upgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":  # SQLite drops a constraint by rebuilding the table
        with op.batch_alter_table("experiment_runs", naming_convention=SQLITE_NAMES) as batch_op:
            for _, name, _ in FOREIGN_KEYS.values():
                batch_op.drop_constraint(name, type_="foreignkey")
    else:
        for _, name, _ in FOREIGN_KEYS.values():
            op.drop_constraint(name, "experiment_runs", type_="foreignkey")


def downgrade() -> None:
    with op.batch_alter_table("experiment_runs") as batch_op:
        for column, (table, name, ondelete) in FOREIGN_KEYS.items():
            batch_op.create_foreign_key(name, table, [column], ["id"], ondelete=ondelete)
