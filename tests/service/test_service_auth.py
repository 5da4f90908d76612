"""API keys: scopes, 401/403, the loopback no-key mode, the per-process cache and revocation,
the `tgng keys` commands, the spec's security; and the limits (CORS, rate limit, shedding)."""

import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import anyio
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session
from svc_helpers import app_clients, as_observations, assert_problem, walk

from service.api.security import LoadShed, is_local
from service.config import Settings
from service.domain.auth import SCOPES, grants, required_scope
from service.storage import db, keys
from tgng.cli import main


@pytest.fixture
def auth_settings(empty_database_url: str) -> Settings:
    """A database of its own: keys made here must not lock the other tests' database."""
    return Settings(database_url=empty_database_url, auth_cache_ttl_s=0.3)


@pytest.fixture
def start(auth_settings: Settings) -> Iterator[Callable[..., TestClient]]:
    """Start an app ('a worker') on the test's own database."""
    yield from app_clients(auth_settings)


def make_key(settings: Settings, scope: str, name: str = "test") -> tuple[int, str]:
    """A new key in the (migrated) database: its id and token."""
    engine = db.make_engine(settings, pool_size=1)
    try:
        with Session(engine) as session:
            row, token = keys.create_key(session, name, scope)
            session.commit()
            return row.id, token
    finally:
        engine.dispose()


def revoke(settings: Settings, ref: str) -> None:
    engine = db.make_engine(settings, pool_size=1)
    try:
        with Session(engine) as session:
            assert keys.revoke_key(session, ref) is not None
            session.commit()
    finally:
        engine.dispose()


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _map_with_nodes(client: TestClient, headers: dict[str, str]) -> int:
    r = client.post("/v1/maps", json={"name": "m", "sensor_dim": 2}, headers=headers)
    assert r.status_code == 201, r.text
    map_id = r.json()["id"]
    body = {"observations": as_observations(walk(60))}
    r = client.post(f"/v1/maps/{map_id}/observations", json=body, headers=headers)
    assert r.status_code == 200, r.text
    return map_id


PLAN = {"start": {"node": 0}, "goal": {"node": 1}}


def test_scopes_nest_and_each_route_needs_its_scope() -> None:
    assert [s for s in SCOPES if grants("write", s)] == ["read", "write"]
    assert all(grants("admin", s) for s in SCOPES) and not grants("read", "write")
    assert required_scope("GET", "/health") is None and required_scope("GET", "/docs") is None
    assert required_scope("GET", "/docs/assets/swagger-ui.css") is None
    assert required_scope("GET", "/v1/maps") == "read"
    assert required_scope("POST", "/v1/maps/3/plan") == "read"
    assert required_scope("POST", "/v1/maps/3/observations") == "write"
    assert required_scope("POST", "/v1/maps/import") == "write"
    assert required_scope("DELETE", "/v1/maps/3") == "admin"


def test_no_key_on_loopback_is_open_and_elsewhere_refused(start: Callable[..., TestClient]) -> None:
    client = start()
    assert client.get("http://127.0.0.1/v1/maps").status_code == 200
    assert client.get("/v1/maps").status_code == 200  # the in-process transport is local
    r = client.get("http://10.1.2.3/v1/maps")
    assert_problem(r, 401, "unauthorized")
    assert "tgng keys create" in r.json()["detail"]
    assert client.get("http://10.1.2.3/health").status_code == 200
    assert start(insecure=True).get("http://10.1.2.3/v1/maps").status_code == 200
    assert is_local(("::1", 1)) and is_local(None) and not is_local(("192.168.0.2", 80))


def test_once_a_key_exists_anonymous_and_wrong_keys_are_401(
    start: Callable[..., TestClient], auth_settings: Settings
) -> None:
    client = start()  # migrates
    _, token = make_key(auth_settings, "read")
    client = start()  # a worker started after the key
    for headers in ({}, bearer("tgng_AAAAAAAA_" + "x" * 43), bearer("nonsense"),
                    {"Authorization": "Basic dXNlcjpwYXNz"}):
        r = client.get("/v1/maps", headers=headers)
        assert_problem(r, 401, "unauthorized")
        assert r.headers["www-authenticate"].startswith("Bearer")
    assert client.get("/v1/maps", headers=bearer(token + "x")).headers[
        "www-authenticate"
    ] == 'Bearer error="invalid_token"'
    assert_problem(client.delete("/v1/maps/1"), 401, "unauthorized")
    assert_problem(client.post("/v1/maps/1/plan", json=PLAN), 401, "unauthorized")
    # Public: liveness, the spec and the docs.
    for path in ("/health", "/openapi.json", "/docs", "/redoc"):
        assert client.get(path).status_code == 200, path
    assert client.get("/v1/maps", headers=bearer(token)).status_code == 200


def test_each_scope_reaches_its_routes_and_no_others(
    start: Callable[..., TestClient], auth_settings: Settings
) -> None:
    start()
    tokens = {scope: make_key(auth_settings, scope)[1] for scope in SCOPES}
    client = start()
    read, write, admin = (bearer(tokens[s]) for s in SCOPES)
    map_id = _map_with_nodes(client, write)
    for headers in (read, write, admin):
        assert client.get("/v1/maps", headers=headers).status_code == 200
        assert client.get(f"/v1/maps/{map_id}", headers=headers).status_code == 200
        assert client.get("/v1/status", headers=headers).status_code == 200
        assert client.get(f"/v1/maps/{map_id}/snapshot", headers=headers).status_code == 200
        for route, body in (
            ("plan", PLAN),
            ("locate", {"sensor": [0.0, 0.0], "k": 1}),
            ("act", {"sensor": [0.0, 0.0], "goal": {"node": 1}}),
        ):
            r = client.post(f"/v1/maps/{map_id}/{route}", json=body, headers=headers)
            assert r.status_code == 200, (route, r.text)
    snapshot = client.get(f"/v1/maps/{map_id}/snapshot", headers=read).json()
    r = client.post("/v1/maps", json={"name": "x", "sensor_dim": 2}, headers=read)
    body = assert_problem(r, 403, "forbidden")
    assert body["scope"] == "read" and body["required_scope"] == "write"
    assert_problem(client.post("/v1/maps/import", json=snapshot, headers=read), 403, "forbidden")
    obs = {"observations": as_observations(walk(5))}
    r = client.post(f"/v1/maps/{map_id}/observations", json=obs, headers=read)
    assert_problem(r, 403, "forbidden")
    copy = client.post("/v1/maps/import", json=snapshot, headers=write)
    assert copy.status_code == 201, copy.text
    r = client.delete(f"/v1/maps/{map_id}", headers=write)
    assert assert_problem(r, 403, "forbidden")["required_scope"] == "admin"
    assert_problem(client.delete(f"/v1/maps/{map_id}", headers=read), 403, "forbidden")
    assert client.delete(f"/v1/maps/{map_id}", headers=admin).status_code == 204
    assert client.delete(f"/v1/maps/{copy.json()['id']}", headers=admin).status_code == 204


def test_a_key_made_while_running_works_at_once_and_ends_anonymous_access(
    start: Callable[..., TestClient], auth_settings: Settings
) -> None:
    client = start()
    assert client.get("/v1/maps").status_code == 200  # open: no key yet
    _, token = make_key(auth_settings, "write")
    assert client.get("/v1/maps", headers=bearer(token)).status_code == 200  # the next request
    # The worker saw a key: anonymous requests end now (at most auth_cache_ttl_s otherwise).
    assert_problem(client.get("/v1/maps"), 401, "unauthorized")
    other = start()  # a worker that has not seen the key learns within the TTL
    time.sleep(0.35)
    assert_problem(other.get("/v1/maps"), 401, "unauthorized")


def test_verified_keys_are_cached_and_revocation_propagates_within_the_ttl(
    start: Callable[..., TestClient], auth_settings: Settings
) -> None:
    start()
    key_id, token = make_key(auth_settings, "read")
    client = start()
    auth = client.app.state.auth  # type: ignore[attr-defined]
    lookups = []
    verify = auth.lookup
    auth.lookup = lambda t: lookups.append(time.monotonic()) or verify(t)
    map_id = _map_with_nodes(client, bearer(make_key(auth_settings, "write")[1]))
    lookups.clear()
    for _ in range(20):  # the hot path: no database round trip for a cached key
        r = client.post(f"/v1/maps/{map_id}/plan", json=PLAN, headers=bearer(token))
        assert r.status_code == 200
    # One lookup per cache lifetime at most (one in all, unless a loaded machine made the 20
    # plans outlast it): a key is never looked up again while its verification is cached.
    ttl = auth_settings.auth_cache_ttl_s
    assert lookups and all(b - a >= ttl for a, b in zip(lookups, lookups[1:], strict=False))
    revoke(auth_settings, str(key_id))
    time.sleep(0.35)
    r = client.post(f"/v1/maps/{map_id}/plan", json=PLAN, headers=bearer(token))
    assert_problem(r, 401, "unauthorized")
    assert_problem(start().get("/v1/maps", headers=bearer(token)), 401, "unauthorized")
    # Revoking every key does not open the service again.
    assert_problem(start().get("/v1/maps"), 401, "unauthorized")


def test_the_spec_declares_the_bearer_scheme_and_each_operations_scope(
    start: Callable[..., TestClient],
) -> None:
    spec = start().get("/openapi.json").json()
    scheme = spec["components"]["securitySchemes"]["HTTPBearer"]
    assert scheme["type"] == "http" and scheme["scheme"] == "bearer"
    for path, operations in spec["paths"].items():
        for method, op in operations.items():
            needed = required_scope(method.upper(), path)
            if needed is None:
                assert op["security"] == [], path
            else:
                assert op["security"] == [{"HTTPBearer": [needed]}], (method, path)
                assert {"401", "403"} <= set(op["responses"])
    assert spec["paths"]["/health"]["get"]["security"] == []
    assert spec["paths"]["/v1/maps/{map_id}"]["delete"]["security"] == [{"HTTPBearer": ["admin"]}]


# ---------------------------------------------------------------------------------- the CLI


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(argv)
    except SystemExit as exc:
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture
def cli_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """The commands set these for their workers: restored (to unset) after the test."""
    for name in ("TGNG_DATABASE_URL", "TGNG_INSECURE"):
        monkeypatch.setenv(name, "")  # records the value to restore
        monkeypatch.delenv(name)


def test_keys_create_list_revoke(
    cli_env: None, auth_settings: Settings, start: Callable[..., TestClient],
    capsys: pytest.CaptureFixture[str],
) -> None:
    url = ["--database-url", auth_settings.database_url]
    status, out, err = _cli(["keys", "create", "--scope", "write", "--name", "ci", *url], capsys)
    assert status == 0 and "created key 1" in err and "scope write" in err
    token = out.strip()
    assert keys.parse_prefix(token) is not None and len(out.splitlines()) == 1
    status, out2, _ = _cli(["keys", "create", *url], capsys)
    second = out2.strip()
    client = start()
    assert client.post("/v1/maps", json={"name": "a", "sensor_dim": 2},
                       headers=bearer(token)).status_code == 201
    status, listing, _ = _cli(["keys", "list", *url], capsys)
    assert status == 0 and token not in listing and second not in listing
    assert token.split("_")[1] in listing and "write" in listing and "ci" in listing
    assert "read" in listing.splitlines()[2]
    status, out, _ = _cli(["keys", "revoke", "1", *url], capsys)
    assert status == 0 and out.startswith("revoked key 1")
    prefix = "tgng_" + second.split("_")[1]
    status, out, _ = _cli(["keys", "revoke", prefix, *url], capsys)
    assert status == 0 and out.startswith("revoked key 2")
    _, listing, _ = _cli(["keys", "list", *url], capsys)
    assert all(line.split()[3] != "-" for line in listing.splitlines()[1:])
    status, out, err = _cli(["keys", "revoke", "nosuch", *url], capsys)
    assert status == 1 and len(err.splitlines()) == 1
    assert err.startswith("tgng keys: error: no key with id or prefix 'nosuch'")
    time.sleep(0.35)
    assert_problem(client.get("/v1/maps", headers=bearer(token)), 401, "unauthorized")


def test_keys_name_an_unusable_database(
    cli_env: None, tmp_path: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path}/no/such/folder/x.sqlite"
    status, _, err = _cli(["keys", "list", "--database-url", url], capsys)
    assert status == 1 and len(err.splitlines()) == 1 and "cannot open the database" in err
    with pytest.raises(Exception, match="unable to open database file"):  # --debug: raised
        main(["keys", "list", "--debug", "--database-url", url])


def test_serve_refuses_a_public_address_without_a_key(
    cli_env: None, auth_settings: Settings, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import uvicorn

    runs: list[dict[str, Any]] = []
    monkeypatch.setattr(uvicorn, "run", lambda *a, **kw: runs.append(kw))
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    url = ["--database-url", auth_settings.database_url, "--port", str(port)]
    status, _, err = _cli(["serve", "--host", "0.0.0.0", *url], capsys)
    assert status == 1 and len(err.splitlines()) == 1 and not runs
    assert "no API key exists" in err and "--insecure" in err
    status, _, err = _cli(["serve", "--host", "127.0.0.1", *url], capsys)
    assert status == 0 and len(runs) == 1
    assert err.splitlines() == [line for line in err.splitlines() if "warning" in line]
    assert err.startswith("tgng serve: warning: no API key exists")
    status, _, err = _cli(["serve", "--host", "0.0.0.0", "--insecure", *url], capsys)
    assert status == 0 and len(runs) == 2 and "--insecure" in err
    monkeypatch.delenv("TGNG_INSECURE")
    make_key(auth_settings, "admin")
    status, _, err = _cli(["serve", "--host", "0.0.0.0", *url], capsys)
    assert status == 0 and len(runs) == 3 and "warning" not in err


# ---------------------------------------------------------------------------------- limits


def test_cors_is_off_by_default_and_configurable(start: Callable[..., TestClient]) -> None:
    origin = {"Origin": "https://app.example"}
    assert "access-control-allow-origin" not in start().get("/health", headers=origin).headers
    client = start(cors_origins="https://app.example, https://other.example")
    r = client.get("/health", headers=origin)
    assert r.headers["access-control-allow-origin"] == "https://app.example"
    preflight = {**origin, "Access-Control-Request-Method": "POST",
                 "Access-Control-Request-Headers": "authorization"}
    r = client.options("http://10.1.2.3/v1/maps", headers=preflight)  # no key needed
    assert r.status_code == 200
    assert "authorization" in r.headers["access-control-allow-headers"].lower()
    r = client.get("/health", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in r.headers


def test_rate_limit_per_key_answers_429_with_retry_after(
    start: Callable[..., TestClient], auth_settings: Settings
) -> None:
    start()
    _, token = make_key(auth_settings, "read")
    _, other = make_key(auth_settings, "read")
    client = start(rate_limit_per_s=0.5, rate_limit_burst=3)
    for _ in range(3):
        assert client.get("/v1/maps", headers=bearer(token)).status_code == 200
    r = client.get("/v1/maps", headers=bearer(token))
    body = assert_problem(r, 429, "rate_limited")
    assert r.headers["retry-after"] == "2" and body["retry_after"] == 2
    assert client.get("/v1/maps", headers=bearer(other)).status_code == 200  # per key
    assert client.get("/health").status_code == 200


def test_load_shedding_answers_503_past_the_requests_in_flight() -> None:
    release = anyio.Event()
    answers: list[tuple[int, dict[str, str]]] = []

    async def slow(scope: Any, receive: Any, send: Any) -> None:
        await release.wait()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    shed = LoadShed(slow, limit=2)

    async def request() -> None:
        sent: list[Any] = []

        async def send(message: Any) -> None:
            sent.append(message)

        async def receive() -> Any:
            return {"type": "http.request", "body": b""}

        scope = {"type": "http", "method": "GET", "path": "/v1/maps", "headers": []}
        await shed(scope, receive, send)
        headers = {k.decode(): v.decode() for k, v in sent[0].get("headers", [])}
        answers.append((sent[0]["status"], headers))

    async def run() -> None:
        async with anyio.create_task_group() as tg:
            tg.start_soon(request)
            tg.start_soon(request)
            await anyio.sleep(0.05)
            await request()  # the third, while two are in flight
            release.set()

    anyio.run(run)
    assert answers[0][0] == 503 and answers[0][1]["retry-after"] == "1"
    assert sorted(status for status, _ in answers[1:]) == [200, 200]
    assert shed.in_flight == 0


def test_load_shedding_is_a_setting(start: Callable[..., TestClient]) -> None:
    client = start(max_in_flight=1)
    assert client.get("/v1/maps").status_code == 200  # the count returns to 0 after each
    assert client.get("/v1/maps").status_code == 200
    shed = [m for m in client.app.user_middleware if m.cls is LoadShed]  # type: ignore[attr-defined]
    assert len(shed) == 1 and shed[0].kwargs == {"limit": 1}
    assert not [m for m in start().app.user_middleware if m.cls is LoadShed]  # type: ignore[attr-defined]


def test_a_database_that_does_not_answer_a_key_check_is_503(
    start: Callable[..., TestClient], auth_settings: Settings
) -> None:
    start()
    _, token = make_key(auth_settings, "read")
    client = start()
    auth = client.app.state.auth  # type: ignore[attr-defined]

    def down(_token: str) -> None:
        raise OSError("connection refused")

    auth.lookup = down
    assert_problem(client.get("/v1/maps", headers=bearer(token)), 503, "database_unavailable")
