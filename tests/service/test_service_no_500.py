"""No input produces a 500: garbage of every kind at every endpoint gets a 4xx problem (or is
valid, like an empty NDJSON stream)."""

import json

import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, new_map, walk

GARBAGE = [
    b"",
    b"null",
    b"[]",
    b"{}",
    b"0",
    b'"text"',
    b'{"a":',
    b"\xff\xfe\x00",
    b"[" * 5000 + b"]" * 5000,
    b'{"sensor": [1e308, -1e308], "motor": [0, 0]}',
    b'{"sensor": [NaN, 0]}',
    b'{"start": {"node": 99999999999999999999999}, "goal": {"node": 0}}',
    b'{"start": {"node": 1.5}, "goal": {"node": true}}',
    b'{"sensor": [0, 0], "goal": {"sensor": [0, 0]}, "constraints": {"avoid_regions": [{}]}}',
    b'{"observations": [null, 1, "x", [], {}]}',
    b'{"observations": [{"sensor": [[0, 0]], "motor": [0, 0]}]}',
    b'{"name": "x", "sensor_dim": 99999999999}',
    b'{"sources": [{"node": 99999999999999999999999}], "targets": [{"node": 0}]}',
    b'{"sources": [{"sensor": [1e999, 0]}], "targets": [[]], "gamma": -1}',
    b'{"start": {"node": 0}, "max_cost": 1e999}',
    b'{"start": {"node": 0}, "max_length": -0.0, "constraints": {"avoid_nodes": [-1]}}',
    json.dumps({"directed": True, "graph": {"format": "tgng-map", "format_version": 1}}).encode(),
]
CONTENT_TYPES = ["application/json", "application/x-ndjson", "text/plain", ""]


@pytest.fixture
def paths(client: TestClient) -> list[tuple[str, str]]:
    map_id = new_map(client)
    obs = {"observations": as_observations(walk(30))}
    assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    return [
        ("POST", "/v1/maps"),
        ("POST", "/v1/maps/import"),
        ("POST", f"/v1/maps/{map_id}/observations"),
        ("POST", f"/v1/maps/{map_id}/locate"),
        ("POST", f"/v1/maps/{map_id}/plan"),
        ("POST", f"/v1/maps/{map_id}/act"),
        ("POST", f"/v1/maps/{map_id}/table"),
        ("POST", f"/v1/maps/{map_id}/reachable"),
        ("GET", f"/v1/maps/{map_id}/snapshot?format=nope"),
        ("POST", f"/v1/maps/{map_id}/observations?expected_steps=-3"),
        ("POST", f"/v1/maps/{map_id}/observations?expected_steps=abc"),
    ]


def test_garbage_gets_a_4xx_problem(client: TestClient, paths: list[tuple[str, str]]) -> None:
    # TestClient re-raises any server error, so a 500 would fail the test loudly.
    accepted = []
    for method, path in paths:
        for body in GARBAGE:
            for ctype in CONTENT_TYPES:
                headers = {"content-type": ctype} if ctype else {}
                r = client.request(method, path, content=body, headers=headers)
                assert r.status_code < 500, (method, path, body[:60], ctype, r.text)
                if r.status_code >= 400:
                    assert r.headers["content-type"].startswith("application/problem+json")
                    problem = r.json()
                    assert problem["status"] == r.status_code and problem["code"]
                else:
                    accepted.append((path, body, ctype))
    # Only an empty stream and one observation of huge but finite numbers are valid here.
    valid = {(b"", "application/x-ndjson"), (GARBAGE[9], "application/x-ndjson")}
    assert {(b, c) for _, b, c in accepted} <= valid, accepted
