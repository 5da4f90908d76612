"""POST /v1/maps/{id}/observations: whole-request transactions, resumable, validated."""

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from svc_helpers import (
    as_observations,
    assert_problem,
    library_snapshot,
    ndjson,
    new_map,
    walk,
)

NDJSON = {"content-type": "application/x-ndjson"}


def _ingest(client: TestClient, map_id: int, observations: list[dict], **extra) -> dict:
    r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": observations, **extra})
    assert r.status_code == 200, r.text
    return r.json()


def _snapshot(client: TestClient, map_id: int) -> dict:
    r = client.get(f"/v1/maps/{map_id}/snapshot")
    assert r.status_code == 200
    return r.json()


def test_ingest_learns_exactly_what_the_library_learns(client: TestClient) -> None:
    stream = walk(200, seed=1)
    map_id = new_map(client, "w")
    first = _ingest(client, map_id, as_observations(stream, 0, 120))
    assert (first["version"], first["accepted"], first["steps"]) == (2, 120, 120)
    second = _ingest(client, map_id, as_observations(stream, 120))
    assert (second["version"], second["accepted"], second["steps"]) == (3, 80, 200)
    expected = library_snapshot("w", stream, 120)
    assert _snapshot(client, map_id) == expected
    assert second["nodes"] == len(expected["nodes"]) > 1
    body = client.get(f"/v1/maps/{map_id}").json()
    assert (body["version"], body["steps"], body["nodes"], body["edges"]) == (
        3,
        200,
        second["nodes"],
        second["edges"],
    )


def test_state_survives_a_restart(make_client) -> None:
    stream = walk(150, seed=2)
    a = make_client()
    map_id = new_map(a, "r")
    _ingest(a, map_id, as_observations(stream, 0, 70))
    b = make_client()  # a new process: nothing cached, everything from the database
    _ingest(b, map_id, as_observations(stream, 70))
    assert _snapshot(b, map_id) == library_snapshot("r", stream, 70)


def test_ndjson_equals_json(client: TestClient) -> None:
    stream = walk(90, seed=3)
    a, b = new_map(client, "n"), new_map(client, "n")
    _ingest(client, a, as_observations(stream))
    r = client.post(
        f"/v1/maps/{b}/observations?expected_steps=0",
        content=b"\n" + ndjson(as_observations(stream)) + b"\n\n",
        headers=NDJSON,
    )
    assert r.status_code == 200, r.text
    assert r.json()["accepted"] == 90
    assert _snapshot(client, a) == _snapshot(client, b)


@pytest.mark.parametrize(
    ("last", "status", "code"),
    [
        ({"sensor": [1.0]}, 422, "invalid_observation"),
        ({"sensor": [1.0, "2"], "motor": [0, 0]}, 422, "invalid_observation"),
        ('{"sensor": [1.0, 1e999], "motor": [0, 0]}', 400, "malformed_json"),  # beyond float64
        ({"sensor": [1.0, 2.0], "motor": [0, 0, 0]}, 422, "invalid_observation"),
        ({"sensor": [1.0, 2.0], "motor": None}, 422, "invalid_observation"),
        ({"sensor": [1.0, 2.0], "motor": [0, 0], "reset": 1}, 422, "invalid_observation"),
        ({"sensor": [1.0, 2.0], "motor": [0, 0], "failed": "yes"}, 422, "invalid_observation"),
        ({"sensor": [1.0, 2.0], "motor": [0, 0], "speed": 3}, 422, "invalid_observation"),
        ({"motor": [0, 0]}, 422, "invalid_observation"),
        ([1.0, 2.0], 422, "invalid_observation"),
        ('{"sensor": [NaN, 1.0], "motor": [0, 0]}', 400, "malformed_json"),
        ('{"sensor": [1.0, 2.0], "motor": [0, -Infinity]}', 400, "malformed_json"),
    ],
)
@pytest.mark.parametrize("encoding", ["json", "ndjson"])
def test_bad_last_line_leaves_map_unchanged(
    client: TestClient, last: object, status: int, code: str, encoding: str
) -> None:
    stream = walk(60, seed=4)
    map_id = new_map(client)
    _ingest(client, map_id, as_observations(stream, 0, 30))
    before = client.get(f"/v1/maps/{map_id}").json()
    snap = _snapshot(client, map_id)
    good = as_observations(stream, 30, 60)
    raw = last if isinstance(last, str) else json.dumps(last)  # str: JSON text as sent
    if encoding == "json":
        text = json.dumps({"observations": [*good, "LAST"]}).replace('"LAST"', raw)
        r = client.post(
            f"/v1/maps/{map_id}/observations",
            content=text,
            headers={"content-type": "application/json"},
        )
        problem = assert_problem(r, status, code)
        if status == 422:
            assert problem["index"] == 30 and problem["line"] == 31
    else:
        r = client.post(
            f"/v1/maps/{map_id}/observations", content=ndjson(good) + raw.encode(), headers=NDJSON
        )
        problem = assert_problem(r, status, code)
        assert problem["line"] == 31 and "line 31" in problem["detail"]
    assert client.get(f"/v1/maps/{map_id}").json() == before
    assert _snapshot(client, map_id) == snap


def test_expected_steps_conflict_and_resume(client: TestClient) -> None:
    stream = walk(100, seed=5)
    map_id = new_map(client, "e")
    _ingest(client, map_id, as_observations(stream, 0, 40), expected_steps=0)
    # The client lost the answer to its second request and sends it again: only one is learned.
    _ingest(client, map_id, as_observations(stream, 40, 70), expected_steps=40)
    r = client.post(
        f"/v1/maps/{map_id}/observations",
        json={"observations": as_observations(stream, 40, 70), "expected_steps": 40},
    )
    problem = assert_problem(r, 409, "steps_mismatch")
    assert problem["current_steps"] == 70 and problem["version"] == 3
    resume = problem["current_steps"]
    _ingest(client, map_id, as_observations(stream, resume), expected_steps=resume)
    assert _snapshot(client, map_id) == library_snapshot("e", stream, 40, 70)
    r = client.post(
        f"/v1/maps/{map_id}/observations?expected_steps=5",
        content=ndjson(as_observations(stream, 0, 3)),
        headers=NDJSON,
    )
    assert_problem(r, 409, "steps_mismatch")
    r = client.post(
        f"/v1/maps/{map_id}/observations?expected_steps=5",
        json={"observations": [], "expected_steps": 6},
    )
    assert_problem(r, 422, "invalid_request")


def test_empty_stream_changes_nothing(client: TestClient) -> None:
    map_id = new_map(client)
    result = _ingest(client, map_id, [])
    assert (result["version"], result["accepted"], result["steps"]) == (1, 0, 0)
    r = client.post(f"/v1/maps/{map_id}/observations", content=b"", headers=NDJSON)
    assert r.status_code == 200 and r.json()["version"] == 1


def test_first_motor_may_be_null_only_without_previous_reading(client: TestClient) -> None:
    map_id = new_map(client)
    _ingest(client, map_id, [{"sensor": [0.0, 0.0], "motor": None}])
    r = client.post(
        f"/v1/maps/{map_id}/observations",
        json={"observations": [{"sensor": [0.5, 0.0], "motor": None}]},
    )
    problem = assert_problem(r, 422, "invalid_observation")
    assert problem["line"] == 1
    _ingest(client, map_id, [{"sensor": [0.5, 0.0], "motor": None, "reset": True}])


@pytest.mark.parametrize(
    "body",
    [
        {"observations": {"sensor": [0, 0]}},
        {"observations": [], "expected_steps": -1},
        {"observations": [], "expected_steps": "3"},
        {"observations": [], "extra": 1},
        {"data": []},
        [],
    ],
)
def test_malformed_batches(client: TestClient, body: object) -> None:
    map_id = new_map(client)
    r = client.post(f"/v1/maps/{map_id}/observations", json=body)
    assert_problem(r, 422, "invalid_request")


def test_wrong_content_type_and_malformed_json(client: TestClient) -> None:
    map_id = new_map(client)
    path = f"/v1/maps/{map_id}/observations"
    assert_problem(
        client.post(path, content=b"0,0", headers={"content-type": "text/csv"}),
        415,
        "unsupported_media_type",
    )
    assert_problem(client.post(path, content=b"{}"), 415, "unsupported_media_type")
    assert_problem(
        client.post(
            path, content=b'{"observations": [', headers={"content-type": "application/json"}
        ),
        400,
        "malformed_json",
    )
    problem = assert_problem(
        client.post(path, content=b'{"sensor": [0, 0]}\n{"sensor": [0,', headers=NDJSON),
        400,
        "malformed_json",
    )
    assert problem["line"] == 2
    assert_problem(
        client.post(path, content=b"\xff\xfe", headers={"content-type": "application/json"}),
        400,
        "malformed_json",
    )


def test_size_limits(client: TestClient) -> None:
    map_id = new_map(client)
    path = f"/v1/maps/{map_id}/observations"
    limit = client.app.state.settings.max_observations
    many = [{"sensor": [0.0, 0.0], "motor": [0.0, 0.0]}] * (limit + 1)
    problem = assert_problem(
        client.post(path, json={"observations": many}), 413, "too_many_observations"
    )
    assert problem["limit"] == limit
    assert_problem(
        client.post(path, content=ndjson(many), headers=NDJSON), 413, "too_many_observations"
    )
    big = b" " * (client.app.state.settings.max_body_bytes + 1)
    assert_problem(
        client.post(path, content=big, headers={"content-type": "application/json"}),
        413,
        "body_too_large",
    )

    def chunks():
        for _ in range(client.app.state.settings.max_body_bytes // 65536 + 2):
            yield b" " * 65536

    r = client.post(path, content=chunks(), headers={"content-type": "application/json"})
    assert_problem(r, 413, "too_large")
    assert client.get(f"/v1/maps/{map_id}").json()["version"] == 1


def test_dimensions_follow_the_map(client: TestClient) -> None:
    map_id = new_map(client, sensor_dim=3)
    client.post("/v1/maps", json={"name": "m3", "sensor_dim": 3, "motor_dim": 3})
    obs = [{"sensor": [0.0, 0.0, 0.0], "motor": None}, {"sensor": [0.5, 0, 0], "motor": [0.5, 0]}]
    assert _ingest(client, map_id, obs)["steps"] == 2
    r = client.post(
        f"/v1/maps/{map_id}/observations",
        json={"observations": [{"sensor": [0.0, 0.0], "motor": [0.0, 0.0]}]},
    )
    assert_problem(r, 422, "invalid_observation")
    assert np.isclose(client.get(f"/v1/maps/{map_id}").json()["steps"], 2)


@pytest.mark.parametrize("encoding", ["json", "ndjson"])
def test_a_failed_flag_that_is_not_a_boolean_is_named(client: TestClient, encoding: str) -> None:
    map_id = new_map(client)
    obs = [{"sensor": [0.0, 0.0], "motor": None, "reset": True},
           {"sensor": [0.0, 0.0], "motor": [1.0, 0.0], "failed": 1}]
    if encoding == "json":
        r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
    else:
        r = client.post(f"/v1/maps/{map_id}/observations", content=ndjson(obs), headers=NDJSON)
    problem = assert_problem(r, 422, "invalid_observation")
    assert "failed must be true or false" in problem["detail"] and problem["line"] == 2
