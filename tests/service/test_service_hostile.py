"""Hostile input (issue 9): every input is refused with a 4xx problem or handled, nothing breaks
a map's invariants, and every map can still be read, exported and imported again."""

import asyncio
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, ndjson, new_map, walk

from service.api import bodies
from service.domain import ingest, planning
from service.openapi import OPENAPI_PATH
from service.storage.export import to_node_link
from tgng.learner import TGNG
from tgng.state import MAX_VALUE, TGNGState

JSON = {"content-type": "application/json"}
NDJSON = {"content-type": "application/x-ndjson"}


def _import(client: Any, snapshot: bytes) -> httpx.Response:
    return client.post("/v1/maps/import", content=snapshot, headers=JSON)


def assert_round_trips(client: Any, map_id: int) -> bytes:
    """The map exports, its snapshot imports, and the copy exports the same bytes."""
    snap = client.get(f"/v1/maps/{map_id}/snapshot")
    assert snap.status_code == 200, snap.text
    r = _import(client, snap.content)
    assert r.status_code == 201, r.text
    assert client.get(f"/v1/maps/{r.json()['id']}/snapshot").content == snap.content
    return snap.content


def star(leaves: int) -> dict:
    """The snapshot of a valid map whose node 0 is joined to ``leaves`` others."""
    n = leaves + 1
    nodes = np.zeros((n, 2))
    nodes[1:, 0] = np.arange(1, n)
    state = TGNGState(
        params=TGNG().get_params(),
        sensor_dim=2,
        motor_dim=2,
        nodes=nodes,
        edge_ids=np.arange(leaves),
        edges=np.array([[0, i] for i in range(1, n)]).reshape(-1, 2),
        experience=np.ones((leaves, 2)),
        motors=np.zeros((leaves, 2, 2)),
        age=np.zeros(leaves),
        next_edge_id=leaves,
        previous_winner=0,
        previous_input=nodes[0],
        n_steps=2 * leaves,
    ).validate()
    return to_node_link("star", state)


@pytest.fixture
def learned(client: TestClient) -> int:
    map_id = new_map(client, "learned")
    obs = {"observations": as_observations(walk(60))}
    assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    return map_id


# ------------------------------------------------------------------ 1. huge readings
@pytest.mark.parametrize("value", [1e200, 1.4e154, -1e151])
@pytest.mark.parametrize("theta", [0.4, "auto"])
@pytest.mark.parametrize("media", ["json", "ndjson"])
def test_a_reading_beyond_the_bound_is_refused_naming_its_line(
    client: TestClient, value: float, theta: Any, media: str
) -> None:
    map_id = new_map(client, theta=theta)
    stream = walk(40)
    obs = as_observations(stream, 0, 20)
    assert client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs}).is_success
    before = client.get(f"/v1/maps/{map_id}/snapshot").content
    bad = [*as_observations(stream, 20, 23), {"sensor": [value, 0.0], "motor": [0.5, 0.0]}]
    if media == "json":
        r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": bad})
    else:
        r = client.post(f"/v1/maps/{map_id}/observations", content=ndjson(bad), headers=NDJSON)
    problem = assert_problem(r, 422, "invalid_observation")
    assert problem["line"] == 4 and problem["index"] == 3, problem
    assert "1e+150" in problem["detail"]
    assert client.get(f"/v1/maps/{map_id}/snapshot").content == before
    rest = {"observations": as_observations(stream, 20)}
    r = client.post(f"/v1/maps/{map_id}/observations", json=rest)
    assert r.status_code == 200 and r.json()["steps"] == 40, r.text
    assert_round_trips(client, map_id)


def test_a_motor_beyond_the_bound_is_refused(client: TestClient, learned: int) -> None:
    bad = {"observations": [{"sensor": [0.0, 0.0], "motor": [0.0, 1e151]}]}
    problem = assert_problem(
        client.post(f"/v1/maps/{learned}/observations", json=bad), 422, "invalid_observation"
    )
    assert problem["line"] == 1


def test_the_bound_itself_is_learned_and_served(client: TestClient) -> None:
    map_id = new_map(client)
    far = [MAX_VALUE, -MAX_VALUE]
    obs = [{"sensor": far, "reset": True}, {"sensor": [0.0, 0.0], "motor": [-MAX_VALUE, 0.0]}]
    r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
    assert r.status_code == 200 and r.json()["nodes"] == 2, r.text
    assert_round_trips(client, map_id)
    r = client.post(f"/v1/maps/{map_id}/locate", json={"sensor": [-MAX_VALUE, MAX_VALUE], "k": 2})
    assert [m["node"] for m in r.json()["matches"]] == [1, 0], r.text
    r = client.post(f"/v1/maps/{map_id}/act", json={"sensor": far, "goal": {"node": 1}})
    assert r.status_code == 200, r.text
    assert r.json()["node"] == 0 and r.json()["goal_node"] == 1
    r = client.post(f"/v1/maps/{map_id}/plan", json={"start": {"sensor": far}, "goal": {"node": 1}})
    assert r.status_code == 200 and r.json()["nodes"] == [0, 1], r.text


# ------------------------------------------------------------------ 2. huge values on the read path
HUGE = 1e200
READ_PATH = [
    ("locate", {"sensor": [HUGE, 0.0]}),
    ("locate", {"sensor": [0.0, 0.0], "radius": 1e308}),
    ("plan", {"start": {"sensor": [HUGE, 0.0]}, "goal": {"node": 0}}),
    ("plan", {"start": {"node": 0}, "goal": {"sensor": [0.0, -HUGE]}}),
    ("act", {"sensor": [HUGE, HUGE], "goal": {"node": 0}}),
    ("act", {"sensor": [0.0, 0.0], "goal": {"sensor": [HUGE, 0.0]}}),
    (
        "plan",
        {
            "start": {"node": 0},
            "goal": {"node": 1},
            "constraints": {"avoid_regions": [{"center": [1e308, 1e308], "radius": 1.0}]},
        },
    ),
    (
        "plan",
        {
            "start": {"node": 0},
            "goal": {"node": 1},
            "constraints": {"avoid_regions": [{"center": [0.0, 0.0], "radius": 1e308}]},
        },
    ),
    (
        "act",
        {
            "sensor": [0.0, 0.0],
            "goal": {"node": 1},
            "constraints": {"avoid_regions": [{"center": [0.0, 1e151], "radius": 1.0}]},
        },
    ),
]


@pytest.mark.parametrize(("route", "body"), READ_PATH)
def test_huge_values_on_the_read_path_are_invalid_requests(
    client: TestClient, learned: int, route: str, body: dict
) -> None:
    problem = assert_problem(
        client.post(f"/v1/maps/{learned}/{route}", json=body), 422, "invalid_request"
    )
    assert "1e+150" in problem["detail"], problem  # the bound in a few characters


def test_the_spec_shows_the_bounds_and_limits() -> None:
    schemas = json.loads(Path(OPENAPI_PATH).read_text())["components"]["schemas"]
    bounded = {"maximum": MAX_VALUE, "minimum": -MAX_VALUE, "type": "number"}
    assert schemas["LocateRequest"]["properties"]["sensor"]["items"] == bounded
    assert schemas["ActRequest"]["properties"]["sensor"]["items"] == bounded
    assert schemas["Observation"]["properties"]["sensor"]["items"] == bounded
    assert schemas["Region"]["properties"]["center"]["items"] == bounded
    assert schemas["Region"]["properties"]["radius"]["maximum"] == MAX_VALUE
    constraints = schemas["ConstraintsIn"]["properties"]
    assert constraints["avoid_regions"]["maxItems"] == planning_limits()["regions"]
    assert constraints["avoid_nodes"]["maxItems"] == planning_limits()["nodes"]
    assert "pattern" in schemas["MapCreate"]["properties"]["name"]


def planning_limits() -> dict[str, int]:
    from service.domain.schemas import MAX_AVOID_NODES, MAX_AVOID_REGIONS

    assert (MAX_AVOID_NODES, MAX_AVOID_REGIONS) == (10_000, 100)  # as docs/service.md says
    return {"nodes": MAX_AVOID_NODES, "regions": MAX_AVOID_REGIONS}


# ------------------------------------------------------------------ 5. one request, one worker
def _on_event_loop() -> bool:
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return False
    return True


@pytest.fixture
def where_constraints_run(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """Whether each constraint translation ran on the event loop."""
    seen: list[bool] = []
    real = planning.to_constraints

    def recording(view: Any, body: Any) -> Any:
        seen.append(_on_event_loop())
        return real(view, body)

    monkeypatch.setattr(planning, "to_constraints", recording)
    return seen


def test_constraint_translation_leaves_the_event_loop_when_it_is_not_cheap(
    client: TestClient, learned: int, where_constraints_run: list[bool]
) -> None:
    region = {"avoid_regions": [{"center": [4.0, 4.0], "radius": 0.1}]}
    many = {"avoid_nodes": [3] * (planning.QUICK_AVOID_NODES + 1)}
    for route, body in [
        ("plan", {"start": {"node": 0}, "goal": {"node": 1}, "constraints": region}),
        ("act", {"sensor": [0.0, 0.0], "goal": {"node": 1}, "constraints": region}),
        ("plan", {"start": {"node": 0}, "goal": {"node": 1}, "constraints": many}),
    ]:
        for _ in range(2):  # the second time the goal activation is cached
            r = client.post(f"/v1/maps/{learned}/{route}", json=body)
            assert r.status_code == 200, r.text
    assert where_constraints_run == [False] * 6
    del where_constraints_run[:]
    quick = {"start": {"node": 0}, "goal": {"node": 1}, "constraints": {"avoid_nodes": [3]}}
    for _ in range(2):
        assert client.post(f"/v1/maps/{learned}/plan", json=quick).status_code == 200
    assert where_constraints_run == [True, True]  # the hot path stays on the loop


def test_large_bodies_are_validated_off_the_event_loop(
    client: TestClient, learned: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    offloaded: list[int] = []
    real = bodies.run_in_threadpool

    async def recording(fn: Callable[..., Any], *args: Any) -> Any:
        offloaded.append(len(args[0]) if args else 0)
        return await real(fn, *args)

    monkeypatch.setattr(bodies, "run_in_threadpool", recording)
    small = {"start": {"node": 0}, "goal": {"node": 1}}
    assert client.post(f"/v1/maps/{learned}/plan", json=small).status_code == 200
    assert offloaded == []
    large = json.dumps({**small, "constraints": {"avoid_nodes": [3] * 10_000}}, indent=2).encode()
    assert len(large) > bodies.INLINE_BODY_BYTES
    r = client.post(f"/v1/maps/{learned}/plan", content=large, headers=JSON)
    assert r.status_code == 200, r.text
    assert offloaded == [len(large)]


@pytest.mark.parametrize(("key", "item", "limit"), [
    ("avoid_regions", {"center": [9.0, 9.0], "radius": 0.1}, 100),
    ("avoid_nodes", 3, 10_000),
])
def test_constraints_are_bounded_per_request(
    client: TestClient, learned: int, key: str, item: Any, limit: int
) -> None:
    for n, ok in ((limit, True), (limit + 1, False)):
        body = {"start": {"node": 0}, "goal": {"node": 1}, "constraints": {key: [item] * n}}
        r = client.post(f"/v1/maps/{learned}/plan", content=json.dumps(body), headers=JSON)
        if ok:
            assert r.status_code == 200, r.text
        else:
            assert_problem(r, 422, "invalid_request")


# ------------------------------------------------------------------ 6. refused before parsing
@pytest.fixture
def no_parsing(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(_text: Any) -> Any:
        raise AssertionError("the body was parsed")

    monkeypatch.setattr(ingest, "loads_strict", refuse)


def test_an_oversized_json_ingest_is_refused_unparsed(
    client: TestClient, learned: int, settings: Any, no_parsing: None
) -> None:
    limit = ingest.max_body_bytes(2, 2, settings.max_observations)
    obs = as_observations(walk(4000))
    body = json.dumps({"observations": obs}).encode()
    assert limit < len(body) <= settings.max_body_bytes
    problem = assert_problem(
        client.post(f"/v1/maps/{learned}/observations", content=body, headers=JSON),
        413,
        "body_too_large",
    )
    assert problem["limit"] == limit


@pytest.mark.parametrize("media", ["json", "ndjson"])
def test_an_ingest_of_too_many_values_is_refused_unparsed(
    client: TestClient, learned: int, settings: Any, no_parsing: None, media: str
) -> None:
    """Under the size bound, but more values than max_observations observations can hold."""
    compact = b'{"sensor":[0,0],"motor":[0,0]}'
    many = [compact] * (6 * settings.max_observations)
    one_long = [b'{"sensor":[' + b",".join([b"0"] * 12 * settings.max_observations) + b"]}"]
    for items in (many, one_long):
        if media == "json":
            body, headers = b'{"observations":[' + b",".join(items) + b"]}", JSON
        else:
            body, headers = b"\n".join(items), NDJSON
        assert len(body) <= ingest.max_body_bytes(2, 2, settings.max_observations)
        assert_problem(
            client.post(f"/v1/maps/{learned}/observations", content=body, headers=headers),
            413,
            "too_many_observations",
        )


def test_an_ndjson_ingest_of_too_many_lines_is_refused_unparsed(
    client: TestClient, learned: int, settings: Any, no_parsing: None
) -> None:
    lines = b'{"sensor": [0, 0], "motor": [0, 0]}\n' * (settings.max_observations + 1)
    assert_problem(
        client.post(f"/v1/maps/{learned}/observations", content=lines, headers=NDJSON),
        413,
        "too_many_observations",
    )


def test_blank_lines_do_not_count(client: TestClient, settings: Any) -> None:
    map_id = new_map(client)
    obs = as_observations(walk(settings.max_observations))
    body = b"\n \r\n".join(json.dumps(o).encode() for o in obs) + b"\n\n"
    r = client.post(f"/v1/maps/{map_id}/observations", content=body, headers=NDJSON)
    assert r.status_code == 200 and r.json()["accepted"] == settings.max_observations, r.text


def test_a_full_ingest_fits_the_size_bound(client: TestClient, settings: Any) -> None:
    """max_observations observations, pretty-printed at full precision, are not refused."""
    map_id = new_map(client)
    rng = np.random.default_rng(1)
    sensors = -rng.uniform(0, 1, (settings.max_observations, 2)) / 7
    obs = [{"sensor": s.tolist(), "motor": (s / 3).tolist(), "reset": False} for s in sensors]
    body = json.dumps({"observations": obs, "expected_steps": 0}, indent=4).encode()
    assert len(body) <= ingest.max_body_bytes(2, 2, settings.max_observations)
    r = client.post(f"/v1/maps/{map_id}/observations", content=body, headers=JSON)
    assert r.status_code == 200, r.text


# ------------------------------------------------------------------ 8. names
BAD_NAMES = ["a\u0000b", "\u0000", "tab\there", "line\n", "bell\u0007", "del\u007f", "c1\u0085"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_a_name_with_control_characters_is_refused(
    client: TestClient, learned: int, name: str
) -> None:
    assert_problem(
        client.post("/v1/maps", json={"name": name, "sensor_dim": 2}), 422, "invalid_request"
    )
    snap = client.get(f"/v1/maps/{learned}/snapshot").json()
    snap["graph"]["name"] = name
    assert_problem(_import(client, json.dumps(snap).encode()), 422, "invalid_snapshot")


def test_a_lone_surrogate_in_a_name_is_refused(client: TestClient) -> None:
    body = b'{"name": "a\\ud800", "sensor_dim": 2}'
    assert_problem(client.post("/v1/maps", content=body, headers=JSON), 422, "invalid_request")


def test_names_in_any_script_are_kept(client: TestClient) -> None:
    name = "Café – 地図 🗺"
    map_id = new_map(client, name)
    assert client.get(f"/v1/maps/{map_id}").json()["name"] == name
    copy_id = _import(client, client.get(f"/v1/maps/{map_id}/snapshot").content).json()["id"]
    assert client.get(f"/v1/maps/{copy_id}").json()["name"] == name
