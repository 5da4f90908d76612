"""The stored graph routes in SQL as the planner plans: the view ``routing_edges`` and pgRouting.

``routing_edges`` (migrations b61509b5f088 and 9e4f6a2c8d17) gives every edge row a pgRouting
``cost`` and ``reverse_cost``: the planner's cost of the direction at the default gamma,
-ln(0.9 kappa) with the map's edge confidence (-ln(0.9) without), in each direction the planner
traverses, -1 (no edge) in each it does not. Its rows are checked on both backends;
on PostgreSQL ``pgr_dijkstra`` over one map's rows must find the cost and hop count of
``/plan``. pgRouting is Debian's ``postgresql-15-pgrouting`` (``.ci/run`` installs it where it
can); without it those tests skip, saying so, unless ``TGNG_TEST_REQUIRE_PGROUTING=1``.
"""

import dataclasses
import json
import math
import os
import sqlite3
from collections.abc import Callable, Iterator
from functools import cache

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from sqlalchemy import Connection, create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError
from sqlalchemy.pool import NullPool
from svc_helpers import assert_problem, walk

from service.config import Settings
from service.storage.db import _ensure_ln, make_engine
from service.storage.export import to_node_link
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import GAMMA
from tgng.state import TGNGState
from tgng.world import explore

JSON = {"content-type": "application/json"}
HOP_COST = -math.log(GAMMA)  # the view's cost of one hop
EDGES_SQL = "SELECT id, source, target, cost, reverse_cost FROM routing_edges WHERE map_id = {}"
# Serialises CREATE EXTENSION between test sessions sharing the database.
_EXTENSION_LOCK = 0x7467_6E67


@cache
def _maze() -> tuple[TGNGState, str]:
    """A map of the teleporter maze (30,000 steps, seed 0) without edge confidence, whose plans
    the view's uniform hop costs give: its state and JSON snapshot."""
    traj = explore("teleport", 30_000, seed=0)
    model = TGNG(confidence=0.0).partial_fit(traj.sensors, traj.motors, traj.resets)
    state = model.get_state()
    return state, json.dumps(to_node_link("teleport", state))


@pytest.fixture
def client(make_client: Callable[..., TestClient]) -> TestClient:
    """A test app that accepts the maze's snapshot (about 0.7 MB; the default test limit is
    256 KiB)."""
    return make_client(max_body_bytes=8 * 1024 * 1024)


def _import(client: TestClient, snapshot: str) -> int:
    r = client.post("/v1/maps/import", content=snapshot, headers=JSON)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _adjacency(state: TGNGState) -> csr_matrix:
    """The traversable directions: u -> v where the edge's experience that way is > 0."""
    (u, v), (a, b) = state.edges.T, state.experience.T
    src, dst = np.r_[u[a > 0], v[b > 0]], np.r_[v[a > 0], u[b > 0]]
    n = state.n_nodes
    return csr_matrix((np.ones(len(src)), (src, dst)), shape=(n, n))


def _hops(state: TGNGState, *, directed: bool = True) -> np.ndarray:
    """Fewest hops between every pair of nodes (inf: no path)."""
    return shortest_path(_adjacency(state), directed=directed, unweighted=True)


def test_view_rows_are_the_edges_hop_costs(client: TestClient, database_url: str) -> None:
    # Both backends: one row per edge, the hop cost exactly where the direction was experienced.
    state, snapshot = _maze()
    assert ((state.experience > 0).sum(axis=1) == 1).sum() > 100  # one-way edges (teleporters)
    map_id = _import(client, snapshot)
    engine = create_engine(database_url, poolclass=NullPool)
    query = text("SELECT * FROM routing_edges WHERE map_id = :m ORDER BY id")
    try:
        with engine.connect() as conn:
            rows = conn.execute(query, {"m": map_id}).mappings().all()
            assert list(rows[0]) == ["map_id", "id", "source", "target", "cost", "reverse_cost"]
            want = [
                (i, u, v, HOP_COST if a > 0 else -1.0, HOP_COST if b > 0 else -1.0)
                for i, (u, v), (a, b) in zip(state.edge_ids.tolist(), state.edges.tolist(),
                                              state.experience.tolist(), strict=True)
            ]
            got = [(r["id"], r["source"], r["target"], r["cost"], r["reverse_cost"])
                   for r in rows]
            assert got == want
            assert all(type(r["cost"]) is float for r in rows)
            assert client.delete(f"/v1/maps/{map_id}").status_code == 204
            assert conn.execute(query, {"m": map_id}).all() == []
    finally:
        engine.dispose()


def _pgrouting_unavailable(reason: str) -> None:
    message = (
        f"PGROUTING NOT INSTALLED, pgr_dijkstra NOT TESTED: {reason} (install Debian's "
        "postgresql-15-pgrouting; .ci/run tries)"
    )
    if os.environ.get("TGNG_TEST_REQUIRE_PGROUTING") == "1":
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture
def pgrouting(backend: str, database_url: str) -> Iterator[Connection]:
    """A connection to the test schema that can call pgRouting.

    The extension is per database and lives in one schema: it is created once in a schema of
    its own, ``pgrouting``, of the test database (CASCADE brings PostGIS, which it requires) and
    stays, since test sessions in parallel share the database. pgRouting's functions call each
    other unqualified, so its schema must be on the caller's search_path: this connection's is
    the test schema, then the extensions' (the service's own connections never see them).
    """
    if backend != "postgresql":
        pytest.skip("pgRouting is a PostgreSQL extension (the view's rows are tested on SQLite)")
    admin = create_engine(make_url(database_url).difference_update_query(["options"]),
                          poolclass=NullPool)
    try:
        with admin.begin() as conn:
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _EXTENSION_LOCK})
            conn.execute(text("CREATE SCHEMA IF NOT EXISTS pgrouting"))
            conn.execute(text("CREATE EXTENSION IF NOT EXISTS pgrouting SCHEMA pgrouting CASCADE"))
    except DBAPIError as exc:
        _pgrouting_unavailable(str(exc.orig).strip().splitlines()[0])
    finally:
        admin.dispose()
    engine = create_engine(database_url, poolclass=NullPool)
    with engine.connect() as conn:
        schema = conn.execute(text("SELECT current_schema()")).scalar_one()
        ext = conn.execute(text(
            "SELECT DISTINCT extnamespace::regnamespace::text FROM pg_extension "
            "WHERE extname IN ('pgrouting', 'postgis')"
        )).scalars().all()
        path = ", ".join(f'"{s}"' if s == schema else s for s in [schema, *ext])
        conn.execute(text(f"SET search_path TO {path}"))
        yield conn
    engine.dispose()


def _dijkstra(conn: Connection, map_id: int, start: int, goal: int) -> tuple[int, float | None]:
    """Hops and total cost of pgr_dijkstra's path on one map's rows (0 and None: no path)."""
    row = conn.execute(
        text("SELECT count(*) FILTER (WHERE edge <> -1), sum(cost) FROM pgr_dijkstra(:sql, "
             "CAST(:s AS BIGINT), CAST(:g AS BIGINT), directed => true)"),
        {"sql": EDGES_SQL.format(int(map_id)), "s": start, "g": goal},
    ).one()
    return row[0], row[1]


def _plan(client: TestClient, map_id: int, start: int, goal: int):
    return client.post(f"/v1/maps/{map_id}/plan",
                       json={"start": {"node": start}, "goal": {"node": goal}})


def test_pgr_dijkstra_routes_as_plan(client: TestClient, pgrouting: Connection) -> None:
    state, snapshot = _maze()
    map_id = _import(client, snapshot)
    hops = _hops(state)
    assert np.isfinite(hops).all()  # strongly connected: every pair has a plan
    rng = np.random.default_rng(0)
    pairs = [tuple(p) for p in rng.integers(state.n_nodes, size=(30, 2)).tolist() if p[0] != p[1]]
    # Pairs whose route must respect the one-way (teleporter) edges: the directed route is
    # longer than one that ignores direction.
    one_way = np.argwhere(hops > _hops(state, directed=False) + 2)
    assert len(one_way) > 0
    pairs += [tuple(p) for p in one_way[rng.choice(len(one_way), 10, replace=False)].tolist()]
    for start, goal in pairs:
        r = _plan(client, map_id, start, goal)
        assert r.status_code == 200, r.text
        p = r.json()
        n_hops, cost = _dijkstra(pgrouting, map_id, start, goal)
        assert n_hops == p["hops"] == hops[start, goal], (start, goal)
        assert cost == pytest.approx(p["cost"], abs=1e-9), (start, goal)


def test_pgr_dijkstra_routes_as_plan_with_edge_confidence(
    client: TestClient, pgrouting: Connection
) -> None:
    # The learner's defaults (edge confidence): pgRouting on the view's costs finds /plan's
    # cost, where the first view's one cost per hop found the fewest hops
    traj = explore("teleport", 30_000, seed=0)
    state = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).get_state()
    map_id = _import(client, json.dumps(to_node_link("teleport", state)))
    rng = np.random.default_rng(2)
    pairs = [(s, g) for s, g in rng.integers(state.n_nodes, size=(30, 2)).tolist() if s != g]
    fewer = 0  # plans that take more hops than the fewest: routes the first view missed
    hops = _hops(state)
    for start, goal in pairs:
        r = _plan(client, map_id, start, goal)
        assert r.status_code == 200, r.text
        p = r.json()
        _, cost = _dijkstra(pgrouting, map_id, start, goal)
        assert cost == pytest.approx(p["cost"], abs=1e-9), (start, goal)
        fewer += p["hops"] > hops[start, goal]
    assert fewer > 0  # confidence made some plans longer than the fewest hops


def _nearest(state: TGNGState, x: tuple[float, float]) -> int:
    return int(np.argmin(np.linalg.norm(state.nodes - np.array(x), axis=1)))


def test_pgr_dijkstra_finds_no_path_where_plan_is_unreachable(
    client: TestClient, pgrouting: Connection
) -> None:
    # A corridor walked once, west to east, then (after a reset) an island far away: the
    # corridor's east end cannot reach its west end, nor the island the corridor.
    corridor = np.array([[10.0 + 0.5 * k, 0.0] for k in range(9)])
    island = walk(200, seed=1, start=(20.0, 20.0))
    stream = {
        "sensors": np.vstack([corridor, island["sensors"]]),
        "motors": np.vstack([np.zeros((1, 2)), np.tile([0.5, 0.0], (8, 1)), island["motors"]]),
        "resets": np.r_[True, np.zeros(8, dtype=bool), island["resets"]],
    }
    state = TGNG().partial_fit(stream["sensors"], stream["motors"], stream["resets"]).get_state()
    map_id = _import(client, json.dumps(to_node_link("one-way", state)))
    west, east, inland = (_nearest(state, x) for x in ((10.0, 0.0), (14.0, 0.0), (22.0, 22.0)))
    hops = _hops(state)
    assert np.isfinite(hops[west, east]) and np.isinf(hops[east, west])
    assert np.isinf(hops[inland, west]) and np.isinf(hops[west, inland])
    n_hops, cost = _dijkstra(pgrouting, map_id, west, east)
    p = _plan(client, map_id, west, east).json()
    assert n_hops == p["hops"] > 0 and cost == pytest.approx(p["cost"], abs=1e-9)
    for start, goal in ((east, west), (inland, west), (west, inland)):
        assert _dijkstra(pgrouting, map_id, start, goal) == (0, None), (start, goal)
        problem = assert_problem(_plan(client, map_id, start, goal), 422, "unreachable")
        assert problem["reason"] == "map"


def _view_costs(database_url: str, map_id: int) -> dict[tuple[int, int], float]:
    """The view's cost of every traversable direction of one map, by (from, to) node, read
    through the service's own engine (on SQLite its connections have ln(), service.storage.db)."""
    engine = make_engine(Settings(database_url=database_url))
    try:
        with engine.connect() as conn:
            rows = conn.execute(text(EDGES_SQL.format(int(map_id)))).all()
    finally:
        engine.dispose()
    costs = {}
    for _, u, v, cost, reverse in rows:
        for a, b, c in ((u, v, cost), (v, u, reverse)):
            if c != -1:
                costs[a, b] = c
    return costs


def _planner_costs(state: TGNGState) -> dict[tuple[int, int], float]:
    """The planner's -ln(gamma kappa) of every traversable direction (its graph's)."""
    g = SensorimotorGraph.from_state(state)
    src = np.repeat(np.arange(g.n_nodes), np.diff(g.indptr))
    kappa = np.ones(len(g.indices)) if g.confidence is None else g.confidence
    return {(int(u), int(v)): float(-math.log(GAMMA * k))
            for u, v, k in zip(src, g.indices, kappa, strict=True)}


@pytest.mark.parametrize("params", [{}, {"min_share": 0.2}, {"confidence": 6.0,
                                                           "confidence_share": 0.5}])
def test_the_views_costs_are_the_planners_with_edge_confidence(
    client: TestClient, database_url: str, params: dict
) -> None:
    # Both backends: a map of the learner's defaults (edge confidence), with min_share, and
    # with another c and s_0; every direction the planner traverses costs -ln(gamma kappa)
    traj = explore("teleport", 30_000, seed=0)
    state = TGNG(**params).partial_fit(traj.sensors, traj.motors, traj.resets).get_state()
    want = _planner_costs(state)
    assert len({round(c, 9) for c in want.values()}) > 10  # many kappa < 1, not one hop cost
    if "min_share" in params:  # some experienced directions the planner does not take
        assert len(want) < int((state.experience > 0).sum())
    map_id = _import(client, json.dumps(to_node_link("teleport", state)))
    got = _view_costs(database_url, map_id)
    assert got.keys() == want.keys()
    assert max(abs(got[k] - want[k]) for k in want) < 1e-9
    # so a shortest path on the view's costs costs what /plan's plan costs
    n = state.n_nodes
    sources, targets = zip(*got, strict=True)
    dist = shortest_path(csr_matrix((list(got.values()), (sources, targets)), shape=(n, n)),
                         directed=True)
    rng = np.random.default_rng(1)
    pairs = [(s, g) for s, g in rng.integers(n, size=(25, 2)).tolist() if s != g]
    for start, goal in pairs:
        r = _plan(client, map_id, start, goal)
        assert r.status_code == 200, r.text  # the maze's map is strongly connected
        assert dist[start, goal] == pytest.approx(r.json()["cost"], abs=1e-9), (start, goal)


def test_a_map_stored_before_edge_confidence_routes_by_hops(
    client: TestClient, database_url: str
) -> None:
    # A snapshot that names no confidence learned without it (ABSENT_PARAMS): one hop, -ln 0.9
    state, snapshot = _maze()
    old = json.loads(snapshot)
    for name in ("confidence", "confidence_share", "min_share"):
        del old["graph"]["params"][name]
    map_id = _import(client, json.dumps(old))
    costs = _view_costs(database_url, map_id)
    assert len(costs) == int((state.experience > 0).sum())
    assert set(costs.values()) == {HOP_COST}


class _Connection:
    """A SQLite connection whose cursor is ``cursor``, recording the functions added to it."""

    def __init__(self) -> None:
        self.conn = sqlite3.connect(":memory:")
        self.added: list[str] = []

    def create_function(self, name, narg, func, deterministic) -> None:
        self.added.append(name)
        self.conn.create_function(name, narg, func, deterministic=deterministic)


class _NoMath:
    """The cursor of a SQLite built without its math functions."""

    def execute(self, sql: str) -> None:
        raise sqlite3.OperationalError("no such function: ln")


class _Math:
    """The cursor of a SQLite built with them."""

    def execute(self, sql: str) -> None:
        pass


def test_a_sqlite_without_math_functions_gets_ln_from_the_service() -> None:
    bare = _Connection()
    _ensure_ln(bare, _NoMath())
    assert bare.added == ["ln"]
    assert bare.conn.execute("SELECT ln(0.9)").fetchone()[0] == math.log(0.9)
    built = _Connection()
    _ensure_ln(built, _Math())  # a build that has it keeps its own
    assert built.added == []


def test_the_services_sqlite_connections_take_logarithms(tmp_path) -> None:
    engine = make_engine(Settings(database_url=f"sqlite:///{tmp_path / 'ln.sqlite'}"))
    try:
        with engine.connect() as conn:
            assert conn.execute(text("SELECT ln(0.5)")).scalar_one() == math.log(0.5)
    finally:
        engine.dispose()


def test_a_share_too_small_for_a_double_costs_the_planners_most(
    client: TestClient, database_url: str
) -> None:
    # Both backends: a snapshot may hold any finite experience. A direction with 1e-250 beside
    # its source's 1e100 has a share below the least double: the view must neither fail
    # (PostgreSQL refuses an underflow) nor lose it; it costs what the planner gives it,
    # -ln(5e-324) (its share is 0 as the planner divides, whatever c: 0.1 and the least
    # double too, whose products PostgreSQL would refuse as underflows), and with min_share
    # it is not traversable, as for the planner.
    base = TGNG().partial_fit(*(walk(300)[k] for k in ("sensors", "motors", "resets")))
    state = base.get_state()
    exp = state.experience.copy()
    src = np.r_[state.edges[:, 0], state.edges[:, 1]]
    flat = exp.T.ravel()  # forward halves, then backward ones, as src
    node = next(u for u in np.unique(src) if ((src == u) & (flat > 0)).sum() >= 2)
    tiny, big = np.flatnonzero((src == node) & (flat > 0))[:2]
    flat[tiny], flat[big] = 1e-250, 1e100
    exp = flat.reshape(2, -1).T
    for params in ({}, {"min_share": 0.2}, {"confidence": 0.1}, {"confidence": 5e-324}):
        crafted = dataclasses.replace(state, experience=exp,
                                      params={**state.params, **params}).validate()
        map_id = _import(client, json.dumps(to_node_link("crafted", crafted)))
        got, want = _view_costs(database_url, map_id), _planner_costs(crafted)
        assert got.keys() == want.keys()
        assert max(abs(got[k] - want[k]) for k in want) < 1e-9
        far = (int(node), int(np.r_[state.edges[:, 1], state.edges[:, 0]][tiny]))
        if "min_share" in params:
            assert far not in got
        else:
            assert got[far] == -math.log(np.finfo(np.float64).smallest_subnormal)
