"""GET /health and GET /v1/status."""

from fastapi.testclient import TestClient
from sqlalchemy import create_engine
from svc_helpers import assert_problem, new_map

from service.api.deps import get_reader
from service.storage import db


def test_health_ok(client: TestClient) -> None:
    r = client.get("/health")
    assert r.status_code == 200
    assert r.json() == {"status": "ok", "database": "ok"}


def test_health_503_when_database_unreachable(client: TestClient) -> None:
    dead = create_engine("postgresql+psycopg://nobody@127.0.0.1:1/none", pool_pre_ping=False)
    client.app.dependency_overrides[get_reader] = lambda: dead
    assert_problem(client.get("/health"), 503, "database_unavailable")
    client.app.dependency_overrides.clear()
    assert client.get("/health").status_code == 200


def test_status(client: TestClient, backend: str) -> None:
    before = client.get("/v1/status").json()
    new_map(client)
    status = client.get("/v1/status").json()
    assert status["maps"] == before["maps"] + 1
    assert status["api_version"] == "1"
    assert status["database"] == backend
    assert status["schema_revision"] == db.head_revision()
    assert {"tgng", "python", "numpy"} <= set(status["build"])


def test_unknown_route_is_a_problem(client: TestClient) -> None:
    assert_problem(client.get("/v1/nothing"), 404, "not_found")
    assert_problem(client.put("/health"), 405, "method_not_allowed")
