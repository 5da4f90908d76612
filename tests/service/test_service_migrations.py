"""The schema comes from the migrations only, matches the models, and migrates down and up."""

import threading

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import inspect

from service.config import Settings
from service.main import create_app
from service.storage import db

TABLES = {"maps", "nodes", "edges"}


def _tables(engine) -> set[str]:
    return set(inspect(engine).get_table_names()) - {"alembic_version"}


def test_upgrade_check_downgrade_upgrade(empty_database_url: str) -> None:
    engine = db.make_engine(Settings(database_url=empty_database_url))
    try:
        assert _tables(engine) == set()
        db.upgrade(engine)
        assert _tables(engine) == TABLES
        assert db.current_revision(engine) == db.head_revision()
        db.check(engine)  # raises if models and migrations drift apart
        db.downgrade(engine, "base")
        assert _tables(engine) == set()
        assert db.current_revision(engine) is None
        db.upgrade(engine)
        db.check(engine)
        assert _tables(engine) == TABLES
    finally:
        engine.dispose()


def test_check_detects_drift(empty_database_url: str) -> None:
    engine = db.make_engine(Settings(database_url=empty_database_url))
    try:
        db.upgrade(engine)
        with engine.begin() as conn:
            conn.exec_driver_sql("DROP TABLE edges")
        with pytest.raises(Exception, match="New upgrade operations detected"):
            db.check(engine)
    finally:
        engine.dispose()


def test_app_migrates_on_start(empty_database_url: str) -> None:
    with TestClient(create_app(Settings(database_url=empty_database_url))) as client:
        status = client.get("/v1/status").json()
        assert status["schema_revision"] == db.head_revision()


def test_app_refuses_old_schema_without_auto_migrate(empty_database_url: str) -> None:
    settings = Settings(database_url=empty_database_url, auto_migrate=False)
    with (
        pytest.raises(db.SchemaOutdatedError, match="alembic upgrade head"),
        TestClient(create_app(settings)),
    ):
        pass
    engine = db.make_engine(settings)
    try:
        db.upgrade(engine)
    finally:
        engine.dispose()
    with TestClient(create_app(settings)) as client:
        assert client.get("/health").status_code == 200


def _all_at_once(fn, args: list) -> list[BaseException]:
    """Run ``fn(arg)`` for each arg in threads released together; the exceptions they raised."""
    start = threading.Barrier(len(args))
    errors: list[BaseException] = []

    def run(arg) -> None:
        start.wait()
        try:
            fn(arg)
        except BaseException as exc:  # collected and returned
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(arg,)) for arg in args]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    return errors


def test_workers_starting_together_migrate_once(empty_database_url: str) -> None:
    # `tgng serve --workers N` migrates before it starts the workers, but uvicorn started with
    # several workers runs `upgrade head` in each at once: on a fresh database one must migrate
    # and the others wait for it, then find nothing to do.
    engines = [db.make_engine(Settings(database_url=empty_database_url)) for _ in range(4)]
    try:
        errors = _all_at_once(db.upgrade, engines)
        assert not errors, errors
        assert _tables(engines[0]) == TABLES
        assert db.current_revision(engines[0]) == db.head_revision()
    finally:
        for e in engines:
            e.dispose()


def _connect_in_wal_mode(engine) -> None:
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"


def test_connections_opening_together_on_a_new_sqlite_file(tmp_path) -> None:
    # The first connections to a new file race to switch it to WAL mode; the losers used to get
    # "database is locked" (about one fresh file in fifteen with four at once).
    for trial in range(100):
        url = f"sqlite:///{tmp_path}/fresh-{trial}.sqlite"
        engines = [db.make_engine(Settings(database_url=url)) for _ in range(4)]
        errors = _all_at_once(_connect_in_wal_mode, engines)
        for e in engines:
            e.dispose()
        assert not errors, (trial, errors)
