"""Hostile input (issue 9): every input is refused with a 4xx problem or handled, nothing breaks
a map's invariants, and every map can still be read, exported and imported again."""

import asyncio
import copy
import json
import socket
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from svc_helpers import as_observations, assert_problem, ndjson, new_map, walk

from service.api import bodies
from service.domain import ingest, planning
from service.openapi import OPENAPI_PATH
from service.storage.export import to_node_link
from tgng.learner import TGNG
from tgng.state import MAX_COUNT, MAX_VALUE, TGNGState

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
    # a fixed theta: "auto" inserts no node before it has seen the input change once
    map_id = new_map(client, theta=0.4)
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


# ------------------------------------------------------------------ 3. snapshots that lie
def _edit_learner(snap: dict, edit: Callable[[dict], None]) -> bytes:
    data = copy.deepcopy(snap)
    edit(data["graph"]["learner"])
    return json.dumps(data).encode()


def _first_prototype(value: list[float]) -> Callable[[dict], None]:
    return lambda data: data["nodes"][0].__setitem__("prototype", value)


def _set(key: str, value: Any) -> Callable[[dict], None]:
    return lambda learner: learner.__setitem__(key, value)


def _first_edge(ends: list[int], exp: tuple[float, float] = (1.0, 1.0)) -> Callable[[dict], None]:
    def edit(learner: dict) -> None:
        learner["edges"][0] = ends
        learner["experience"][0] = list(exp)

    return edit


def _duplicate_edge(learner: dict) -> None:
    for key in ("edges", "experience", "motors", "age"):
        learner[key].append(learner[key][0])
    learner["edge_ids"].append(learner["next_edge_id"])
    learner["next_edge_id"] += 1


def _last_edge_id(value: int) -> Callable[[dict], None]:
    def edit(learner: dict) -> None:
        learner["edge_ids"][-1] = value
        learner["next_edge_id"] = value + 1

    return edit


LIES = {
    "edge to a missing node": lambda n: _first_edge([0, n]),
    "edge to -1 with experience": lambda n: _first_edge([0, -1], (0.5, 0.0)),
    "duplicate edge row": lambda n: _duplicate_edge,
    "edge id 2^63": lambda n: _last_edge_id(2**63),
    "edge id 2^63 - 1 with no next id": lambda n: _last_edge_id(MAX_COUNT),
    "n_steps 2^63": lambda n: _set("n_steps", 2**63),
    "n_steps -1": lambda n: _set("n_steps", -1),
    "next_edge_id 2^64": lambda n: _set("next_edge_id", 2**64),
    "previous_winner -2": lambda n: _set("previous_winner", -2),
    "previous_winner n": lambda n: _set("previous_winner", n),
    # theta="auto" then measured an infinite input change, and refused every later ingest.
    "previous input beyond the bound": lambda n: _set("previous_input", [1e200, 0.0]),
}
OUTSIDE_LEARNER_LIES = {
    "prototype beyond the bound": _first_prototype([1e151, 0.0]),
    "prototype of a string": _first_prototype(["0", 0.0]),
}


@pytest.mark.parametrize("lie", sorted(LIES) + sorted(OUTSIDE_LEARNER_LIES))
def test_an_inconsistent_snapshot_is_refused(client: TestClient, learned: int, lie: str) -> None:
    snap = client.get(f"/v1/maps/{learned}/snapshot").json()
    maps_before = client.get("/v1/maps").json()["count"]
    if lie in LIES:
        body = _edit_learner(snap, LIES[lie](len(snap["nodes"])))
    else:
        data = copy.deepcopy(snap)
        OUTSIDE_LEARNER_LIES[lie](data)
        body = json.dumps(data).encode()
    assert_problem(_import(client, body), 422, "invalid_snapshot")
    assert client.get("/v1/maps").json()["count"] == maps_before


def test_node_link_edges_that_disagree_are_refused(client: TestClient, learned: int) -> None:
    snap = client.get(f"/v1/maps/{learned}/snapshot").json()
    doubled = copy.deepcopy(snap)
    doubled["edges"].append(doubled["edges"][0])
    assert_problem(_import(client, json.dumps(doubled).encode()), 422, "invalid_snapshot")


def test_a_step_count_at_its_limit_is_kept_and_never_wraps(
    client: TestClient, learned: int
) -> None:
    snap = client.get(f"/v1/maps/{learned}/snapshot").json()
    r = _import(client, _edit_learner(snap, _set("n_steps", MAX_COUNT)))
    assert r.status_code == 201, r.text
    copy_id = r.json()["id"]
    assert r.json()["steps"] == MAX_COUNT
    before = client.get(f"/v1/maps/{copy_id}/snapshot").content
    obs = {"observations": [{"sensor": [0.0, 0.0], "motor": [0.5, 0.0]}]}
    problem = assert_problem(
        client.post(f"/v1/maps/{copy_id}/observations", json=obs), 422, "invalid_observation"
    )
    assert str(MAX_COUNT) in problem["detail"]
    assert client.get(f"/v1/maps/{copy_id}/snapshot").content == before
    assert client.get(f"/v1/maps/{copy_id}").json()["steps"] == MAX_COUNT
    assert_round_trips(client, copy_id)


# ------------------------------------------------------------------ 4. the degree limit
def test_a_star_is_refused_before_a_learner_is_built(
    make_client: Callable[..., TestClient], monkeypatch: pytest.MonkeyPatch
) -> None:
    client = make_client(max_body_bytes=8 * 1024 * 1024)
    built: list[int] = []
    real = TGNG.from_state.__func__  # type: ignore[attr-defined]

    def counting(cls: type, state: TGNGState) -> TGNG:
        built.append(state.n_nodes)
        return real(cls, state)

    monkeypatch.setattr(TGNG, "from_state", classmethod(counting))
    body = json.dumps(star(5000)).encode()
    problem = assert_problem(_import(client, body), 422, "degree_too_large")
    assert problem["node"] == 0 and problem["degree"] == 5000 and problem["limit"] == 1000
    assert built == []
    r = _import(client, json.dumps(star(1000)).encode())  # at the limit: a map like any other
    assert r.status_code == 201, r.text
    assert_round_trips(client, r.json()["id"])


def test_the_degree_limit_is_a_setting(make_client: Callable[..., TestClient]) -> None:
    client = make_client(max_degree_import=20)
    assert_problem(_import(client, json.dumps(star(21)).encode()), 422, "degree_too_large")
    assert _import(client, json.dumps(star(20)).encode()).status_code == 201


def test_an_ingest_never_stores_a_map_that_could_not_be_imported(
    make_client: Callable[..., TestClient],
) -> None:
    client = make_client(max_degree_import=3)
    map_id = new_map(client, "hub", max_age=None, theta=0.4)
    hub, leaves = [0.0, 0.0], [[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0], [0.0, -5.0]]

    def visits(k: int) -> list[dict]:
        obs = [{"sensor": hub, "reset": True}]
        for leaf in leaves[:k]:
            obs += [{"sensor": leaf, "motor": [1.0, 0.0]}, {"sensor": hub, "motor": [-1.0, 0.0]}]
        return obs

    r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": visits(3)})
    assert r.status_code == 200, r.text
    before = client.get(f"/v1/maps/{map_id}/snapshot").content
    problem = assert_problem(
        client.post(f"/v1/maps/{map_id}/observations", json={"observations": visits(4)}),
        422,
        "degree_too_large",
    )
    assert problem["node"] == 0 and problem["degree"] == 4 and problem["limit"] == 3
    assert client.get(f"/v1/maps/{map_id}/snapshot").content == before
    assert_round_trips(client, map_id)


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
    values = ingest.max_structure(2, 2, settings.max_observations) + 1
    one_long = [b'{"sensor":[' + b",".join([b"0"] * values) + b"]}"]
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
    """max_observations observations, pretty-printed at full precision with every field, are
    not refused."""
    map_id = new_map(client)
    rng = np.random.default_rng(1)
    sensors = -rng.uniform(0, 1, (settings.max_observations, 2)) / 7
    obs = [{"sensor": s.tolist(), "motor": (s / 3).tolist(), "reset": False, "failed": False}
           for s in sensors]
    body = json.dumps({"observations": obs, "expected_steps": 0}, indent=4).encode()
    assert len(body) <= ingest.max_body_bytes(2, 2, settings.max_observations)
    assert ingest.structure(body) <= ingest.max_structure(2, 2, settings.max_observations)
    r = client.post(f"/v1/maps/{map_id}/observations", content=body, headers=JSON)
    assert r.status_code == 200, r.text


# ------------------------------------------------------------------ 7. bodies that never come
def _raw_exchange(url: str, head: bytes, pieces: list[bytes], gap_s: float) -> tuple[bytes, float]:
    """Send ``head`` then ``pieces`` ``gap_s`` apart on a raw socket; everything the server sends
    until it closes the connection, and how long after the last piece it closed."""
    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=10) as sock:
        sock.sendall(head)
        for piece in pieces:
            time.sleep(gap_s)
            sock.sendall(piece)
        sent = time.monotonic()
        data = b""
        while chunk := sock.recv(65536):  # socket.timeout after 10 s fails the test
            data += chunk
        return data, time.monotonic() - sent


def _request(path: str, length: int, extra: str = "") -> bytes:
    return (
        f"POST {path} HTTP/1.1\r\nHost: test\r\nContent-Type: application/json\r\n"
        f"{extra}Content-Length: {length}\r\n\r\n"
    ).encode()


@pytest.fixture
def slow_url(make_live_url: Callable[..., str]) -> str:
    return make_live_url(body_timeout_s=0.5)


@pytest.mark.parametrize("route", ["/v1/maps", "/v1/maps/import", "observations", "plan"])
def test_a_body_that_stops_coming_is_a_408_and_the_connection_closes(
    slow_url: str, route: str
) -> None:
    with httpx.Client(base_url=slow_url) as c:
        map_id = new_map(c)
    path = route if route.startswith("/") else f"/v1/maps/{map_id}/{route}"
    data, waited = _raw_exchange(slow_url, _request(path, 1000), [b'{"observations": ['], 0.0)
    head, _, body = data.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 408 "), data
    assert b"content-type: application/problem+json" in head.lower()
    assert b"connection: close" in head.lower()
    problem = json.loads(body)
    assert problem["status"] == 408 and problem["code"] == "request_timeout", problem
    assert 0.4 <= waited < 5, waited


def test_a_slow_but_steady_body_is_read(slow_url: str) -> None:
    body = json.dumps({"name": "slow", "sensor_dim": 2}).encode()
    pieces = [body[i : i + 8] for i in range(0, len(body), 8)]
    head = _request("/v1/maps", len(body), "Connection: close\r\n")
    data, _ = _raw_exchange(slow_url, head, pieces, 0.2)  # 1.2 s in all, 0.2 s between parts
    assert data.startswith(b"HTTP/1.1 201 "), data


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


# ------------------------------------------------------------------ 9. deletes and the write lock
def test_concurrent_deletes_all_succeed(http: httpx.Client, live_url: str) -> None:
    first = new_map(http, "d")
    obs = {"observations": as_observations(walk(60))}
    assert http.post(f"/v1/maps/{first}/observations", json=obs).status_code == 200
    snap = http.get(f"/v1/maps/{first}/snapshot").content
    ids = [first] + [_import(http, snap).json()["id"] for _ in range(119)]
    targets = ids + ids[:30]  # 150 deletes, 30 maps deleted twice at once
    barrier = threading.Barrier(len(targets), timeout=60)

    def delete(map_id: int) -> tuple[int, int]:
        with httpx.Client(base_url=live_url, timeout=60) as c:
            barrier.wait()
            return map_id, c.delete(f"/v1/maps/{map_id}").status_code

    start = time.monotonic()
    with ThreadPoolExecutor(max_workers=len(targets)) as pool:
        results = list(pool.map(delete, targets))
    assert time.monotonic() - start < 60
    by_map: dict[int, list[int]] = {}
    for map_id, status in results:
        by_map.setdefault(map_id, []).append(status)
    assert {m: s for m, s in by_map.items() if sorted(s) not in ([204], [204, 404])} == {}
    assert sum(s.count(404) for s in by_map.values()) == 30
    assert set(ids).isdisjoint(m["id"] for m in http.get("/v1/maps").json()["data"])


@pytest.fixture
def writers_wait_briefly(
    backend: str, database_url: str, make_client: Callable[..., TestClient]
) -> TestClient:
    """A client whose writers give up on the write lock after 0.2 s."""
    if backend == "sqlite":
        return make_client(sqlite_busy_timeout_s=0.2)
    url = make_url(database_url)
    options = f"{url.query.get('options', '')} -clock_timeout=200".strip()
    return make_client(
        database_url=url.update_query_dict({"options": options}).render_as_string(
            hide_password=False
        )
    )


@pytest.fixture
def hold_write_lock(
    backend: str, database_url: str
) -> Iterator[Callable[[int], Callable[[], None]]]:
    """Take the lock a writer of a map needs (SQLite's write lock, the map row on PostgreSQL)
    from outside the service; returns the function that lets it go (called at the end, too)."""
    releases: list[Callable[[], None]] = []

    def hold(map_id: int) -> Callable[[], None]:
        if backend == "sqlite":
            conn = sqlite3.connect(make_url(database_url).database, isolation_level=None)
            conn.execute("BEGIN IMMEDIATE")
            release = conn.close  # closing rolls back
        else:
            engine = create_engine(database_url)
            pg = engine.connect()
            pg.execute(text("SELECT id FROM maps WHERE id = :i FOR UPDATE"), {"i": map_id})

            def release() -> None:
                pg.close()  # closing rolls back
                engine.dispose()

        done: list[bool] = []

        def once() -> None:
            if not done:
                done.append(True)
                release()

        releases.append(once)
        return once

    yield hold
    for release in releases:
        release()


def test_a_lock_that_times_out_is_503_database_busy(
    backend: str,
    writers_wait_briefly: TestClient,
    hold_write_lock: Callable[[int], Callable[[], None]],
) -> None:
    client = writers_wait_briefly
    map_id = new_map(client)
    obs = {"observations": as_observations(walk(20))}
    assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    snap = client.get(f"/v1/maps/{map_id}/snapshot").content
    release = hold_write_lock(map_id)
    writes = [
        lambda: client.delete(f"/v1/maps/{map_id}"),
        lambda: client.post(f"/v1/maps/{map_id}/observations", json=obs),
    ]
    if backend == "sqlite":  # one write lock for the whole database
        writes += [lambda: client.post("/v1/maps", json={"name": "x", "sensor_dim": 2}),
                   lambda: _import(client, snap)]
    for write in writes:
        r = write()
        assert_problem(r, 503, "database_busy")
        assert r.headers["retry-after"] == "1"
    assert client.get(f"/v1/maps/{map_id}/snapshot").content == snap  # reads go on
    release()
    assert client.delete(f"/v1/maps/{map_id}").status_code == 204


def test_a_delete_waits_for_the_write_lock(
    http: httpx.Client, live_url: str, hold_write_lock: Callable[[int], Callable[[], None]]
) -> None:
    map_id = new_map(http)
    obs = {"observations": as_observations(walk(20))}
    assert http.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    result: dict = {}

    def delete() -> None:
        with httpx.Client(base_url=live_url, timeout=60) as c:
            result["status"] = c.delete(f"/v1/maps/{map_id}").status_code

    release = hold_write_lock(map_id)
    waiter = threading.Thread(target=delete)
    waiter.start()
    waiter.join(timeout=1.0)
    assert waiter.is_alive()  # waiting for the lock (as an ingest would), not failing
    release()
    waiter.join(timeout=60)
    assert result["status"] == 204
    assert http.get(f"/v1/maps/{map_id}").status_code == 404


# ------------------------------------------------------------------ all of issue 9, as a list
def _snap_with(edit: Callable[[dict], None]) -> Callable[[dict], bytes]:
    def make(snap: dict) -> bytes:
        data = copy.deepcopy(snap)
        edit(data)
        return json.dumps(data).encode()

    return make


def _plan(**constraints: Any) -> bytes:
    return json.dumps(
        {"start": {"node": 0}, "goal": {"node": 1}, "constraints": constraints}
    ).encode()


def _learner(key: str, value: Any) -> Callable[[dict], None]:
    return lambda d: d["graph"]["learner"].__setitem__(key, value)


def _obs(*values: float) -> bytes:
    return json.dumps({"observations": [{"sensor": list(values), "motor": [1, 0]}]}).encode()


def _nd(*values: float) -> bytes:
    return json.dumps({"sensor": list(values), "motor": [1, 0]}).encode() + b"\n"


def _edge(ends: list[int]) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        d["graph"]["learner"]["edges"][0] = ends

    return edit


def _duplicate(d: dict) -> None:
    _duplicate_edge(d["graph"]["learner"])


def _name(name: str) -> Callable[[dict], None]:
    return lambda d: d["graph"].__setitem__("name", name)


def _star(d: dict) -> None:
    d.clear()
    d.update(star(51))


ISSUE_9: list[tuple[str, str, dict, Callable[[dict], bytes], int, str]] = [
    ("observations", "json", JSON, lambda s: _obs(1e200, 0), 422, "invalid_observation"),
    ("observations", "json", JSON, lambda s: _obs(1.4e154, 0), 422, "invalid_observation"),
    ("observations", "ndjson", NDJSON, lambda s: _nd(1e200, 0), 422, "invalid_observation"),
    ("observations", "steps", JSON, lambda s: b'{"observations": [], "expected_steps": '
     + str(2**63).encode() + b"}", 409, "steps_mismatch"),
    ("plan", "sensor", JSON, lambda s: b'{"start": {"sensor": [1e200, 0]}, "goal": {"node": 0}}',
     422, "invalid_request"),
    ("act", "sensor", JSON, lambda s: b'{"sensor": [1e200, 0], "goal": {"node": 0}}',
     422, "invalid_request"),
    ("locate", "sensor", JSON, lambda s: b'{"sensor": [1e200, 0]}', 422, "invalid_request"),
    ("plan", "centre", JSON, lambda s: _plan(avoid_regions=[{"center": [1e308, 1e308],
                                                             "radius": 1}]),
     422, "invalid_request"),
    ("plan", "radius", JSON, lambda s: _plan(avoid_regions=[{"center": [0, 0], "radius": 1e308}]),
     422, "invalid_request"),
    ("plan", "regions", JSON, lambda s: _plan(avoid_regions=[{"center": [0, 0], "radius": 1}]
                                              * 2000), 422, "invalid_request"),
    ("plan", "nodes", JSON, lambda s: _plan(avoid_nodes=[0] * 10_001), 422, "invalid_request"),
    ("import", "missing", JSON, _snap_with(lambda d: _edge([0, len(d["nodes"])])(d)), 422,
     "invalid_snapshot"),
    ("import", "-1", JSON, _snap_with(_edge([0, -1])), 422, "invalid_snapshot"),
    ("import", "duplicate", JSON, _snap_with(_duplicate), 422, "invalid_snapshot"),
    ("import", "edge id", JSON, _snap_with(lambda d: d["graph"]["learner"]["edge_ids"]
                                           .__setitem__(-1, 2**63)), 422, "invalid_snapshot"),
    ("import", "n_steps", JSON, _snap_with(_learner("n_steps", 2**63)), 422, "invalid_snapshot"),
    ("import", "star", JSON, _snap_with(_star), 422, "degree_too_large"),
    ("import", "name", JSON, _snap_with(_name("x\u0000y")), 422, "invalid_snapshot"),
    ("import", "previous", JSON, _snap_with(_learner("previous_input", [0, 1e300])), 422,
     "invalid_snapshot"),
    ("maps", "name", JSON, lambda s: b'{"name": "a\\u0000b", "sensor_dim": 2}', 422,
     "invalid_request"),
    ("observations", "size", JSON, lambda s: json.dumps(
        {"observations": as_observations(walk(4000))}).encode(), 413, "body_too_large"),
    ("observations", "lines", NDJSON, lambda s: _nd(0, 0) * 501, 413, "too_many_observations"),
    ("observations", "values", JSON, lambda s: b'{"observations": [{"sensor": ['
     + b"0," * 20_000 + b'0]}]}', 413, "too_many_observations"),
]


def test_issue_9_hostile_bodies(make_client: Callable[..., TestClient]) -> None:
    client = make_client(max_degree_import=50)
    map_id = new_map(client, "target")
    stream = walk(80)
    obs = {"observations": as_observations(stream, 0, 60)}
    assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    snap_bytes = client.get(f"/v1/maps/{map_id}/snapshot").content
    snap = json.loads(snap_bytes)
    paths = {"import": "/v1/maps/import", "maps": "/v1/maps"}
    for route, what, headers, make, status, code in ISSUE_9:
        path = paths.get(route, f"/v1/maps/{map_id}/{route}")
        r = client.post(path, content=make(snap), headers=headers)
        assert r.status_code == status, (route, what, r.text)
        assert_problem(r, status, code)
        assert client.get(f"/v1/maps/{map_id}/snapshot").content == snap_bytes, (route, what)
        assert_round_trips(client, map_id)
    rest = {"observations": as_observations(stream, 60), "expected_steps": 60}
    r = client.post(f"/v1/maps/{map_id}/observations", json=rest)
    assert r.status_code == 200 and r.json()["steps"] == 80, r.text
    assert_round_trips(client, map_id)
