"""POST locate, plan and act: the library's answers, on the current version, with clear errors."""

import json

import numpy as np
import pytest
from fastapi import Request
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, new_map, walk

import service.domain.planning
import service.domain.views
from service.api.deps import get_app_settings, get_views
from service.config import Settings
from service.domain.schemas import ActPublic, LocateResult, PlanPublic
from tgng.controller import control_motor
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import Constraints, goal_activation, goal_field, plan
from tgng.world import explore


@pytest.fixture(scope="module")
def teleport() -> dict:
    """A short exploration of the teleporter maze, and the library's map of it."""
    tr = explore("teleport", 3000, seed=7)
    stream = {"sensors": tr.sensors, "motors": tr.motors, "resets": tr.resets}
    model = TGNG().partial_fit(tr.sensors, tr.motors, resets=tr.resets)
    return {"stream": stream, "graph": model.graph()}


@pytest.fixture
def teleport_map(client: TestClient, teleport: dict) -> int:
    map_id = new_map(client, "teleport")
    for lo in range(0, 3000, 1000):
        obs = as_observations(teleport["stream"], lo, lo + 1000)
        # The test app accepts at most 500 observations per request.
        for half in (obs[:500], obs[500:]):
            r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": half})
            assert r.status_code == 200, r.text
    return map_id


def _far_apart(graph: SensorimotorGraph) -> tuple[int, int]:
    """Two nodes far apart in sensor space."""
    d = np.linalg.norm(graph.nodes[:, None] - graph.nodes[None], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return int(i), int(j)


def test_plan_equals_library_plan(client: TestClient, teleport: dict, teleport_map: int) -> None:
    graph = teleport["graph"]
    start, goal = _far_apart(graph)
    # Effort is subtracted from activations (eq. 3 with effort), so an effort above the goal's
    # activation at the start cuts the start off: take a tenth of it, whatever the map learned.
    effort = 0.1 * plan(graph, start, goal, gamma=0.8).activation
    assert effort > 0
    for constraints, body in [
        (None, {}),
        (
            Constraints(direction_penalties={"+x": 0.5, "-1": 0.2}),
            {"direction_penalties": {"+x": 0.5, "-1": 0.2}},
        ),
        (Constraints(effort=effort), {"effort": effort}),
    ]:
        r = client.post(
            f"/v1/maps/{teleport_map}/plan",
            json={
                "start": {"node": start},
                "goal": {"node": goal},
                "constraints": body,
                "gamma": 0.8,
            },
        )
        assert r.status_code == 200, r.text
        got = r.json()
        want = plan(graph, start, goal, constraints, gamma=0.8)
        assert got["nodes"] == want.nodes
        assert got["motors"] == want.motors.tolist()
        assert got["cost"] == want.cost and got["activation"] == want.activation
        assert got["length"] == want.length and got["hops"] == want.hops
        assert got["prototypes"] == graph.nodes[want.nodes].tolist()
        assert (got["start_node"], got["goal_node"]) == (start, goal)


def test_plan_from_sensor_readings(client: TestClient, teleport: dict, teleport_map: int) -> None:
    graph = teleport["graph"]
    start, goal = _far_apart(graph)
    near_start = (graph.nodes[start] + 0.01).tolist()
    r = client.post(
        f"/v1/maps/{teleport_map}/plan",
        json={"start": {"sensor": near_start}, "goal": {"sensor": graph.nodes[goal].tolist()}},
    )
    assert r.status_code == 200, r.text
    assert r.json()["nodes"] == plan(graph, start, goal).nodes


@pytest.mark.parametrize("scan_max_nodes", [0, 10**6], ids=["kd-tree", "scan"])
def test_readings_localise_the_same_either_way(
    client: TestClient,
    teleport: dict,
    teleport_map: int,
    monkeypatch: pytest.MonkeyPatch,
    scan_max_nodes: int,
) -> None:
    # Small maps are localised by the library's scan, large ones by the KD-tree: both must
    # name the node the library's winner rule names.
    monkeypatch.setattr(service.domain.views, "SCAN_MAX_NODES", scan_max_nodes)
    graph = teleport["graph"]
    reaches_goal = goal_activation(graph, 0) > 0
    readings = np.random.default_rng(5).uniform(0.0, 21.0, (50, 2))
    localised = 0
    for x in readings:
        body = {"sensor": x.tolist(), "goal": {"node": 0}}
        r = client.post(f"/v1/maps/{teleport_map}/act", json=body)
        node = graph.nearest(x)
        if not reaches_goal[node]:  # the answer names no node: the unreachable problem
            assert assert_problem(r, 422, "unreachable")["reason"] == "map"
            continue
        assert r.status_code == 200 and r.json()["node"] == node, r.text
        localised += 1
    assert localised >= 25


def test_plan_unreachable_reasons(client: TestClient) -> None:
    # Two episodes far apart: nothing links them.
    a, b = walk(40, seed=1), walk(40, seed=2, start=(20.0, 20.0))
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(a)})
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(b)})
    body = {"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [22.0, 22.0]}}
    problem = assert_problem(client.post(f"/v1/maps/{map_id}/plan", json=body), 422, "unreachable")
    assert problem["reason"] == "map"
    goal = client.post(f"/v1/maps/{map_id}/locate", json={"sensor": [2.0, 2.0]}).json()
    goal_node, center = goal["matches"][0]["node"], goal["matches"][0]["prototype"]
    assert goal_node != 0
    body = {
        "start": {"sensor": [0.0, 0.0]},
        "goal": {"node": goal_node},
        "constraints": {"avoid_regions": [{"center": center, "radius": 0.01}]},
    }
    problem = assert_problem(client.post(f"/v1/maps/{map_id}/plan", json=body), 422, "unreachable")
    assert problem["reason"] == "constraints"
    body["constraints"] = {"avoid_nodes": [goal_node]}
    problem = assert_problem(client.post(f"/v1/maps/{map_id}/plan", json=body), 422, "unreachable")
    assert problem["reason"] == "constraints"
    body = {"sensor": [0.0, 0.0], "goal": {"node": goal_node}, "constraints": body["constraints"]}
    problem = assert_problem(client.post(f"/v1/maps/{map_id}/act", json=body), 422, "unreachable")
    assert problem["reason"] == "constraints"
    body = {"sensor": [0.0, 0.0], "goal": {"sensor": [22.0, 22.0]}}
    problem = assert_problem(client.post(f"/v1/maps/{map_id}/act", json=body), 422, "unreachable")
    assert problem["reason"] == "map"


@pytest.mark.parametrize(
    ("body", "status", "code"),
    [
        ({"start": {"node": 0}, "goal": {"node": 10**6}}, 422, "unknown_node"),
        ({"start": {"node": 0}, "goal": {"sensor": [1.0]}}, 422, "dimension_mismatch"),
        ({"start": {"node": 0}, "goal": {"node": 1, "sensor": [0, 0]}}, 422, "invalid_request"),
        ({"start": {}, "goal": {"node": 1}}, 422, "invalid_request"),
        ({"start": {"node": -1}, "goal": {"node": 1}}, 422, "invalid_request"),
        ({"start": {"node": 0}, "goal": {"node": 1}, "gamma": 1.0}, 422, "invalid_request"),
        ({"start": {"node": 0}, "goal": {"node": 1}, "gamma": 0}, 422, "invalid_request"),
        (
            {
                "start": {"node": 0},
                "goal": {"node": 1},
                "constraints": {"direction_penalties": {"+z": 0.5}},
            },
            422,
            "invalid_request",
        ),
        (
            {
                "start": {"node": 0},
                "goal": {"node": 1},
                "constraints": {"direction_penalties": {"+5": 0.5}},
            },
            422,
            "invalid_constraints",
        ),
        (
            {
                "start": {"node": 0},
                "goal": {"node": 1},
                "constraints": {"direction_penalties": {"+x": 1.5}},
            },
            422,
            "invalid_request",
        ),
        (
            {"start": {"node": 0}, "goal": {"node": 1}, "constraints": {"avoid_nodes": [10**6]}},
            422,
            "unknown_node",
        ),
        (
            {
                "start": {"node": 0},
                "goal": {"node": 1},
                "constraints": {"avoid_regions": [{"center": [0.0], "radius": 1}]},
            },
            422,
            "dimension_mismatch",
        ),
        (
            {
                "start": {"node": 0},
                "goal": {"node": 1},
                "constraints": {"avoid_regions": [{"center": [0.0, 0], "radius": -1}]},
            },
            422,
            "invalid_request",
        ),
        (
            {"start": {"node": 0}, "goal": {"node": 1}, "constraints": {"effort": -1}},
            422,
            "invalid_request",
        ),
    ],
)
def test_plan_rejects_bad_requests(client: TestClient, body: dict, status: int, code: str) -> None:
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(50))})
    assert_problem(client.post(f"/v1/maps/{map_id}/plan", json=body), status, code)


def test_answers_validate_against_their_response_schemas(
    client: TestClient, teleport: dict, teleport_map: int
) -> None:
    # The read path serialises its answers itself, so FastAPI no longer checks them: this does.
    graph = teleport["graph"]
    start, goal = _far_apart(graph)
    sensor = graph.nodes[start].tolist()
    for path, body, schema in [
        ("plan", {"start": {"sensor": sensor}, "goal": {"node": goal}}, PlanPublic),
        ("act", {"sensor": sensor, "goal": {"node": goal}}, ActPublic),
        ("locate", {"sensor": sensor, "k": 3}, LocateResult),
    ]:
        r = client.post(f"/v1/maps/{teleport_map}/{path}", json=body)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/json"
        answer = schema.model_validate_json(r.content, strict=True)
        assert answer.model_dump(mode="json") == r.json()


VALID = {
    "plan": {"start": {"node": 0}, "goal": {"node": 0}},
    "act": {"sensor": [1.0, 1.0], "goal": {"node": 0}},
    "locate": {"sensor": [1.0, 1.0]},
}


@pytest.mark.parametrize("path", sorted(VALID))
def test_read_path_body_errors(client: TestClient, teleport_map: int, path: str) -> None:
    url = f"/v1/maps/{teleport_map}/{path}"
    valid = json.dumps(VALID[path]).encode()
    as_json = {"content-type": "application/json"}
    assert client.post(url, content=valid, headers=as_json).status_code == 200
    # Any +json media type is JSON too, as for FastAPI's own body parameters.
    as_plus_json = {"content-type": "application/vnd.tgng+json; charset=utf-8"}
    assert client.post(url, content=valid, headers=as_plus_json).status_code == 200
    as_text = {"content-type": "text/plain"}
    assert_problem(client.post(url, content=valid, headers=as_text), 415, "unsupported_media_type")
    assert_problem(client.post(url, content=valid), 415, "unsupported_media_type")
    bad = client.post(url, content=b'{"sensor": [', headers=as_json)
    assert_problem(bad, 400, "malformed_json")
    assert_problem(client.post(url, content=b"", headers=as_json), 400, "malformed_json")
    r = client.post(url, content=b'{"sensor": "here"}', headers=as_json)
    assert_problem(r, 422, "invalid_request")
    assert r.json()["errors"][0]["loc"][0] == "body"
    # The map is looked up before the body is read: an unknown map is 404 whatever the body.
    unknown = client.post(f"/v1/maps/999999/{path}", content=b"[", headers=as_json)
    assert_problem(unknown, 404, "map_not_found")


def test_empty_map(client: TestClient) -> None:
    map_id = new_map(client)
    assert_problem(
        client.post(f"/v1/maps/{map_id}/locate", json={"sensor": [0, 0]}), 409, "map_empty"
    )
    body = {"start": {"node": 0}, "goal": {"node": 0}}
    assert_problem(client.post(f"/v1/maps/{map_id}/plan", json=body), 409, "map_empty")
    body = {"sensor": [0, 0], "goal": {"node": 0}}
    assert_problem(client.post(f"/v1/maps/{map_id}/act", json=body), 409, "map_empty")


def test_locate(client: TestClient, teleport: dict, teleport_map: int) -> None:
    nodes = teleport["graph"].nodes
    x = (nodes[3] + 0.05).tolist()
    r = client.post(f"/v1/maps/{teleport_map}/locate", json={"sensor": x, "k": 4})
    assert r.status_code == 200
    body = r.json()
    d = np.linalg.norm(nodes - np.array(x), axis=1)
    order = np.argsort(d, kind="stable")[:4]
    assert [m["node"] for m in body["matches"]] == order.tolist()
    assert np.allclose([m["distance"] for m in body["matches"]], d[order])
    assert body["matches"][0]["prototype"] == nodes[order[0]].tolist()
    radius = float(d[order[1]]) + 1e-9
    r = client.post(f"/v1/maps/{teleport_map}/locate", json={"sensor": x, "k": 4, "radius": radius})
    assert [m["node"] for m in r.json()["matches"]] == order[:2].tolist()
    r = client.post(f"/v1/maps/{teleport_map}/locate", json={"sensor": x, "k": 10**6})
    assert_problem(r, 422, "invalid_request")
    r = client.post(f"/v1/maps/{teleport_map}/locate", json={"sensor": [0.0], "k": 1})
    assert_problem(r, 422, "dimension_mismatch")
    r = client.post(f"/v1/maps/{teleport_map}/locate", json={"sensor": [0.0, "1"]})
    assert_problem(r, 422, "invalid_request")
    r = client.post(f"/v1/maps/{teleport_map}/locate", json={"sensor": [0.0, 1], "k": 0})
    assert_problem(r, 422, "invalid_request")
    r = client.post(
        f"/v1/maps/{teleport_map}/locate",
        content=b'{"sensor": [NaN, 0]}',
        headers={"content-type": "application/json"},
    )
    assert 400 <= r.status_code < 500


def test_act_equals_library_controller(
    client: TestClient, teleport: dict, teleport_map: int
) -> None:
    graph = teleport["graph"]
    start, goal = _far_apart(graph)
    field = goal_field(graph, goal)
    a = field.activation
    sensor = (graph.nodes[start] + 0.01).tolist()
    motors = {}
    for mode in ("weighted", "best", "plan"):
        r = client.post(
            f"/v1/maps/{teleport_map}/act",
            json={"sensor": sensor, "goal": {"node": goal}, "mode": mode},
        )
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["node"] == start and body["goal_node"] == goal and not body["at_goal"]
        assert body["motor"] == control_motor(graph, field, start, mode=mode).tolist()
        assert body["activation"] == float(a[start])
        motors[mode] = body["motor"]
    # "plan" is the first motor of the plan /plan answers from the same reading
    planned = client.post(
        f"/v1/maps/{teleport_map}/plan", json={"start": {"sensor": sensor}, "goal": {"node": goal}}
    ).json()
    assert planned["motors"][0] == motors["plan"]
    r = client.post(
        f"/v1/maps/{teleport_map}/act",
        json={"sensor": graph.nodes[goal].tolist(), "goal": {"node": goal}},
    )
    assert r.json()["at_goal"] and r.json()["motor"] == [0.0, 0.0]
    r = client.post(
        f"/v1/maps/{teleport_map}/act",
        json={"sensor": sensor, "goal": {"node": goal}, "mode": "fastest"},
    )
    assert_problem(r, 422, "invalid_request")


def test_act_reuses_the_plan_until_the_map_changes(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    real = service.domain.planning.goal_field

    def counting(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(service.domain.planning, "goal_field", counting)
    stream = walk(120, seed=9)
    map_id = new_map(client)
    obs = as_observations(stream)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs[:100]})
    body = {"sensor": [0.0, 0.0], "goal": {"sensor": [4.0, 4.0]}, "constraints": {"effort": 0.0}}
    first = client.post(f"/v1/maps/{map_id}/act", json=body).json()
    for x in ([0.5, 0.0], [1.0, 0.0], [0.0, 0.5]):
        r = client.post(f"/v1/maps/{map_id}/act", json={**body, "sensor": x})
        assert r.status_code == 200
    plan_body = {"start": {"node": 0}, "goal": body["goal"]}
    assert client.post(f"/v1/maps/{map_id}/plan", json=plan_body).status_code == 200
    assert len(calls) == 1
    client.post(f"/v1/maps/{map_id}/act", json={**body, "constraints": {"effort": 0.001}})
    assert len(calls) == 2
    r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs[100:]})
    assert r.json()["version"] == first["version"] + 1
    again = client.post(f"/v1/maps/{map_id}/act", json=body).json()
    assert again["version"] == first["version"] + 1
    assert len(calls) == 3


def test_read_path_honours_dependency_overrides(
    client: TestClient, teleport: dict, teleport_map: int
) -> None:
    # The navigation routes skip FastAPI's dependency injection, but not its overrides.
    real = client.app.state.views
    asked: list[int] = []

    class CountingViews:  # an override called with no arguments
        async def get(self, map_id: int) -> service.domain.views.MapView:
            asked.append(map_id)
            return await real.get(map_id)

    limited = client.app.state.settings.model_copy(update={"max_k": 1})

    async def limited_settings(request: Request) -> Settings:  # one called with the request
        assert request.url.path.startswith("/v1/maps/")
        return limited

    client.app.dependency_overrides[get_views] = CountingViews
    client.app.dependency_overrides[get_app_settings] = limited_settings
    url = f"/v1/maps/{teleport_map}"
    assert client.post(f"{url}/locate", json={"sensor": [1.0, 1.0]}).status_code == 200
    too_many = client.post(f"{url}/locate", json={"sensor": [1.0, 1.0], "k": 2})
    assert assert_problem(too_many, 422, "invalid_request")["detail"] == "k may be at most 1"
    plan = client.post(f"{url}/plan", json={"start": {"node": 0}, "goal": {"node": 0}})
    assert plan.status_code == 200, plan.text
    at_goal = {"sensor": teleport["graph"].nodes[0].tolist(), "goal": {"node": 0}}
    act = client.post(f"{url}/act", json=at_goal)
    assert act.status_code == 200 and act.json()["at_goal"], act.text
    assert asked == [teleport_map] * 4
    client.app.dependency_overrides.clear()
    assert client.post(f"{url}/locate", json={"sensor": [1.0, 1.0], "k": 2}).status_code == 200
    assert asked == [teleport_map] * 4


def test_explore_skips_the_drive_when_the_first_goal_is_unreachable(
    live_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """On a map too small to reach its first goal, `tgng explore` says so and exits 0."""
    from tgng.cli import main

    argv = ["explore", "--url", live_url, "--steps", "300", "--batch", "300", "--goals", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-2].startswith("plan (") and ": unreachable (" in out[-2]
    assert out[-1] == "drive skipped: the first goal is unreachable on this map"
