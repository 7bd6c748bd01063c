"""experiments.spec_digest: the same spec submitted again is its experiment, not a second one

Revision ID: 0004
Revises: 0003
"""

import hashlib
import json

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("experiments", sa.Column("spec_digest", sa.String(64), nullable=True))
    op.create_index("ix_experiments_spec_digest", "experiments", ["spec_digest"])
    # experiments stored before: the digest of their stored spec, as service.crud.spec_digest computes it
    experiments = sa.table("experiments", sa.column("id", sa.Integer), sa.column("spec", sa.JSON),
                           sa.column("spec_digest", sa.String))
    connection = op.get_bind()
    for row in connection.execute(sa.select(experiments.c.id, experiments.c.spec)).all():
        spec = row.spec if isinstance(row.spec, dict) else json.loads(row.spec)
        digest = hashlib.sha256(json.dumps(spec, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
        connection.execute(experiments.update().where(experiments.c.id == row.id).values(spec_digest=digest))


def downgrade() -> None:
    op.drop_index("ix_experiments_spec_digest", table_name="experiments")
    op.drop_column("experiments", "spec_digest")
