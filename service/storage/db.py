"""Database engine, sessions and schema migrations (Alembic, from the repository's migrations/)."""

import math
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.exceptions import DatabaseBusy

MIGRATIONS_DIR = Path(__file__).resolve().parents[2] / "migrations"
# Any fixed number: PostgreSQL advisory lock taken while migrating, so workers never race.
_MIGRATION_LOCK_ID = 74_200_001


class SchemaOutdatedError(RuntimeError):
    """The database schema is not at the migrations' head and auto-migration is off."""


def make_engine(settings: Settings, *, pool_size: int | None = None) -> Engine:
    """An engine for the configured URL; SQLite gets WAL, foreign keys, BEGIN IMMEDIATE writers."""
    url = make_url(settings.database_url)
    pool = pool_options(settings, pool_size)
    if url.get_backend_name() == "sqlite":
        engine = create_engine(
            url,
            connect_args={"check_same_thread": False, "timeout": settings.sqlite_busy_timeout_s},
            **pool,
        )
        _configure_sqlite(engine, settings.sqlite_busy_timeout_s)
        return engine
    return create_engine(url, pool_pre_ping=True, **pool)


def pool_options(settings: Settings, pool_size: int | None = None) -> dict[str, Any]:
    """The QueuePool arguments of one engine: ``TGNG_POOL_SIZE`` (or ``pool_size``) kept open,
    ``TGNG_POOL_MAX_OVERFLOW`` more on a burst (default: as many), ``TGNG_POOL_TIMEOUT_S``."""
    size = pool_size or settings.pool_size
    overflow = size if settings.pool_max_overflow is None else settings.pool_max_overflow
    return {"pool_size": size, "max_overflow": overflow, "pool_timeout": settings.pool_timeout_s}


def make_reader(engine: Engine, settings: Settings) -> Engine:
    """The engine for one-statement reads (version checks, pings), with a pool of its own, so
    a read never waits for a connection held by a writer. On PostgreSQL its connections are
    autocommit (a read is one round trip: no BEGIN, no ROLLBACK, no pre-ping); on SQLite reads
    run on the event loop, one at a time, so two connections are plenty."""
    if engine.dialect.name == "sqlite":
        return make_engine(settings, pool_size=2)
    return create_engine(engine.url, isolation_level="AUTOCOMMIT", **pool_options(settings))


def _use_wal(cursor: Any, timeout_s: float) -> None:
    """Switch the database to WAL mode. On a new file, connections of several workers opening at
    once race to switch it, and the losers get "database is locked" at once (SQLite's busy
    handler does not wait on this); they retry until the winner is done, when it is a no-op."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.01)


def _ensure_ln(dbapi_connection: Any, cursor: Any) -> None:
    """Give a SQLite connection ``ln()`` where SQLite was built without its math functions:
    the view ``routing_edges`` takes logarithms (migration 9e4f6a2c8d17)."""
    try:
        cursor.execute("SELECT ln(1.0)")
    except sqlite3.OperationalError:
        dbapi_connection.create_function("ln", 1, math.log, deterministic=True)


def _configure_sqlite(engine: Engine, busy_timeout_s: float) -> None:
    """WAL mode, and let SQLAlchemy, not pysqlite, emit BEGIN, so writers can take the lock up
    front."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        _use_wal(cursor, busy_timeout_s)
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        _ensure_ln(dbapi_connection, cursor)
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        immediate = conn.get_execution_options().get("sqlite_immediate", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded objects usable after commit."""
    return sessionmaker(engine, expire_on_commit=False)


# SQLite's SQLITE_BUSY and SQLITE_LOCKED (primary result codes, the low byte of an extended
# one); PostgreSQL's lock_not_available (lock_timeout), deadlock_detected and
# serialization_failure: each a writer that may simply try again.
_SQLITE_BUSY_CODES = frozenset({5, 6})
_POSTGRES_BUSY_STATES = frozenset({"55P03", "40P01", "40001"})


def is_lock_timeout(exc: OperationalError) -> bool:
    """Whether a database error is a lock not granted (in time), rather than a fault."""
    orig = exc.orig
    code = getattr(orig, "sqlite_errorcode", None)
    if code is not None:
        return code & 0xFF in _SQLITE_BUSY_CODES
    return getattr(orig, "sqlstate", None) in _POSTGRES_BUSY_STATES


@contextmanager
def write_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transaction takes the write lock at its first statement (SQLite:
    BEGIN IMMEDIATE, waiting up to the busy timeout); a lock still not granted, at any statement
    or at the commit, is :class:`DatabaseBusy`."""
    try:
        with factory() as session:
            session.connection(execution_options={"sqlite_immediate": True})
            yield session
    except OperationalError as exc:
        if not is_lock_timeout(exc):
            raise
        raise DatabaseBusy("the database's write lock was not granted in time; try again") from exc


def alembic_config() -> Config:
    """An Alembic config pointing at the repository's migrations/ directory."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    return cfg


@contextmanager
def _migration_connection(engine: Engine) -> Iterator[Any]:
    """A connection in a transaction that holds the migration lock, so that workers starting
    together migrate one after the other (the later ones then find the schema at head): an
    advisory lock on PostgreSQL; on SQLite the write lock, taken at BEGIN IMMEDIATE (a deferred
    transaction that began before another's commit could only fail with "database is
    locked")."""
    with engine.connect() as conn:
        conn = conn.execution_options(sqlite_immediate=True)
        with conn.begin():
            if engine.dialect.name == "postgresql":
                conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _MIGRATION_LOCK_ID})
            yield conn


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Run ``alembic upgrade`` on the engine's database."""
    cfg = alembic_config()
    with _migration_connection(engine) as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def downgrade(engine: Engine, revision: str) -> None:
    """Run ``alembic downgrade`` on the engine's database."""
    cfg = alembic_config()
    with _migration_connection(engine) as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, revision)


def check(engine: Engine) -> None:
    """Run ``alembic check``: raises if the models and the migrated schema differ."""
    cfg = alembic_config()
    with engine.connect() as conn:
        cfg.attributes["connection"] = conn
        command.check(cfg)


def current_revision(engine: Engine) -> str | None:
    """The revision the database is at, or None for an empty database."""
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def head_revision() -> str | None:
    """The newest revision in migrations/."""
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def prepare_schema(engine: Engine, settings: Settings) -> None:
    """Bring the schema to head, or refuse with a clear message when auto-migration is off."""
    if settings.auto_migrate:
        upgrade(engine)
        return
    current, head = current_revision(engine), head_revision()
    if current != head:
        raise SchemaOutdatedError(
            f"database schema is at revision {current!r} but the service needs {head!r}; "
            "run `alembic upgrade head` (or start with TGNG_AUTO_MIGRATE=true)"
        )
