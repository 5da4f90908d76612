"""View routing_edges: every map's edges as pgRouting reads them.

``routing_edges`` has one row per edge row: ``map_id``, ``id`` (the learner's stable edge id),
``source`` and ``target`` (node indices, ``nodes.idx``), and ``cost`` / ``reverse_cost``, a
hop's planning cost -ln(0.9) in each direction the edge was experienced (experience > 0) and
-1, pgRouting's "no edge this way", in each direction it was not. One map is one WHERE clause:

    SELECT id, source, target, cost, reverse_cost FROM routing_edges WHERE map_id = 7

0.9 is the planner's default gamma (tgng.planner.GAMMA), written out here so that this revision
never changes; 0.10536051565782628 is -ln(0.9) to the last bit (as Python's -math.log(0.9) and
PostgreSQL's -ln(0.9::float8) give it), written as a literal because SQLite's ln() exists only
when SQLite is built with its math functions. The view is made on both backends, so the same
SQL reads a map on either; pgRouting itself is PostgreSQL's (CREATE EXTENSION pgrouting), not
needed by the view. Autogenerate (alembic check) compares tables only, so the view is no drift.

A later migration that changes a column the view reads (source, target, exp_forward,
exp_backward, map_id, id) must drop the view first and create it again after: PostgreSQL
refuses to change the type of a column a view uses, and on SQLite a batch copy of ``edges``
fails while a view names the table.

Revision ID: b61509b5f088
Revises: 7d1e2b4c9a31
Create Date: 2026-12-15 20:10:00
"""

from collections.abc import Sequence

from alembic import op

revision: str = "b61509b5f088"
down_revision: str | None = "7d1e2b4c9a31"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# -ln(0.9), the cost of one hop with the planner's default gamma.
HOP_COST = "0.10536051565782628"

CREATE_VIEW = f"""\
CREATE VIEW routing_edges AS
SELECT map_id, id, source, target,
       CASE WHEN exp_forward > 0 THEN CAST({HOP_COST} AS DOUBLE PRECISION)
            ELSE CAST(-1 AS DOUBLE PRECISION) END AS cost,
       CASE WHEN exp_backward > 0 THEN CAST({HOP_COST} AS DOUBLE PRECISION)
            ELSE CAST(-1 AS DOUBLE PRECISION) END AS reverse_cost
FROM edges"""

COMMENT = (
    "COMMENT ON VIEW routing_edges IS 'Edges of every map for pgRouting: "
    "SELECT id, source, target, cost, reverse_cost FROM routing_edges WHERE map_id = N. "
    "Nodes are nodes.idx; cost = -ln(0.9) per hop where experienced, -1 where not.'"
)


def upgrade() -> None:
    op.execute(CREATE_VIEW)
    if op.get_context().dialect.name == "postgresql":
        op.execute(COMMENT)


def downgrade() -> None:
    op.execute("DROP VIEW routing_edges")
