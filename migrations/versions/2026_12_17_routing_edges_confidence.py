"""View routing_edges with the planner's costs: edge confidence and min_share.

The first view (b61509b5f088) gave every experienced direction the same cost, a hop at the
default gamma, -ln(0.9). That is a plan's cost only on a map learned without edge confidence,
and the learner's default has it (tgng.learner.TGNG, ``confidence=3``): eq. 3 propagates
through u -> v with gamma kappa_uv, kappa_uv = min(1, s_uv / s_0)^c, s_uv = exp_uv / max_w
exp_uw the direction's share of its source's largest experience; and with ``min_share`` a
direction below that share of its source's largest is not traversable at all
(tgng.graph.SensorimotorGraph.from_edges). This revision gives each direction the cost the
planner gives it,

    -ln(gamma kappa_uv) = -ln(0.9) + c (ln s_0 - ln min(s_uv, s_0)),

computed in logarithms (a share can be too small for a double), at most -ln(5e-324) = 744.44,
the planner's largest (it bounds kappa below by the least positive float, and 0.9 times that
rounds to it again), and -1 (no edge) where the direction has no experience or a share below
``min_share``. c, s_0 and
``min_share`` are the map's own (``maps.params``), with the values of their time for a map
stored before they existed (tgng.state.ABSENT_PARAMS: 0, 0.7, 0). A shortest path on these
costs is a plan with no constraints: pgRouting's route is /plan's, the same cost (to rounding:
the view sums logarithms, the planner multiplies factors) and hops. Only a route dearer than
708 nats, which /plan answers as unreachable (tgng.planner.MIN_ACTIVATION), pgRouting still
finds; there a hop's factor is a subnormal float to the planner, which the view's logarithms
do not round as it does. So is a share below the least normal double (experience 1e-310 of a
largest 1): the planner's division loses digits there, which can move such a direction's cost
by hundredths of a nat at a confidence below 1 (a share that rounds to 0 the view treats as
the planner does: the dearest hop).

A later migration that changes a column the view reads (of ``edges``, or ``maps.id`` and
``maps.params``) must drop the view first and create it again after, as b61509b5f088 says.

The largest experience per source comes from a grouped subquery joined on (map_id, node): on
PostgreSQL the ``map_id = N`` of a query reaches it through the join, so one map's rows still
read only that map's edges. ``ln()`` is PostgreSQL's, and SQLite's where it is built with its
math functions; the service registers one on its SQLite connections where it is missing
(service.storage.db), so the view reads there in any case.

Revision ID: 9e4f6a2c8d17
Revises: 3c9e5a7f1b20
Create Date: 2026-12-17 11:20:00
"""

from collections.abc import Sequence

from alembic import op

revision: str = "9e4f6a2c8d17"
down_revision: str | None = "3c9e5a7f1b20"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# -ln(0.9), the cost of one hop at the planner's default gamma, to the last bit.
HOP_COST = "0.10536051565782628"
# -ln(5e-324), the largest cost of a hop: the planner bounds kappa below by the least positive
# float, and gamma times it rounds to that float again.
MAX_COST = "744.4400719213812"
# ln(2^-1075): a share exp / top below it is 0 as the planner divides (half the least double,
# rounded to even), and 0^c = 0 gives its least kappa whatever c, so the cost is MAX_COST.
SHARE_ROUNDS_TO_0 = "-745.1332191019412"
# A confidence below it changes no cost (c (ln s_0 - ln s) < 1e-246 nats), and c times a small
# logarithm could round to 0, which PostgreSQL refuses (value out of range: underflow).
TINY_C = "1e-250"
# The value of each parameter for a map stored before it existed (tgng.state.ABSENT_PARAMS).
ABSENT = {"confidence": "0.0", "confidence_share": "0.7", "min_share": "0.0"}


def _param(dialect: str, name: str) -> str:
    """A map's learner parameter ``name`` as a double, its ABSENT value if the map has none."""
    if dialect == "postgresql":
        value = f"CAST(m.params ->> '{name}' AS DOUBLE PRECISION)"
    else:
        value = f"CAST(json_extract(m.params, '$.{name}') AS DOUBLE PRECISION)"
    return f"COALESCE({value}, {ABSENT[name]})"


def _cost(exp: str, top: str) -> str:
    """The cost of the direction with experience ``exp`` from a source whose largest is ``top``.

    In logarithms throughout: a share exp / top, or min_share * top, can be too small for a
    double, which PostgreSQL refuses (value out of range: underflow), and a snapshot may hold
    any finite experience. Each logarithm sits in a CASE branch reached only where its argument
    is > 0 (CASE evaluates its branches in order; AND and OR promise no order).
    """
    log_share = f"(ln({exp}) - ln({top}))"  # ln s_uv <= 0; top >= exp > 0 where it is read
    doubt = f"k.c * (ln(k.s0) - {log_share})"  # -ln(kappa) where s_uv < s_0
    kept = f"""CASE WHEN k.c = 0 THEN CAST({HOP_COST} AS DOUBLE PRECISION)
                   WHEN {log_share} >= ln(k.s0) THEN CAST({HOP_COST} AS DOUBLE PRECISION)
                   WHEN {log_share} <= {SHARE_ROUNDS_TO_0} THEN CAST({MAX_COST} AS DOUBLE PRECISION)
                   WHEN k.c < {TINY_C} THEN CAST({HOP_COST} AS DOUBLE PRECISION)
                   WHEN {HOP_COST} + {doubt} > {MAX_COST} THEN CAST({MAX_COST} AS DOUBLE PRECISION)
                   ELSE {HOP_COST} + {doubt} END"""
    # min_share: the planner's own test, exp >= min_share * top, decides where the two sides
    # are within 1e-9 of each other (directions of integer experience sit on the boundary,
    # where logarithms round either way); there the product is about exp and cannot underflow
    margin = f"({log_share} - ln(k.min_share))"
    return f"""CASE WHEN NOT {exp} > 0 THEN CAST(-1 AS DOUBLE PRECISION)
            WHEN k.min_share = 0 THEN {kept}
            WHEN {margin} > 1e-9 THEN {kept}
            WHEN {margin} < -1e-9 THEN CAST(-1 AS DOUBLE PRECISION)
            WHEN {exp} >= k.min_share * {top} THEN {kept}
            ELSE CAST(-1 AS DOUBLE PRECISION) END"""


# Each node's largest experience among its out-directions (tgng.graph._best).
TOPS = """(SELECT map_id, node, MAX(exp) AS top
           FROM (SELECT map_id, source AS node, exp_forward AS exp FROM edges
                 WHERE exp_forward > 0
                 UNION ALL
                 SELECT map_id, target AS node, exp_backward AS exp FROM edges
                 WHERE exp_backward > 0) directions
           GROUP BY map_id, node)"""


def _create_view(dialect: str) -> str:
    """The view's definition on ``dialect`` (its JSON accessor is the only difference)."""
    return f"""\
CREATE VIEW routing_edges AS
SELECT e.map_id, e.id, e.source, e.target,
       {_cost("e.exp_forward", "fwd.top")} AS cost,
       {_cost("e.exp_backward", "bwd.top")} AS reverse_cost
FROM edges e
JOIN (SELECT m.id AS map_id,
             {_param(dialect, "confidence")} AS c,
             {_param(dialect, "confidence_share")} AS s0,
             {_param(dialect, "min_share")} AS min_share
      FROM maps m) k ON k.map_id = e.map_id
LEFT JOIN {TOPS} fwd ON fwd.map_id = e.map_id AND fwd.node = e.source
LEFT JOIN {TOPS} bwd ON bwd.map_id = e.map_id AND bwd.node = e.target"""


COMMENT = (
    "COMMENT ON VIEW routing_edges IS 'Edges of every map for pgRouting: "
    "SELECT id, source, target, cost, reverse_cost FROM routing_edges WHERE map_id = N. "
    "Nodes are nodes.idx; cost = -ln(0.9 kappa) per direction, the planner''s, with the "
    "map''s edge confidence and min_share; -1 where not traversable.'"
)

# The first view, as b61509b5f088 made it, for the downgrade.
HOP_VIEW = f"""\
CREATE VIEW routing_edges AS
SELECT map_id, id, source, target,
       CASE WHEN exp_forward > 0 THEN CAST({HOP_COST} AS DOUBLE PRECISION)
            ELSE CAST(-1 AS DOUBLE PRECISION) END AS cost,
       CASE WHEN exp_backward > 0 THEN CAST({HOP_COST} AS DOUBLE PRECISION)
            ELSE CAST(-1 AS DOUBLE PRECISION) END AS reverse_cost
FROM edges"""
HOP_COMMENT = (
    "COMMENT ON VIEW routing_edges IS 'Edges of every map for pgRouting: "
    "SELECT id, source, target, cost, reverse_cost FROM routing_edges WHERE map_id = N. "
    "Nodes are nodes.idx; cost = -ln(0.9) per hop where experienced, -1 where not.'"
)


def upgrade() -> None:
    dialect = op.get_context().dialect.name
    op.execute("DROP VIEW routing_edges")
    op.execute(_create_view(dialect))
    if dialect == "postgresql":
        op.execute(COMMENT)


def downgrade() -> None:
    op.execute("DROP VIEW routing_edges")
    op.execute(HOP_VIEW)
    if op.get_context().dialect.name == "postgresql":
        op.execute(HOP_COMMENT)
