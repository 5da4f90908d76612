"""Edges keyed by stable id; the learner's scalars in one JSON column.

Edge rows were keyed by their position in the learner's arrays (``idx``), so removing one edge
renumbered every later one; they are now keyed by the learner's stable edge id (the old
positions are valid ids: creation order, never reused). The scalars of the learner state
(error, previous winner and input, the running mean behind theta="auto", and now the next edge
id) move from six columns into ``maps.learner``, one JSON object.

Revision ID: 7d1e2b4c9a31
Revises: 60fc37588764
Create Date: 2026-12-15 20:40:00
"""

import struct
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "7d1e2b4c9a31"
down_revision: str | None = "60fc37588764"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

def _old_columns() -> tuple[sa.Column, ...]:
    """The six columns of the learner's scalars before this revision (nullable while filled)."""
    return (
        sa.Column("state_version", sa.Integer(), nullable=True),
        sa.Column("error", sa.Double(), nullable=True),
        sa.Column("input_change", sa.Double(), nullable=True),
        sa.Column("n_changes", sa.Double(), nullable=True),
        sa.Column("previous_winner", sa.Integer(), nullable=True),
        sa.Column("previous_input", sa.LargeBinary(), nullable=True),
    )


# The maps table is altered in place (ALTER TABLE ... ADD/DROP COLUMN; SQLite >= 3.35), never
# copied: on SQLite a batch copy drops the old table, and with foreign keys on that deletes
# every node and edge row by cascade.


def _maps(*columns: sa.Column) -> sa.TableClause:
    return sa.table("maps", sa.column("id"), *(sa.column(c.name, c.type) for c in columns))


def upgrade() -> None:
    bind = op.get_bind()
    op.add_column("maps", sa.Column("learner", sa.JSON(), nullable=False, server_default="{}"))
    learner = sa.Column("learner", sa.JSON())
    maps = _maps(*_old_columns(), learner)
    edges = sa.table("edges", sa.column("map_id"), sa.column("idx"))
    next_ids = dict(
        bind.execute(
            sa.select(edges.c.map_id, sa.func.max(edges.c.idx) + 1).group_by(edges.c.map_id)
        ).all()
    )
    for r in bind.execute(sa.select(maps)).all():
        prev = r.previous_input
        value = {
            "version": 2,
            "next_edge_id": int(next_ids.get(r.id, 0)),
            "error": float(r.error),
            "previous_winner": int(r.previous_winner),
            "previous_input": None if prev is None else list(struct.unpack(f"<{len(prev) // 8}d",
                                                                           prev)),
            "input_change": float(r.input_change),
            "n_changes": float(r.n_changes),
        }
        bind.execute(maps.update().where(maps.c.id == r.id).values(learner=value))
    if bind.dialect.name != "sqlite":  # SQLite cannot drop a default without a copy
        op.alter_column("maps", "learner", existing_type=sa.JSON(), server_default=None)
    for column in _old_columns():
        op.drop_column("maps", column.name)
    with op.batch_alter_table("edges") as batch:
        batch.alter_column(
            "idx",
            new_column_name="id",
            existing_type=sa.Integer(),
            type_=sa.BigInteger(),
            existing_nullable=False,
        )


def downgrade() -> None:
    bind = op.get_bind()
    with op.batch_alter_table("edges") as batch:
        batch.alter_column(
            "id", new_column_name="idx", existing_type=sa.BigInteger(), type_=sa.Integer(),
            existing_nullable=False,
        )
    # Positions again: each map's edges renumbered 0, 1, ... in id order (ascending, so a new
    # number is never one still in use).
    edges = sa.table("edges", sa.column("map_id"), sa.column("idx"))
    rows = bind.execute(sa.select(edges.c.map_id, edges.c.idx).order_by(edges.c.map_id,
                                                                       edges.c.idx)).all()
    position: dict[int, int] = {}
    for map_id, idx in rows:
        k = position.get(map_id, 0)
        position[map_id] = k + 1
        if idx != k:
            bind.execute(edges.update().where(edges.c.map_id == map_id, edges.c.idx == idx)
                         .values(idx=k))
    for column in _old_columns():
        op.add_column("maps", column)
    learner = sa.Column("learner", sa.JSON())
    maps = _maps(*_old_columns(), learner)
    for r in bind.execute(sa.select(maps.c.id, maps.c.learner)).all():
        v = r.learner
        prev = v.get("previous_input")
        bind.execute(
            maps.update()
            .where(maps.c.id == r.id)
            .values(
                state_version=1,
                error=v["error"],
                input_change=v["input_change"],
                n_changes=v["n_changes"],
                previous_winner=v["previous_winner"],
                previous_input=None if prev is None else struct.pack(f"<{len(prev)}d", *prev),
            )
        )
    if bind.dialect.name != "sqlite":  # on SQLite they stay nullable: NOT NULL needs a copy
        for column in _old_columns():
            if column.name != "previous_input":
                op.alter_column("maps", column.name, existing_type=column.type, nullable=False)
    op.drop_column("maps", "learner")
