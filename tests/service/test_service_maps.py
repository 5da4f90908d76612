"""Creating, listing, reading and deleting maps, and their validation errors."""

import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, new_map, walk

from tgng.learner import TGNG


def test_create_with_defaults(client: TestClient) -> None:
    r = client.post("/v1/maps", json={"name": "lab", "sensor_dim": 3})
    assert r.status_code == 201
    body = r.json()
    assert r.headers["location"] == f"/v1/maps/{body['id']}"
    assert body["name"] == "lab" and body["sensor_dim"] == 3 and body["motor_dim"] == 2
    assert body["params"] == TGNG().get_params()
    assert (body["version"], body["nodes"], body["edges"], body["steps"]) == (1, 0, 0, 0)
    assert body["created_at"] == body["updated_at"]  # one moment, never updated before created


def test_create_with_params_read_list_delete(client: TestClient) -> None:
    map_id = new_map(client, "p", theta=0.3, association="trajectory")
    body = client.get(f"/v1/maps/{map_id}").json()
    assert body["params"]["theta"] == 0.3 and body["params"]["association"] == "trajectory"
    listed = client.get("/v1/maps").json()
    assert listed["count"] == len(listed["data"])
    assert map_id in [m["id"] for m in listed["data"]]
    r = client.delete(f"/v1/maps/{map_id}")
    assert r.status_code == 204 and r.content == b""
    assert_problem(client.get(f"/v1/maps/{map_id}"), 404, "map_not_found")
    assert_problem(client.delete(f"/v1/maps/{map_id}"), 404, "map_not_found")
    assert map_id not in [m["id"] for m in client.get("/v1/maps").json()["data"]]


def test_delete_removes_rows_and_cached_views(client: TestClient) -> None:
    map_id = new_map(client)
    client.post(f"/v1/maps/{map_id}/observations", json={"observations": as_observations(walk(30))})
    assert client.post(f"/v1/maps/{map_id}/locate", json={"sensor": [0, 0]}).status_code == 200
    assert client.delete(f"/v1/maps/{map_id}").status_code == 204
    assert_problem(
        client.post(f"/v1/maps/{map_id}/locate", json={"sensor": [0, 0]}), 404, "map_not_found"
    )
    assert_problem(client.get(f"/v1/maps/{map_id}/snapshot"), 404, "map_not_found")


def test_ids_are_not_reused(client: TestClient) -> None:
    first = new_map(client)
    client.delete(f"/v1/maps/{first}")
    assert new_map(client) > first


@pytest.mark.parametrize(
    ("body", "code"),
    [
        ({"name": "x", "sensor_dim": 2, "params": {"delta": 2.0}}, "invalid_params"),
        ({"name": "x", "sensor_dim": 2, "params": {"theta": "often"}}, "invalid_params"),
        ({"name": "x", "sensor_dim": 2, "params": {"theta": -1}}, "invalid_params"),
        ({"name": "x", "sensor_dim": 2, "params": {"association": "all"}}, "invalid_params"),
        ({"name": "x", "sensor_dim": 2, "params": {"gamma": 0.5}}, "invalid_request"),
        ({"name": "x", "sensor_dim": 2, "params": {"delta": "0.1"}}, "invalid_request"),
        ({"name": "x", "sensor_dim": 0}, "invalid_request"),
        ({"name": "x", "sensor_dim": 2, "motor_dim": 0}, "invalid_request"),
        ({"name": "x", "sensor_dim": 2.5}, "invalid_request"),
        ({"name": "", "sensor_dim": 2}, "invalid_request"),
        ({"sensor_dim": 2}, "invalid_request"),
        ({"name": "x", "sensor_dim": 2, "colour": "red"}, "invalid_request"),
        ([1, 2], "invalid_request"),
    ],
)
def test_create_rejects_bad_bodies(client: TestClient, body: object, code: str) -> None:
    before = client.get("/v1/maps").json()["count"]
    assert_problem(client.post("/v1/maps", json=body), 422, code)
    assert client.get("/v1/maps").json()["count"] == before


def test_create_rejects_malformed_json_and_content_type(client: TestClient) -> None:
    bad = client.post(
        "/v1/maps", content=b'{"name": "x",', headers={"content-type": "application/json"}
    )
    assert_problem(bad, 400, "malformed_json")
    nan = client.post(
        "/v1/maps",
        content=b'{"name": "x", "sensor_dim": 2, "params": {"delta": NaN}}',
        headers={"content-type": "application/json"},
    )
    # This body is parsed by FastAPI, which takes NaN as a number: the learner rejects it.
    problem = assert_problem(nan, 422, "invalid_params")
    assert problem["detail"] == "delta must be in (0, 1], got nan"
    text = client.post("/v1/maps", content=b"name=x", headers={"content-type": "text/plain"})
    assert assert_problem(text, 422, "invalid_request")["errors"][0]["loc"] == ["body"]


@pytest.mark.parametrize("map_id", ["abc", "0", "-1", "99999999999999999999", "2147483648"])
def test_bad_map_ids(client: TestClient, map_id: str) -> None:
    assert_problem(client.get(f"/v1/maps/{map_id}"), 422, "invalid_request")


def test_unknown_map(client: TestClient) -> None:
    for method, path, body in [
        ("GET", "/v1/maps/2147483647", None),
        ("DELETE", "/v1/maps/2147483647", None),
        ("POST", "/v1/maps/2147483647/observations", {"observations": []}),
        ("POST", "/v1/maps/2147483647/locate", {"sensor": [0, 0]}),
        ("POST", "/v1/maps/2147483647/plan", {"start": {"node": 0}, "goal": {"node": 1}}),
        ("POST", "/v1/maps/2147483647/act", {"sensor": [0, 0], "goal": {"node": 1}}),
        ("GET", "/v1/maps/2147483647/snapshot", None),
    ]:
        assert_problem(client.request(method, path, json=body), 404, "map_not_found")


def test_timestamps_are_utc_after_a_reload(make_client) -> None:
    a = make_client()
    created = a.post("/v1/maps", json={"name": "t", "sensor_dim": 2}).json()
    again = make_client().get(f"/v1/maps/{created['id']}").json()
    assert again["created_at"] == created["created_at"]
    assert created["created_at"].endswith(("Z", "+00:00"))
