"""Persistence of maps: the map row with its learner state, node rows and edge rows.

Vectors are stored as little-endian float64 bytes, so every float round-trips bit for bit on
SQLite and PostgreSQL alike. An ingest writes only the rows whose bytes changed.
"""

import threading
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, delete, func, select
from sqlalchemy.orm import Session, sessionmaker

from service.exceptions import MapNotFound
from service.storage.models import Edge, Map, Node, utcnow

F8 = np.dtype("<f8")
# Every key of tgng.learner.TGNG.get_state(); each is persisted somewhere below.
STATE_KEYS = frozenset(
    {
        "version",
        "params",
        "nodes",
        "edges",
        "experience",
        "motors",
        "motor_dim",
        "age",
        "error",
        "previous_winner",
        "previous_input",
        "n_steps",
        "input_change",
        "n_changes",
    }
)
_NODES = Node.__table__
_EDGES = Edge.__table__


def to_blob(values: np.ndarray) -> bytes:
    """Exact bytes of a float vector."""
    return np.ascontiguousarray(values, dtype=F8).tobytes()


def from_blob(blob: bytes) -> np.ndarray:
    """The float64 vector stored by :func:`to_blob` (a fresh, writable array)."""
    return np.frombuffer(blob, dtype=F8).astype(np.float64)


def get_map(session: Session, map_id: int) -> Map:
    """The map row, or :class:`MapNotFound`."""
    row = session.get(Map, map_id)
    if row is None:
        raise MapNotFound(map_id)
    return row


def lock_map(session: Session, map_id: int) -> Map:
    """The map row, locked for this transaction (FOR UPDATE on PostgreSQL; SQLite holds its write
    lock from BEGIN IMMEDIATE), re-read from the database; or :class:`MapNotFound`."""
    stmt = select(Map).where(Map.id == map_id).with_for_update()
    row = session.execute(stmt, execution_options={"populate_existing": True}).scalar_one_or_none()
    if row is None:
        raise MapNotFound(map_id)
    return row


def current_version(session: Session | Connection, map_id: int) -> int | None:
    """The map's committed version (one primary-key lookup), or None if it does not exist."""
    return session.execute(select(Map.version).where(Map.id == map_id)).scalar_one_or_none()


def _read_one(engine: Engine, sql: str, params: tuple) -> tuple | None:
    """One row of one statement on a pooled DBAPI connection, without the ORM's per-statement
    overhead (a tenth of the time on SQLite); a connection that fails is discarded."""
    conn = engine.raw_connection()
    try:
        cursor = conn.cursor()
        cursor.execute(sql, params)
        row = cursor.fetchone()
        cursor.close()
    except Exception:
        conn.invalidate()  # never hand a broken connection to the next reader
        raise
    finally:
        conn.close()  # back to the pool, which ends any implicit transaction
    return row


def read_version(engine: Engine, map_id: int) -> int | None:
    """:func:`current_version` as the read path's one query (see :func:`_read_one`)."""
    mark = "?" if engine.dialect.paramstyle == "qmark" else "%s"
    row = _read_one(engine, f"SELECT version FROM maps WHERE id = {mark}", (map_id,))
    return None if row is None else int(row[0])


class VersionReader:
    """The committed version of a map, as the read path asks before every answer.

    On a SQLite file it keeps a connection of its own and first asks ``PRAGMA data_version``,
    SQLite's documented cache check: the number changes whenever any other connection (of any
    process) commits. While it is unchanged no commit has happened, so the versions read since
    it last changed are still the committed ones, and a check is one pragma on a connection
    already at hand instead of a query on a pooled one. Elsewhere (PostgreSQL, in-memory
    SQLite) every call is :func:`read_version`.
    """

    _MAX_KNOWN = 10_000  # versions remembered between two commits (unknown ids included)

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        url = engine.url
        self.uses_change_counter = url.get_backend_name() == "sqlite" and url.database not in (
            None,
            "",
            ":memory:",
        )
        self._lock = threading.Lock()
        self._connection: Any = None  # the pool's connection, detached: never shared
        self._data_version: int | None = None
        self._known: dict[int, int | None] = {}

    def read(self, map_id: int) -> int | None:
        """The map's committed version, or None if it does not exist."""
        if not self.uses_change_counter:
            return read_version(self._engine, map_id)
        with self._lock:
            try:
                return self._read(map_id)
            except Exception:
                self._close()  # a fresh connection next time
                raise

    def _read(self, map_id: int) -> int | None:
        if self._connection is None:
            self._connection = self._engine.raw_connection()
            self._connection.detach()
            self._data_version = None
        dbapi = self._connection.dbapi_connection
        (data_version,) = dbapi.execute("PRAGMA data_version").fetchone()
        if data_version != self._data_version or len(self._known) >= self._MAX_KNOWN:
            self._known.clear()
            self._data_version = data_version
        if map_id not in self._known:
            # Read after the counter: a commit in between makes this newer, never older, and
            # changes the counter, so the next call reads again.
            row = dbapi.execute("SELECT version FROM maps WHERE id = ?", (map_id,)).fetchone()
            self._known[map_id] = None if row is None else int(row[0])
        return self._known[map_id]

    def _close(self) -> None:
        if self._connection is not None:
            try:
                self._connection.close()
            finally:
                self._connection = None

    def close(self) -> None:
        """Close the connection of its own, if it has one."""
        with self._lock:
            self._close()


def ping(engine: Engine) -> None:
    """One round trip to the database (``SELECT 1``); raises if it is unreachable."""
    _read_one(engine, "SELECT 1", ())


def count_maps(session: Session) -> int:
    """How many maps there are."""
    return session.execute(select(func.count()).select_from(Map)).scalar_one()


def list_maps(session: Session) -> list[Map]:
    """All map rows, oldest first."""
    return list(session.execute(select(Map).order_by(Map.id)).scalars())


def create_map(
    session: Session,
    *,
    name: str,
    sensor_dim: int,
    motor_dim: int,
    params: dict[str, Any],
    state: dict[str, Any] | None = None,
) -> Map:
    """A new map row (and its node and edge rows when created from a learner state)."""
    row = Map(
        name=name,
        sensor_dim=sensor_dim,
        motor_dim=motor_dim,
        params=params,
        version=1,
        n_nodes=0,
        n_edges=0,
        n_steps=0,
        state_version=1,
        error=0.0,
        input_change=0.0,
        n_changes=0.0,
        previous_winner=-1,
        previous_input=None,
    )
    session.add(row)
    session.flush()
    if state is not None:
        save_state(session, row, None, state, bump_version=False)
    return row


def delete_map(session: Session, map_id: int) -> None:
    """Remove a map with its nodes and edges, or raise MapNotFound."""
    row = get_map(session, map_id)
    session.execute(delete(Node).where(Node.map_id == map_id))
    session.execute(delete(Edge).where(Edge.map_id == map_id))
    session.delete(row)


def empty_state(row: Map) -> dict[str, Any]:
    """The state of a map that has learned nothing (no nodes): what a fresh learner would have."""
    d, m = row.sensor_dim, row.motor_dim
    return {
        "version": int(row.state_version),
        "params": dict(row.params),
        "nodes": np.zeros((0, d)),
        "edges": np.zeros((0, 2), dtype=np.int64),
        "experience": np.zeros((0, 2)),
        "motors": np.zeros((0, 2, m)),
        "motor_dim": m,
        "age": np.zeros(0),
        "error": 0.0,
        "previous_winner": -1,
        "previous_input": None,
        "n_steps": 0,
        "input_change": 0.0,
        "n_changes": 0.0,
    }


def load_state(session: Session, row: Map) -> dict[str, Any]:
    """The learner state (``TGNG.get_state`` format) of a map, read from its rows."""
    d, m = row.sensor_dim, row.motor_dim
    node_rows = session.execute(
        select(Node.idx, Node.prototype).where(Node.map_id == row.id).order_by(Node.idx)
    ).all()
    n = len(node_rows)
    if any(idx != i for i, (idx, _) in enumerate(node_rows)):
        raise RuntimeError(f"map {row.id}: node rows are not numbered 0..{n - 1}")
    nodes = np.frombuffer(b"".join(p for _, p in node_rows), dtype=F8).astype(np.float64)
    edge_rows = session.execute(
        select(
            Edge.idx,
            Edge.source,
            Edge.target,
            Edge.exp_forward,
            Edge.exp_backward,
            Edge.age,
            Edge.motor_forward,
            Edge.motor_backward,
        )
        .where(Edge.map_id == row.id)
        .order_by(Edge.idx)
    ).all()
    e = len(edge_rows)
    if any(r.idx != i for i, r in enumerate(edge_rows)):
        raise RuntimeError(f"map {row.id}: edge rows are not numbered 0..{e - 1}")
    motors = np.frombuffer(
        b"".join(r.motor_forward + r.motor_backward for r in edge_rows), dtype=F8
    ).astype(np.float64)
    if n == 0:
        return empty_state(row)
    return {
        "version": int(row.state_version),
        "params": dict(row.params),
        "nodes": nodes.reshape(n, d),
        "edges": np.array([(r.source, r.target) for r in edge_rows], dtype=np.int64).reshape(e, 2),
        "experience": np.array(
            [(r.exp_forward, r.exp_backward) for r in edge_rows], dtype=np.float64
        ).reshape(e, 2),
        "motors": motors.reshape(e, 2, m),
        "motor_dim": m,
        "age": np.array([r.age for r in edge_rows], dtype=np.float64),
        "error": float(row.error),
        "previous_winner": int(row.previous_winner),
        "previous_input": None if row.previous_input is None else from_blob(row.previous_input),
        "n_steps": int(row.n_steps),
        "input_change": float(row.input_change),
        "n_changes": float(row.n_changes),
    }


def _changed_rows(old: np.ndarray | None, new: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices (below both lengths) of rows whose bytes differ, and how many rows old had."""
    n_old = 0 if old is None else len(old)
    n = min(n_old, len(new))
    if n == 0:
        return np.empty(0, dtype=np.int64), n_old
    a = np.ascontiguousarray(old[:n]).reshape(n, -1).view(np.uint64)
    b = np.ascontiguousarray(new[:n]).reshape(n, -1).view(np.uint64)
    return np.nonzero(np.any(a != b, axis=1))[0], n_old


def _edge_matrix(state: dict[str, Any]) -> np.ndarray:
    """One float64 row per edge holding everything stored for it, for byte comparison."""
    e = len(state["edges"])
    return np.concatenate(
        [
            np.asarray(state["edges"], dtype=np.float64).reshape(e, 2),
            np.asarray(state["experience"], dtype=np.float64).reshape(e, 2),
            np.asarray(state["age"], dtype=np.float64).reshape(e, 1),
            np.asarray(state["motors"], dtype=np.float64).reshape(e, 2 * int(state["motor_dim"])),
        ],
        axis=1,
    )


# Columns of an edge row beyond its key, in the order of :func:`_edge_values`.
EDGE_COLUMNS = (
    "source",
    "target",
    "exp_forward",
    "exp_backward",
    "age",
    "motor_forward",
    "motor_backward",
)


def _edge_values(state: dict[str, Any]) -> list[tuple]:
    """One tuple of :data:`EDGE_COLUMNS` values per edge of a state."""
    e = len(state["edges"])
    ends = np.asarray(state["edges"], dtype=np.int64).reshape(e, 2).tolist()
    exp = np.asarray(state["experience"], dtype=np.float64).reshape(e, 2).tolist()
    age = np.asarray(state["age"], dtype=np.float64).reshape(e).tolist()
    motors = np.ascontiguousarray(state["motors"], dtype=F8).reshape(e, 2, int(state["motor_dim"]))
    fwd, bwd = motors[:, 0].tobytes(), motors[:, 1].tobytes()
    w = motors.shape[2] * 8
    return [
        (u, v, a, b, g, fwd[i * w : (i + 1) * w], bwd[i * w : (i + 1) * w])
        for i, ((u, v), (a, b), g) in enumerate(zip(ends, exp, age, strict=True))
    ]


def save_state(
    session: Session,
    row: Map,
    old: dict[str, Any] | None,
    new: dict[str, Any],
    *,
    bump_version: bool = True,
) -> None:
    """Write ``new`` over the rows that hold ``old`` (None: no rows yet), touching only what
    changed, and update the map row (version + 1 unless told otherwise)."""
    unknown = set(new) - STATE_KEYS
    if unknown:  # a learner state this store would silently lose: refuse instead
        raise RuntimeError(f"learner state has keys the store does not persist: {sorted(unknown)}")
    conn = session.connection()
    mark = "?" if conn.dialect.paramstyle == "qmark" else "%s"

    def executemany(sql: str, rows: list[tuple]) -> None:
        # Plain DBAPI executemany: the ORM's per-parameter processing would cost more than
        # the database's work for the thousands of rows an ingest rewrites.
        if rows:
            conn.exec_driver_sql(sql.replace("?", mark), rows)

    nodes = np.ascontiguousarray(new["nodes"], dtype=F8)
    changed, n_old = _changed_rows(None if old is None else old["nodes"], nodes)
    n_new = len(nodes)
    proto = [nodes[i].tobytes() for i in range(n_new)]
    executemany(
        "UPDATE nodes SET prototype = ? WHERE map_id = ? AND idx = ?",
        [(proto[i], row.id, int(i)) for i in changed],
    )
    executemany(
        "INSERT INTO nodes (map_id, idx, prototype) VALUES (?, ?, ?)",
        [(row.id, i, proto[i]) for i in range(n_old, n_new)],
    )
    if n_new < n_old:
        session.execute(delete(_NODES).where(_NODES.c.map_id == row.id, _NODES.c.idx >= n_new))

    edges = _edge_matrix(new)
    changed, e_old = _changed_rows(None if old is None else _edge_matrix(old), edges)
    e_new = len(edges)
    values = _edge_values(new)
    assignments = ", ".join(f"{c} = ?" for c in EDGE_COLUMNS)
    executemany(
        f"UPDATE edges SET {assignments} WHERE map_id = ? AND idx = ?",
        [(*values[i], row.id, int(i)) for i in changed],
    )
    executemany(
        f"INSERT INTO edges (map_id, idx, {', '.join(EDGE_COLUMNS)}) "
        f"VALUES (?, ?, {', '.join('?' for _ in EDGE_COLUMNS)})",
        [(row.id, i, *values[i]) for i in range(e_old, e_new)],
    )
    if e_new < e_old:
        session.execute(delete(_EDGES).where(_EDGES.c.map_id == row.id, _EDGES.c.idx >= e_new))

    experience = np.asarray(new["experience"], dtype=np.float64).reshape(e_new, 2)
    previous_input = new["previous_input"]
    row.params = dict(new["params"])
    row.n_nodes = n_new
    row.n_edges = int(np.count_nonzero(np.any(experience > 0, axis=1)))
    row.n_steps = int(new["n_steps"])
    row.state_version = int(new.get("version", 1))
    row.error = float(new["error"])
    row.input_change = float(new.get("input_change", 0.0))
    row.n_changes = float(new.get("n_changes", 0.0))
    row.previous_winner = int(new["previous_winner"])
    row.previous_input = None if previous_input is None else to_blob(previous_input)
    if bump_version:
        row.version = row.version + 1
    row.updated_at = utcnow()
    session.flush()


def read_map_state(factory: sessionmaker[Session], map_id: int) -> tuple[Map, dict[str, Any]]:
    """The map row and its learner state, read in one snapshot-isolated transaction (so they are
    of the same version even while a writer commits); or raise MapNotFound."""
    with factory() as session:
        if session.get_bind().dialect.name == "postgresql":
            session.connection(execution_options={"isolation_level": "REPEATABLE READ"})
        row = get_map(session, map_id)
        return row, load_state(session, row)
