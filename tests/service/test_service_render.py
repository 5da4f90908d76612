"""GET /v1/maps/{id}/render.svg: the map as SVG, its plan the one /plan gives, a layout by name
only, and every bad parameter a problem with a stable code (never a 500)."""

import xml.etree.ElementTree as ET
from collections.abc import Callable

import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, new_map, walk

from tgng.render import state_from_json

NS = {"svg": "http://www.w3.org/2000/svg"}


@pytest.fixture
def learned(client: TestClient) -> int:
    map_id = new_map(client, "render", theta=0.3)
    obs = as_observations(walk(300, seed=3), 0, 300)
    assert client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs}).is_success
    return map_id


def svg(client: TestClient, map_id: int, **params: object) -> ET.Element:
    r = client.get(f"/v1/maps/{map_id}/render.svg", params=params)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("image/svg+xml")
    return ET.fromstring(r.text)


def group(root: ET.Element, gid: str) -> ET.Element:
    found = root.find(f".//svg:g[@id='{gid}']", NS)
    assert found is not None
    return found


def test_one_circle_per_node_and_one_line_per_pair(client: TestClient, learned: int) -> None:
    r = client.get(f"/v1/maps/{learned}/render.svg")
    assert r.headers["x-map-version"] == str(client.get(f"/v1/maps/{learned}").json()["version"])
    root = ET.fromstring(r.text)
    _, state = state_from_json(client.get(f"/v1/maps/{learned}/snapshot").json())
    snapshot = client.get(f"/v1/maps/{learned}/snapshot").json()
    pairs = {tuple(sorted((e["source"], e["target"]))) for e in snapshot["edges"]}
    assert len(group(root, "nodes").findall("svg:circle", NS)) == state.n_nodes
    assert len(group(root, "edges").findall("svg:line", NS)) == len(pairs)


def test_the_plan_drawn_is_the_plan_of_plan(client: TestClient, learned: int) -> None:
    body = {"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [4.0, 4.0]},
            "constraints": {"direction_penalties": {"+x": 0.5}}}
    want = client.post(f"/v1/maps/{learned}/plan", json=body).json()
    root = svg(client, learned, start="0,0", goal="4.0,4.0", penalty="+x=0.5")
    assert group(root, "plan").get("data-nodes") == " ".join(map(str, want["nodes"]))
    # Node ids work as well, and an unencoded '+' (read as a space) still means +x.
    start, goal = want["nodes"][0], want["nodes"][-1]
    r = client.get(f"/v1/maps/{learned}/render.svg?start={start}&goal={goal}&penalty=+x=0.5")
    plan = group(ET.fromstring(r.text), "plan")
    assert plan.get("data-nodes") == " ".join(map(str, want["nodes"]))


def test_goal_activation_colours_the_nodes(client: TestClient, learned: int) -> None:
    root = svg(client, learned, goal="4.0,4.0", value="activation")
    fills = {c.get("fill") for c in group(root, "nodes").findall("svg:circle", NS)}
    assert len(fills) > 3
    assert root.find(".//svg:circle[@id='goal']", NS) is not None


def test_reachable_nodes_are_highlighted(client: TestClient, learned: int) -> None:
    body = {"start": {"node": 0}, "max_cost": 0.5}
    want = client.post(f"/v1/maps/{learned}/reachable", json=body).json()["nodes"]
    root = svg(client, learned, start="0", max_cost="0.5")
    circles = group(root, "nodes").findall("svg:circle", NS)
    highlighted = {int(c.get("data-node")) for c in circles if c.get("fill") == "#1f77b4"}
    assert highlighted == set(want) and 0 < len(want) < len(circles)


def test_a_layout_by_name_draws_its_walls(client: TestClient, learned: int) -> None:
    for layout in ("teleport", "generated:rooms:3"):
        root = svg(client, learned, layout=layout)
        assert group(root, "walls").findall("svg:rect", NS)
    assert group(svg(client, learned, layout="teleport"), "teleporters").findall("svg:rect", NS)


@pytest.mark.parametrize(
    ("params", "status", "code"),
    [
        ({"layout": "atlantis"}, 422, "unknown_layout"),
        ({"layout": "/etc/hostname"}, 422, "unknown_layout"),
        ({"layout": "generated:rooms:x"}, 422, "unknown_layout"),
        ({"layout": "generated:rooms:1:999"}, 422, "unknown_layout"),
        ({"layout": "generated:rooms:1:43"}, 422, "unknown_layout"),
        ({"layout": "generated:rooms:1:²"}, 422, "unknown_layout"),
        ({"layout": "generated:rooms:1:" + "9" * 5000}, 422, "unknown_layout"),
        ({"layout": "generated:rooms:" + "9" * 5000}, 422, "unknown_layout"),
        ({"start": "9" * 5000, "goal": "0"}, 422, "invalid_request"),
        ({"start": "0", "goal": "9" * 5000}, 422, "invalid_request"),
        ({"goal": "²"}, 422, "invalid_request"),
        ({"start": "0"}, 422, "invalid_request"),
        ({"value": "activation"}, 422, "invalid_request"),
        ({"value": "speed", "goal": "0"}, 422, "invalid_request"),
        ({"start": "0", "goal": "north"}, 422, "invalid_request"),
        ({"start": "0", "goal": "99999"}, 422, "unknown_node"),
        ({"start": "0", "goal": "1,2,3"}, 422, "dimension_mismatch"),
        ({"start": "0", "goal": "1", "penalty": "+z=0.5"}, 422, "invalid_request"),
        ({"start": "0", "goal": "1", "penalty": "+x"}, 422, "invalid_request"),
        ({"start": "0", "goal": "1", "penalty": "+x=2"}, 422, "invalid_request"),
        ({"start": "0", "goal": "1", "avoid_region": "1"}, 422, "invalid_request"),
        ({"start": "0", "goal": "1", "avoid_nodes": "0"}, 422, "unreachable"),
        ({"max_cost": "1"}, 422, "invalid_request"),
        ({"size": "5"}, 422, "invalid_request"),
        ({"gamma": "1"}, 422, "invalid_request"),
    ],
)
def test_bad_parameters_are_problems(
    client: TestClient, learned: int, params: dict, status: int, code: str
) -> None:
    assert_problem(client.get(f"/v1/maps/{learned}/render.svg", params=params), status, code)


def test_missing_and_empty_maps(client: TestClient) -> None:
    assert_problem(client.get("/v1/maps/999999/render.svg"), 404, "map_not_found")
    empty = new_map(client, "empty")
    texts = [t.text for t in svg(client, empty, layout="maze").iter(f"{{{NS['svg']}}}text")]
    assert "empty map: no nodes yet" in texts
    assert_problem(client.get(f"/v1/maps/{empty}/render.svg?goal=0"), 409, "map_empty")


def test_a_map_without_2d_prototypes_is_laid_out(client: TestClient) -> None:
    map_id = new_map(client, "three", sensor_dim=3, theta=0.3)
    stream = walk(120, seed=5)
    obs = as_observations(stream)
    for o in obs:
        o["sensor"] = [*o["sensor"], 1.0]
    assert client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs}).is_success
    nodes = client.get(f"/v1/maps/{map_id}").json()["nodes"]
    root = svg(client, map_id, layout="teleport", start="0", goal="1")
    assert len(group(root, "nodes").findall("svg:circle", NS)) == nodes
    assert not group(root, "walls").findall("svg:rect", NS)


def test_a_goal_alone_is_marked(client: TestClient, learned: int) -> None:
    root = svg(client, learned, goal="4.0,4.0")
    assert root.find(".//svg:circle[@id='goal']", NS) is not None
    assert root.find(".//svg:g[@id='plan']", NS) is None


def test_a_map_past_the_node_limit_is_413(
    make_client: Callable[..., TestClient], learned: int
) -> None:
    nodes = make_client().get(f"/v1/maps/{learned}").json()["nodes"]
    small = make_client(max_render_nodes=nodes - 1)
    r = small.get(f"/v1/maps/{learned}/render.svg", params={"layout": "maze"})
    problem = assert_problem(r, 413, "render_too_large")
    assert (problem["nodes"], problem["limit"]) == (nodes, nodes - 1)
    assert make_client(max_render_nodes=nodes).get(f"/v1/maps/{learned}/render.svg").is_success


def test_parameters_are_checked_before_the_layout_is_made(
    client: TestClient, learned: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_maze(name: str) -> None:
        raise AssertionError(f"layout {name} made for a bad request")

    monkeypatch.setattr("service.api.routes.render.Maze.load", no_maze)
    for params in ({"start": "0"}, {"value": "activation"}, {"goal": "north"},
                   {"start": "0", "goal": "1", "penalty": "+x"}):
        r = client.get(f"/v1/maps/{learned}/render.svg", params={"layout": "maze", **params})
        assert_problem(r, 422, "invalid_request")
