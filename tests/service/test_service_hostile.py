"""Hostile input (issue 9): every input is refused with a 4xx problem or handled, nothing breaks
a map's invariants, and every map can still be read, exported and imported again."""

import json
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, ndjson, new_map, walk

from service.domain import ingest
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
