"""POST table and reachable: whole-map queries whose every answer is the library's plan()."""

import math
from collections.abc import Callable

import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, new_map, walk

import service.domain.planning
from service.domain.auth import required_scope
from service.domain.schemas import ReachablePublic, TablePublic
from tgng.learner import TGNG
from tgng.planner import Constraints, NoPath, goal_field, plan
from tgng.world import explore

STEPS = 600
CONSTRAINED = {"direction_penalties": {"+x": 0.5, "-1": 0.2}}


@pytest.fixture(scope="module")
def small() -> dict:
    """A short exploration of the teleporter maze (about 150 nodes), and the library's map."""
    tr = explore("teleport", STEPS, seed=3)
    stream = {"sensors": tr.sensors, "motors": tr.motors, "resets": tr.resets}
    model = TGNG().partial_fit(tr.sensors, tr.motors, resets=tr.resets)
    return {"stream": stream, "graph": model.graph()}


@pytest.fixture
def roomy(make_client: Callable[..., TestClient]) -> TestClient:
    """A client whose table and reachable limits hold every pair of the small map."""
    return make_client(
        max_table_cells=40_000, max_table_targets=1000, max_reachable_effort_nodes=10_000
    )


@pytest.fixture
def small_map(roomy: TestClient, small: dict) -> int:
    map_id = new_map(roomy, "small")
    for lo in range(0, STEPS, 300):
        obs = as_observations(small["stream"], lo, lo + 300)
        r = roomy.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
        assert r.status_code == 200, r.text
    return map_id


def _library_plans(graph, constraints, gamma) -> dict[tuple[int, int], tuple | None]:
    """plan()'s (cost, length, hops) for every (start, goal) pair, None where it raises."""
    out: dict[tuple[int, int], tuple | None] = {}
    for goal in range(graph.n_nodes):
        field = goal_field(graph, goal, constraints, gamma=gamma)
        for start in range(graph.n_nodes):
            try:
                p = plan(graph, start, goal, constraints, gamma=gamma, field=field)
            except NoPath:
                out[start, goal] = None
                continue
            out[start, goal] = (p.cost, p.length, p.hops)
    return out


@pytest.mark.parametrize(
    ("body", "constraints", "gamma"),
    [({}, None, 0.9), (CONSTRAINED, Constraints({"+x": 0.5, "-1": 0.2}), 0.8)],
    ids=["plain", "penalties"],
)
def test_table_equals_plan_on_every_pair(
    roomy: TestClient, small: dict, small_map: int, body: dict, constraints, gamma: float
) -> None:
    graph = small["graph"]
    n = graph.n_nodes
    everything = [{"node": i} for i in range(n)]
    r = roomy.post(
        f"/v1/maps/{small_map}/table",
        json={"sources": everything, "targets": everything, "constraints": body, "gamma": gamma},
    )
    assert r.status_code == 200, r.text
    got = TablePublic.model_validate_json(r.content, strict=True)
    assert got.source_nodes == got.target_nodes == list(range(n))
    want = _library_plans(graph, constraints, gamma)
    unreachable = 0
    for s in range(n):
        for t in range(n):
            cell = (got.cost[s][t], got.length[s][t], got.hops[s][t])
            if want[s, t] is None:
                assert cell == (None, None, None), (s, t)
                unreachable += 1
            else:
                assert cell == want[s, t], (s, t)
    assert 0 < unreachable < n * n / 2


def test_reachable_equals_plan_from_every_start(
    roomy: TestClient, small: dict, small_map: int
) -> None:
    graph = small["graph"]
    want = _library_plans(graph, None, 0.9)
    url = f"/v1/maps/{small_map}/reachable"
    for start in range(0, graph.n_nodes, 29):
        plans = {v: p for (s, v), p in want.items() if s == start and p is not None}
        for key, index in (("max_cost", 0), ("max_length", 1)):
            values = sorted({p[index] for p in plans.values()})
            for bound in (0.0, values[len(values) // 3], (values[-2] + values[-1]) / 2, 1e300):
                r = roomy.post(url, json={"start": {"node": start}, key: bound})
                assert r.status_code == 200, r.text
                got = ReachablePublic.model_validate_json(r.content, strict=True)
                assert got.start_node == start
                inside = {v for v, p in plans.items() if p[index] <= bound}
                assert set(got.nodes) == inside, (start, key, bound)
                assert len(got.nodes) == len(inside)
                for v, c, ln, h, proto in zip(
                    got.nodes, got.cost, got.length, got.hops, got.prototypes, strict=True
                ):
                    assert (c, ln, h) == plans[v]
                    assert proto == graph.nodes[v].tolist()
                assert got.cost == sorted(got.cost)


def test_reachable_with_constraints_from_a_reading(
    roomy: TestClient, small: dict, small_map: int
) -> None:
    graph = small["graph"]
    start = 5
    constraints = Constraints({"+x": 0.5}, avoid_nodes={7}, effort=0.01)
    body = {
        "start": {"sensor": (graph.nodes[start] + 0.001).tolist()},
        "max_cost": 1.5,
        "constraints": {"direction_penalties": {"+x": 0.5}, "avoid_nodes": [7], "effort": 0.01},
        "gamma": 0.85,
    }
    r = roomy.post(f"/v1/maps/{small_map}/reachable", json=body)
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["start_node"] == graph.nearest(graph.nodes[start] + 0.001) == start
    inside = {}
    for v in range(graph.n_nodes):
        try:
            p = plan(graph, start, v, constraints, gamma=0.85)
        except NoPath:
            continue
        if p.cost <= 1.5:
            inside[v] = (p.cost, p.length, p.hops)
    assert 7 not in got["nodes"] and len(inside) > 3
    assert dict(zip(got["nodes"], zip(got["cost"], got["length"], got["hops"], strict=True),
                    strict=True)) == inside


def test_table_mixes_readings_and_nodes_and_keeps_their_order(
    client: TestClient, small: dict
) -> None:
    map_id = new_map(client)
    obs = as_observations(small["stream"], 0, 300)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
    r = client.post(
        f"/v1/maps/{map_id}/table",
        json={"sources": [{"node": 3}, {"sensor": [1.5, 1.5]}, {"node": 3}],
              "targets": [{"node": 0}, {"node": 3}]},
    )
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["source_nodes"][0] == got["source_nodes"][2] == 3
    assert got["target_nodes"] == [0, 3]
    assert got["cost"][0] == got["cost"][2] and got["cost"][0][1] == -0.0
    assert got["hops"][0][1] == 0 and got["length"][0][1] == 0.0
    assert len(got["cost"]) == 3 and all(len(row) == 2 for row in got["cost"])


def test_table_shares_plans_goal_fields(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    batched, single = [], []
    real_batch, real_single = (
        service.domain.planning.goal_fields,
        service.domain.planning.goal_field,
    )

    def counting_batch(graph, goals, *args, **kwargs):
        batched.extend(goals)
        return real_batch(graph, goals, *args, **kwargs)

    def counting_single(graph, goal, *args, **kwargs):
        single.append(goal)
        return real_single(graph, goal, *args, **kwargs)

    monkeypatch.setattr(service.domain.planning, "goal_fields", counting_batch)
    monkeypatch.setattr(service.domain.planning, "goal_field", counting_single)
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(60))})
    url = f"/v1/maps/{map_id}"
    assert client.post(f"{url}/plan", json={"start": {"node": 0}, "goal": {"node": 2}}).is_success
    assert single == [2]
    body = {"sources": [{"node": 0}, {"node": 1}], "targets": [{"node": 1}, {"node": 2}]}
    assert client.post(f"{url}/table", json=body).status_code == 200
    assert batched == [1]  # node 2's field is /plan's, cached
    assert client.post(f"{url}/table", json=body).status_code == 200
    assert client.post(f"{url}/plan", json={"start": {"node": 0}, "goal": {"node": 1}}).is_success
    assert batched == [1] and single == [2]
    other = {**body, "gamma": 0.5}
    assert client.post(f"{url}/table", json=other).status_code == 200
    assert batched == [1, 1, 2]


def test_limits_are_413_problems(make_client: Callable[..., TestClient]) -> None:
    client = make_client(max_table_cells=6, max_reachable_nodes=3)
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(60))})
    two, three = [{"node": 0}] * 2, [{"node": 1}] * 3
    url = f"/v1/maps/{map_id}"
    assert client.post(f"{url}/table", json={"sources": two, "targets": three}).is_success
    r = client.post(f"{url}/table", json={"sources": three, "targets": three})
    problem = assert_problem(r, 413, "table_too_large")
    assert (problem["cells"], problem["limit"]) == (9, 6)
    r = client.post(f"{url}/reachable", json={"start": {"node": 0}, "max_cost": 0.15})
    assert r.status_code == 200 and len(r.json()["nodes"]) <= 3, r.text
    r = client.post(f"{url}/reachable", json={"start": {"node": 0}, "max_cost": 100})
    problem = assert_problem(r, 413, "reachable_too_large")
    assert problem["limit"] == 3 and problem["candidates"] > 3


def test_goal_field_limits_are_413_problems(
    make_client: Callable[..., TestClient], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Distinct /table targets and /reachable candidates with effort each cost a goal field (a
    full search with effort): both have a limit of their own, far below the cell limit."""
    client = make_client(max_table_targets=2, max_reachable_effort_nodes=3)
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(60))})
    url = f"/v1/maps/{map_id}"
    one = [{"node": 0}]
    twice = [{"node": 1}, {"node": 2}, {"node": 1}]  # two distinct nodes
    assert client.post(f"{url}/table", json={"sources": one, "targets": twice}).is_success
    r = client.post(f"{url}/table", json={"sources": one, "targets": [*twice, {"node": 3}]})
    problem = assert_problem(r, 413, "table_too_large")
    assert problem["limit"] == 2 and "3 distinct" in problem["detail"]
    # The missing fields are computed a few at a time, however many targets there are.
    sizes: list[int] = []
    real = service.domain.planning.goal_fields

    def counting(graph, goals, *args, **kwargs):
        sizes.append(len(goals))
        return real(graph, goals, *args, **kwargs)

    monkeypatch.setattr(service.domain.planning, "goal_fields", counting)
    monkeypatch.setattr(service.domain.planning, "TABLE_FIELD_CHUNK", 1)
    r = client.post(f"{url}/table", json={"sources": one, "targets": [{"node": 4}, {"node": 5}]})
    assert r.status_code == 200 and sizes == [1, 1], r.text
    plain = {"start": {"node": 0}, "max_cost": 100}
    r = client.post(f"{url}/reachable", json=plain)
    assert r.status_code == 200 and len(r.json()["nodes"]) > 3, r.text
    r = client.post(f"{url}/reachable", json={**plain, "constraints": {"effort": 0.01}})
    problem = assert_problem(r, 413, "reachable_too_large")
    assert problem["limit"] == 3 and problem["candidates"] > 3


HUGE = 1e200
BAD_TABLES = [
    ({"sources": [], "targets": [{"node": 0}]}, "invalid_request"),
    ({"sources": [{"node": 0}], "targets": []}, "invalid_request"),
    ({"sources": [{"node": 0}]}, "invalid_request"),
    ({"sources": [{"node": 0}], "targets": [{"node": 10**6}]}, "unknown_node"),
    ({"sources": [{"node": -1}], "targets": [{"node": 0}]}, "invalid_request"),
    ({"sources": [{"sensor": [1.0]}], "targets": [{"node": 0}]}, "dimension_mismatch"),
    ({"sources": [{"sensor": [HUGE, 0.0]}], "targets": [{"node": 0}]}, "invalid_request"),
    ({"sources": [{"node": 0}], "targets": [{"node": 0, "sensor": [0, 0]}]}, "invalid_request"),
    ({"sources": [{"node": 0}], "targets": [{"node": 0}], "gamma": 1.0}, "invalid_request"),
    ({"sources": [{"node": 0}], "targets": [{"node": 0}], "gamma": "0.5"}, "invalid_request"),
    (
        {"sources": [{"node": 0}], "targets": [{"node": 0}],
         "constraints": {"direction_penalties": {"+5": 0.5}}},
        "invalid_constraints",
    ),
    (
        {"sources": [{"node": 0}], "targets": [{"node": 0}],
         "constraints": {"avoid_nodes": [10**6]}},
        "unknown_node",
    ),
    ({"sources": [{"node": 0}], "targets": [{"node": 0}], "extra": 1}, "invalid_request"),
]
BAD_REACHABLE = [
    ({"start": {"node": 0}}, "invalid_request"),
    ({"start": {"node": 0}, "max_cost": 1.0, "max_length": 1.0}, "invalid_request"),
    ({"start": {"node": 0}, "max_cost": -1.0}, "invalid_request"),
    ({"start": {"node": 0}, "max_length": "1"}, "invalid_request"),
    ({"start": {"node": 0}, "max_cost": None}, "invalid_request"),
    ({"start": {"node": 10**6}, "max_cost": 1.0}, "unknown_node"),
    ({"start": {"sensor": [0.0, 0.0, 0.0]}, "max_cost": 1.0}, "dimension_mismatch"),
    ({"start": {"sensor": [0.0, -HUGE]}, "max_cost": 1.0}, "invalid_request"),
    ({"start": {"node": 0}, "max_cost": 1.0, "gamma": 0}, "invalid_request"),
    (
        {"start": {"node": 0}, "max_cost": 1.0,
         "constraints": {"avoid_regions": [{"center": [0.0], "radius": 1}]}},
        "dimension_mismatch",
    ),
    (
        {"start": {"node": 0}, "max_cost": 1.0,
         "constraints": {"avoid_regions": [{"center": [1e308, 0.0], "radius": 1}]}},
        "invalid_request",
    ),
]


@pytest.mark.parametrize(
    ("route", "body", "code"),
    [("table", b, c) for b, c in BAD_TABLES] + [("reachable", b, c) for b, c in BAD_REACHABLE],
)
def test_bad_requests_are_422_problems(
    client: TestClient, route: str, body: dict, code: str
) -> None:
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(50))})
    problem = assert_problem(client.post(f"/v1/maps/{map_id}/{route}", json=body), 422, code)
    if "sensor" in str(body) and code == "invalid_request" and str(HUGE) in str(body):
        assert "1e+150" in problem["detail"], problem


@pytest.mark.parametrize("route", ["table", "reachable"])
def test_body_errors_and_missing_maps(client: TestClient, route: str) -> None:
    map_id = new_map(client)
    url = f"/v1/maps/{map_id}/{route}"
    body = (
        {"sources": [{"node": 0}], "targets": [{"node": 0}]}
        if route == "table"
        else {"start": {"node": 0}, "max_cost": 1.0}
    )
    assert_problem(client.post(url, json=body), 409, "map_empty")
    as_json = {"content-type": "application/json"}
    nan = (
        b'{"sources": [{"sensor": [NaN, 0]}], "targets": [{"node": 0}]}'
        if route == "table"
        else b'{"start": {"node": 0}, "max_cost": NaN}'
    )
    r = client.post(url, content=nan, headers=as_json)
    assert (r.status_code, r.json()["code"]) in {(400, "malformed_json"), (422, "invalid_request")}
    assert_problem(client.post(url, content=b"[", headers=as_json), 400, "malformed_json")
    assert_problem(client.post(url, content=b"{}"), 415, "unsupported_media_type")
    assert_problem(client.post(f"/v1/maps/999999/{route}", json=body), 404, "map_not_found")


def test_huge_bounds_take_in_the_whole_map(client: TestClient) -> None:
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(60))})
    n = client.get(f"/v1/maps/{map_id}").json()["nodes"]
    for key in ("max_cost", "max_length"):
        r = client.post(
            f"/v1/maps/{map_id}/reachable", json={"start": {"node": 0}, key: 1.7976931348623157e308}
        )
        assert r.status_code == 200, r.text
        assert len(r.json()["nodes"]) == n  # the walk's lattice is strongly connected
        assert r.json()["cost"][0] == -0.0 and r.json()["nodes"][0] == 0


def test_avoided_start_and_target_have_no_plans(client: TestClient) -> None:
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(60))})
    url = f"/v1/maps/{map_id}"
    avoid = {"avoid_nodes": [1]}
    body = {"sources": [{"node": 0}, {"node": 1}], "targets": [{"node": 1}, {"node": 2}],
            "constraints": avoid}
    got = client.post(f"{url}/table", json=body).json()
    assert got["cost"][0][0] is None and got["cost"][1] == [None, None]
    for goal in (1, 2):  # as /plan answers: a path, or unreachable (reason: constraints)
        plan_body = {"start": {"node": 0}, "goal": {"node": goal}, "constraints": avoid}
        planned = client.post(f"{url}/plan", json=plan_body).json()
        cell = (got["cost"][0][goal - 1], got["length"][0][goal - 1], got["hops"][0][goal - 1])
        if cell[0] is None:
            assert planned["code"] == "unreachable" and planned["reason"] == "constraints"
        else:
            assert cell == (planned["cost"], planned["length"], planned["hops"])
    r = client.post(
        f"{url}/reachable", json={"start": {"node": 1}, "max_cost": 9.0, "constraints": avoid}
    )
    assert r.status_code == 200 and r.json()["nodes"] == [], r.text
    r = client.post(
        f"{url}/reachable", json={"start": {"node": 0}, "max_cost": 9.0, "constraints": avoid}
    )
    assert 1 not in r.json()["nodes"] and math.isfinite(max(r.json()["cost"]))


def test_whole_map_queries_are_reads() -> None:
    assert required_scope("POST", "/v1/maps/3/table") == "read"
    assert required_scope("POST", "/v1/maps/3/reachable") == "read"
