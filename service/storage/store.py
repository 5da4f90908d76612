"""Persistence of maps: the map row with its learner state, node rows and edge rows.

A :class:`tgng.state.TGNGState` maps to rows here and only here, once in each direction
(:func:`load_state`; :func:`insert_state` and :func:`write_changes`): nodes by index, edges by
their stable id, the state's scalars into the map row's ``learner`` JSON beside the typed
columns (params, dimensions, step count). Vectors are little-endian float64 bytes, so every
float round-trips bit for bit on SQLite and PostgreSQL alike. An ingest writes the rows the
learner reports changed (``TGNG.take_changes``) and nothing else.
"""

import threading
from collections.abc import Iterable
from typing import Any, cast

import numpy as np
from sqlalchemy import Connection, Engine, delete, func, select
from sqlalchemy.orm import Session, sessionmaker

from service.exceptions import MapNotFound
from service.storage.models import Base, Edge, Map, Node, utcnow
from tgng.state import StateChanges, TGNGState

F8 = np.dtype("<f8")
# Scalars of TGNGState kept in typed columns of the map row; the others go to ``maps.learner``.
_COLUMN_SCALARS = ("params", "sensor_dim", "motor_dim", "n_steps")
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


def _read_one(engine: Engine, sql: str, params: tuple[Any, ...]) -> tuple[Any, ...] | None:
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


def create_map(session: Session, *, name: str, state: TGNGState) -> Map:
    """A new map row holding ``state`` (an empty one, or an imported map's), with its rows."""
    row = Map(name=name, version=1)
    session.add(row)
    _write_header(row, state)
    row.created_at = row.updated_at  # one moment: a new map was never updated after it began
    session.flush()
    insert_state(session, row, state)
    return row


def delete_map(session: Session, map_id: int) -> None:
    """Remove a map with its nodes and edges, or raise MapNotFound; the map row is locked first
    (:func:`lock_map`), as an ingest locks it, so a delete waits for a running ingest and a
    second delete of the map finds it gone."""
    row = lock_map(session, map_id)
    session.execute(delete(Node).where(Node.map_id == map_id))
    session.execute(delete(Edge).where(Edge.map_id == map_id))
    session.delete(row)


# --------------------------------------------------------------------- rows -> state
_EDGE_SELECT = (
    Edge.id,
    Edge.source,
    Edge.target,
    Edge.exp_forward,
    Edge.exp_backward,
    Edge.age,
    Edge.motor_forward,
    Edge.motor_backward,
)


def _fetch_array(session: Session, sql: str, map_id: int, dtype: np.dtype) -> np.ndarray:
    """Every row of one statement on the session's own DBAPI connection (so in its transaction),
    as a structured array of ``dtype`` filled row by row from the driver's tuples: SQLAlchemy's
    processing of each row, or a Python object per value kept until the end, would cost
    several times the database's work for the hundreds of thousands of rows of a large map."""
    conn = session.connection()
    mark = "?" if conn.dialect.paramstyle == "qmark" else "%s"
    cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    try:
        cursor.execute(sql.replace("?", mark), (map_id,))
        return np.fromiter(cast(Iterable[Any], cursor), dtype=dtype)  # DB-API cursors iterate
    finally:
        cursor.close()


def _joined(blobs: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """The float64 vectors of a column of blobs (an object array), as one array of ``shape``."""
    return np.frombuffer(b"".join(blobs), dtype=F8).reshape(shape)


# Node and edge rows as :func:`load_state` reads them (blobs as bytes objects, so that a blob
# of the wrong length fails the reshape of their whole).
_NODE_ROW = np.dtype([("idx", np.int64), ("prototype", object)])
_EDGE_ROW = np.dtype(
    [(c.key, np.int64) for c in _EDGE_SELECT[:3]]
    + [(c.key, np.float64) for c in _EDGE_SELECT[3:6]]
    + [(c.key, object) for c in _EDGE_SELECT[6:]]
)


def load_state(session: Session, row: Map) -> TGNGState:
    """The learner state of a map, read from its rows (not validated here: the learner does,
    and every state was validated before it was written)."""
    d, m = row.sensor_dim, row.motor_dim
    nodes = _fetch_array(
        session, "SELECT idx, prototype FROM nodes WHERE map_id = ? ORDER BY idx", row.id,
        _NODE_ROW,
    )
    n = len(nodes)
    if not np.array_equal(nodes["idx"], np.arange(n)):
        raise RuntimeError(f"map {row.id}: node rows are not numbered 0..{n - 1}")
    columns = ", ".join(c.key for c in _EDGE_SELECT)
    edges = _fetch_array(
        session, f"SELECT {columns} FROM edges WHERE map_id = ? ORDER BY id", row.id, _EDGE_ROW
    )
    e = len(edges)
    motors = np.empty((e, 2, m), dtype=np.float64)
    motors[:, 0] = _joined(edges["motor_forward"], (e, m))
    motors[:, 1] = _joined(edges["motor_backward"], (e, m))
    scalars = dict(row.learner)
    prev = scalars.pop("previous_input", None)
    return TGNGState.adopt(
        **{k: getattr(row, k) for k in _COLUMN_SCALARS},
        **scalars,
        previous_input=None if prev is None else np.array(prev, dtype=np.float64),
        nodes=_joined(nodes["prototype"], (n, d)).copy(),
        edge_ids=edges["id"].copy(),
        edges=np.stack([edges["source"], edges["target"]], axis=1),
        experience=np.stack([edges["exp_forward"], edges["exp_backward"]], axis=1),
        age=edges["age"].copy(),
        motors=motors,
    )


# --------------------------------------------------------------------- state -> rows
#: Rows per INSERT statement of :meth:`_Writer.insert` (and per PostgreSQL UPDATE statement of
#: :meth:`_Writer.update`): one statement of many rows costs the
#: driver and the database much less than as many statements of one row (a third less time
#: for a large map's edges on SQLite), and 100 rows of 9 columns stay within SQLite's oldest
#: limit of 999 parameters per statement.
INSERT_ROWS = 100
#: Rows whose Python values exist at once while :meth:`_Writer.insert_edges` (or nodes) writes
#: (a large map's rows as Python objects would be hundreds of MB).
INSERT_BLOCK = 100 * INSERT_ROWS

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


def _blobs(vectors: np.ndarray) -> list[bytes]:
    """:func:`to_blob` of each row of a 2-D array, without a Python loop (each row viewed as
    one opaque numpy item, whose Python value is its bytes)."""
    rows = np.ascontiguousarray(vectors, dtype=F8)  # a row is at least one value
    blobs: list[bytes] = rows.view(f"V{rows.shape[1] * 8}").ravel().tolist()
    return blobs


def interleave(columns: list[list[Any]]) -> list[Any]:
    """The values of rows given column by column (lists of one length), row after row."""
    width = len(columns)
    flat: list[Any] = [None] * (width * len(columns[0]))
    for j, column in enumerate(columns):
        flat[j::width] = column
    return flat


def _edge_columns(state: TGNGState, rows: np.ndarray) -> list[list[Any]]:
    """``id`` and :data:`EDGE_COLUMNS` of the edges at positions ``rows`` of a state, one list
    of Python values per column."""
    ends, exp, motors = state.edges[rows], state.experience[rows], state.motors[rows]
    return [
        state.edge_ids[rows].tolist(),
        ends[:, 0].tolist(),
        ends[:, 1].tolist(),
        exp[:, 0].tolist(),
        exp[:, 1].tolist(),
        state.age[rows].tolist(),
        _blobs(motors[:, 0]),
        _blobs(motors[:, 1]),
    ]


def _edge_values(state: TGNGState, rows: np.ndarray) -> list[tuple[Any, ...]]:
    """``(id, *EDGE_COLUMNS)`` of the edges at positions ``rows`` of a state."""
    return list(zip(*_edge_columns(state, rows), strict=True))


def _write_header(row: Map, state: TGNGState) -> None:
    """The map row's columns and ``learner`` JSON from a state (the version is the caller's)."""
    scalars = state.scalars()
    for key in _COLUMN_SCALARS:
        setattr(row, key, scalars.pop(key))
    row.learner = scalars
    row.n_nodes = state.n_nodes
    row.n_edges = state.n_edges
    row.updated_at = utcnow()


class _Writer:
    """Plain DBAPI ``executemany`` on the session's connection: the ORM's per-parameter
    processing would cost more than the database's work for the rows an ingest writes."""

    def __init__(self, session: Session) -> None:
        self.conn = session.connection()
        self.mark = "?" if self.conn.dialect.paramstyle == "qmark" else "%s"
        self.rows = 0

    def many(self, sql: str, rows: list[tuple[Any, ...]]) -> None:
        if rows:
            self.conn.exec_driver_sql(sql.replace("?", self.mark), rows)
            self.rows += len(rows)

    def insert(self, table: str, names: tuple[str, ...], columns: list[list[Any]]) -> None:
        """INSERT of rows given column by column (one list of values per name), up to
        :data:`INSERT_ROWS` rows per statement."""
        width, n = len(names), len(columns[0])
        flat = interleave(columns)
        row = "(" + ", ".join([self.mark] * width) + ")"
        head = f"INSERT INTO {table} ({', '.join(names)}) VALUES "
        step = INSERT_ROWS * width
        full = n // INSERT_ROWS * step
        if full:
            sql = head + ", ".join([row] * INSERT_ROWS)
            self.conn.exec_driver_sql(
                sql, [tuple(flat[lo : lo + step]) for lo in range(0, full, step)]
            )
        if full < len(flat):
            sql = head + ", ".join([row] * (n % INSERT_ROWS))
            self.conn.exec_driver_sql(sql, tuple(flat[full:]))
        self.rows += n

    def insert_nodes(self, map_id: int, state: TGNGState, idx: np.ndarray) -> None:
        for lo in range(0, len(idx), INSERT_BLOCK):
            block = idx[lo : lo + INSERT_BLOCK]
            self.insert(
                "nodes",
                ("map_id", "idx", "prototype"),
                [[map_id] * len(block), block.tolist(), _blobs(state.nodes[block])],
            )

    def update(
        self, table: str, names: tuple[str, ...], keys: tuple[str, ...], rows: list[tuple[Any, ...]]
    ) -> None:
        """UPDATE of rows, each the values of ``names`` then of ``keys``. SQLite: one statement
        per row (``executemany``, in process). PostgreSQL: ``UPDATE ... FROM (VALUES ...)`` of
        up to :data:`INSERT_ROWS` rows per statement: a statement per block where
        ``executemany`` runs one per row."""
        if not rows:
            return
        if self.conn.dialect.name != "postgresql":
            sets = ", ".join(f"{c} = ?" for c in names)
            where = " AND ".join(f"{c} = ?" for c in keys)
            self.many(f"UPDATE {table} SET {sets} WHERE {where}", rows)
            return
        columns = (*names, *keys)
        # a VALUES list's parameters have no types of their own: each is cast to its column's
        types = Base.metadata.tables[table].c
        row = ", ".join(
            f"CAST(%s AS {types[c].type.compile(dialect=self.conn.dialect)})" for c in columns
        )
        row = f"({row})"
        sets = ", ".join(f"{c} = u.{c}" for c in names)
        where = " AND ".join(f"t.{c} = u.{c}" for c in keys)

        def sql(n: int) -> str:
            values = ", ".join([row] * n)
            return (
                f"UPDATE {table} AS t SET {sets} FROM (VALUES {values}) "
                f"AS u ({', '.join(columns)}) WHERE {where}"
            )

        full = len(rows) // INSERT_ROWS * INSERT_ROWS
        if full:
            self.conn.exec_driver_sql(
                sql(INSERT_ROWS),
                [
                    tuple(v for r in rows[lo : lo + INSERT_ROWS] for v in r)
                    for lo in range(0, full, INSERT_ROWS)
                ],
            )
        if full < len(rows):
            rest = tuple(v for r in rows[full:] for v in r)
            self.conn.exec_driver_sql(sql(len(rows) - full), rest)
        self.rows += len(rows)

    def update_nodes(self, map_id: int, state: TGNGState, idx: np.ndarray) -> None:
        self.update(
            "nodes",
            ("prototype",),
            ("map_id", "idx"),
            [
                (blob, map_id, i)
                for blob, i in zip(_blobs(state.nodes[idx]), idx.tolist(), strict=True)
            ],
        )

    def insert_edges(self, map_id: int, state: TGNGState, rows: np.ndarray) -> None:
        for lo in range(0, len(rows), INSERT_BLOCK):
            block = rows[lo : lo + INSERT_BLOCK]
            columns = [[map_id] * len(block), *_edge_columns(state, block)]
            self.insert("edges", ("map_id", "id", *EDGE_COLUMNS), columns)

    def update_edges(self, map_id: int, state: TGNGState, rows: np.ndarray) -> None:
        self.update(
            "edges",
            EDGE_COLUMNS,
            ("map_id", "id"),
            [(*values, map_id, i) for i, *values in _edge_values(state, rows)],
        )

    def update_ages(self, map_id: int, state: TGNGState, rows: np.ndarray) -> None:
        """The ``age`` column alone of the edges at positions ``rows`` of a state."""
        self.update(
            "edges",
            ("age",),
            ("map_id", "id"),
            [
                (age, map_id, i)
                for age, i in zip(state.age[rows].tolist(), state.edge_ids[rows].tolist(),
                                  strict=True)
            ],
        )

    def delete_edges(self, map_id: int, ids: np.ndarray) -> None:
        self.many(
            "DELETE FROM edges WHERE map_id = ? AND id = ?", [(map_id, int(i)) for i in ids]
        )


def insert_state(session: Session, row: Map, state: TGNGState) -> int:
    """Write every node and edge row of ``state`` for a map that has none; the rows written."""
    writer = _Writer(session)
    writer.insert_nodes(row.id, state, np.arange(state.n_nodes))
    writer.insert_edges(row.id, state, np.arange(len(state.edge_ids)))
    return writer.rows


def write_changes(session: Session, row: Map, state: TGNGState, changes: StateChanges) -> int:
    """Bring the rows of a map from the state its row holds to ``state``, writing only what
    ``changes`` lists (nodes and edges new or changed, the age alone of edges that only aged,
    edges removed), raise the version, and return how many node and edge rows were written."""
    old_nodes, old_next_id = row.n_nodes, int(row.learner["next_edge_id"])
    writer = _Writer(session)
    writer.update_nodes(row.id, state, changes.nodes[changes.nodes < old_nodes])
    writer.insert_nodes(row.id, state, changes.nodes[changes.nodes >= old_nodes])
    # Ids below the old next id are rows already stored; the others were created since (a
    # learner lists those in ``edges``; an aged one is inserted whole all the same).
    stored = changes.edges < old_next_id
    aged_stored = changes.aged < old_next_id
    writer.update_edges(row.id, state, state.edge_rows(changes.edges[stored]))
    # Four in five of an ingest's edge rows only aged: an UPDATE of one column is about a
    # third of the time of the whole row's on PostgreSQL (docs/performance.md).
    writer.update_ages(row.id, state, state.edge_rows(changes.aged[aged_stored]))
    created = np.union1d(changes.edges[~stored], changes.aged[~aged_stored])
    writer.insert_edges(row.id, state, state.edge_rows(created))
    writer.delete_edges(row.id, changes.removed[changes.removed < old_next_id])
    _write_header(row, state)
    row.version = row.version + 1
    session.flush()
    return writer.rows


def read_map_state(factory: sessionmaker[Session], map_id: int) -> tuple[Map, TGNGState]:
    """The map row and its learner state, read in one snapshot-isolated transaction (so they are
    of the same version even while a writer commits); or raise MapNotFound."""
    with factory() as session:
        if session.get_bind().dialect.name == "postgresql":
            session.connection(execution_options={"isolation_level": "REPEATABLE READ"})
        row = get_map(session, map_id)
        return row, load_state(session, row)
