"""Fixtures: every service test runs once on SQLite and once on PostgreSQL."""

import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from svc_helpers import app_clients

from service.config import Settings, get_settings
from service.main import create_app

POSTGRES_URL = os.environ.get(
    "TGNG_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


def _postgres_schema_url(schema: str) -> str:
    """The test server's URL with ``search_path`` set to one schema."""
    url = make_url(POSTGRES_URL)
    return url.update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(
        hide_password=False
    )


def _ensure_postgres_database() -> None:
    """Create the test database on first use (a fresh PostgreSQL cluster has only 'postgres')."""
    url = make_url(POSTGRES_URL)
    engine = create_engine(url.set(database="postgres"), isolation_level="AUTOCOMMIT")
    try:
        with engine.connect() as conn:
            exists = conn.execute(
                text("SELECT 1 FROM pg_database WHERE datname = :d"), {"d": url.database}
            ).scalar()
            if not exists:
                conn.execute(text(f'CREATE DATABASE "{url.database}"'))
    except Exception as exc:  # environment problem: fail, never skip, the PostgreSQL half
        pytest.fail(
            f"PostgreSQL at {url.render_as_string()} is needed for the service tests: {exc}"
        )
    finally:
        engine.dispose()


def fresh_database(kind: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A new, empty database of ``kind``: a SQLite file, or a PostgreSQL schema dropped after."""
    if kind == "sqlite":
        path = tmp_path_factory.mktemp("db") / "tgng.sqlite"
        yield f"sqlite:///{path}"
        return
    schema = f"tgng_test_{uuid.uuid4().hex[:12]}"
    _ensure_postgres_database()
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        yield _postgres_schema_url(schema)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def backend(request: pytest.FixtureRequest) -> str:
    """The database backend of this run of the tests."""
    return request.param


@pytest.fixture(scope="session")
def database_url(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """One database per backend and test session, migrated by the first app that starts."""
    yield from fresh_database(backend, tmp_path_factory)


@pytest.fixture
def empty_database_url(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A database of its own, for tests that migrate up and down."""
    yield from fresh_database(backend, tmp_path_factory)


@pytest.fixture
def settings(database_url: str) -> Settings:
    """Settings for a test app (small limits, so the limit tests stay small)."""
    return Settings(database_url=database_url, max_observations=500, max_body_bytes=256 * 1024)


@pytest.fixture
def make_client(settings: Settings) -> Iterator[Callable[..., TestClient]]:
    """Start apps (each a 'worker' with its own caches) on the test database."""
    yield from app_clients(settings)


@pytest.fixture
def client(make_client: Callable[..., TestClient]) -> TestClient:
    """A client of a fresh app on the test database."""
    return make_client()


@pytest.fixture(autouse=True)
def _no_environment_settings() -> Iterator[None]:
    """Settings never leak between tests through the cached accessor."""
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


class LiveServer:
    """A uvicorn server on 127.0.0.1 in a thread, for tests that need real concurrency."""

    def __init__(self, app: FastAPI) -> None:
        config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> str:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("test server did not start")
            time.sleep(0.01)
        port = self.server.servers[0].sockets[0].getsockname()[1]
        return f"http://127.0.0.1:{port}"

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


@pytest.fixture
def live_url(settings: Settings) -> Iterator[str]:
    """Base URL of a real server on the test database."""
    with LiveServer(create_app(settings)) as url:
        yield url


@pytest.fixture
def make_live_url(settings: Settings) -> Iterator[Callable[..., str]]:
    """Start real servers on the test database with settings overridden; their base URLs."""
    servers: list[LiveServer] = []

    def make(**overrides: Any) -> str:
        server = LiveServer(create_app(settings.model_copy(update=overrides)))
        url = server.__enter__()
        servers.append(server)
        return url

    yield make
    for server in servers:
        server.__exit__(None, None, None)


@pytest.fixture
def http(live_url: str) -> Iterator[httpx.Client]:
    """An HTTP client of the live server."""
    with httpx.Client(base_url=live_url, timeout=60) as c:
        yield c
