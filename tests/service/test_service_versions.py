"""The read path's version check: every commit, by any connection, is seen by the next read."""

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, create_engine
from svc_helpers import as_observations, new_map, walk

from service.config import Settings
from service.storage import db
from service.storage.store import VersionReader


@pytest.fixture
def engine(client: TestClient, database_url: str) -> Iterator[Engine]:
    """An engine of its own on the test database (the app's client has migrated it)."""
    engine = db.make_engine(Settings(database_url=database_url), pool_size=2)
    yield engine
    engine.dispose()


def _version(client: TestClient, map_id: int) -> int:
    return client.get(f"/v1/maps/{map_id}").json()["version"]


def test_reads_follow_every_commit(
    client: TestClient, engine: Engine, backend: str, database_url: str
) -> None:
    versions = VersionReader(engine)
    assert versions.uses_change_counter == (backend == "sqlite")
    map_id = new_map(client)
    assert versions.read(map_id) == _version(client, map_id)
    stream = walk(40)
    for lo in range(0, 40, 10):
        r = client.post(
            f"/v1/maps/{map_id}/observations",
            json={"observations": as_observations(stream, lo, lo + 10)},
        )
        assert r.status_code == 200
        # The app committed on its own connections: the reader must see it at once.
        assert versions.read(map_id) == r.json()["version"] == _version(client, map_id)
        assert versions.read(map_id) == r.json()["version"]  # and again, from what it knows
    assert client.delete(f"/v1/maps/{map_id}").status_code == 204
    assert versions.read(map_id) is None
    versions.close()


def test_an_unknown_map_is_seen_once_created(client: TestClient, engine: Engine) -> None:
    versions = VersionReader(engine)
    next_id = new_map(client) + 1
    assert versions.read(next_id) is None
    assert versions.read(next_id) is None
    assert new_map(client) == next_id
    assert versions.read(next_id) == _version(client, next_id)
    versions.close()


def test_a_broken_connection_is_replaced(
    client: TestClient, engine: Engine, backend: str
) -> None:
    if backend != "sqlite":
        pytest.skip("only SQLite keeps a connection of its own")
    versions = VersionReader(engine)
    map_id = new_map(client)
    assert versions.read(map_id) == 1
    versions._connection.dbapi_connection.close()  # as if the file had gone away
    with pytest.raises(Exception, match="closed"):
        versions.read(map_id)
    assert versions.read(map_id) == 1  # a fresh connection
    versions.close()


def test_in_memory_sqlite_reads_each_time() -> None:
    engine = create_engine("sqlite://")
    assert not VersionReader(engine).uses_change_counter
    engine.dispose()
