"""The store's bulk writes: a state's rows, written several per statement, read back bit for bit."""

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.storage import db, store
from tgng.state import StateChanges, TGNGState


@pytest.fixture
def factory(empty_database_url: str) -> Iterator[sessionmaker[Session]]:
    """Sessions on a database of its own, migrated."""
    engine = db.make_engine(Settings(database_url=empty_database_url))
    db.upgrade(engine)
    try:
        yield db.make_sessionmaker(engine)
    finally:
        engine.dispose()


def _state(n_nodes: int, n_edges: int, motor_dim: int = 3) -> TGNGState:
    """A valid state of these sizes whose floats use every bit (zeros, -0.0, subnormals too)."""
    rng = np.random.default_rng(n_nodes * 1000 + n_edges)
    nodes = rng.standard_normal((n_nodes, 2)) * 10.0 ** rng.integers(-300, 300, (n_nodes, 2))
    pairs = [(u, v) for u in range(n_nodes) for v in range(u + 1, n_nodes)]
    edges = np.array(pairs[:n_edges], dtype=np.int64).reshape(-1, 2)
    motors = rng.standard_normal((n_edges, 2, motor_dim))
    if n_edges:
        motors[0, 0] = [0.0, -0.0, 5e-324]  # bytes ending in zeros stay whole
    return TGNGState(
        params={},
        sensor_dim=2,
        motor_dim=motor_dim,
        nodes=nodes,
        edge_ids=np.arange(n_edges, dtype=np.int64) * 3 + 1,
        edges=edges,
        experience=rng.uniform(0, 1, (n_edges, 2)),
        motors=motors,
        age=rng.uniform(0, 50, n_edges),
        next_edge_id=3 * n_edges + 1,
        previous_winner=0 if n_nodes else -1,
        previous_input=nodes[0] if n_nodes else None,
        n_steps=n_nodes,
    )


@pytest.mark.parametrize(
    ("n_nodes", "n_edges"),
    [(0, 0), (1, 0), (15, 1), (100, 99), (101, store.INSERT_ROWS), (40, 2 * store.INSERT_ROWS + 7)],
)
def test_rows_round_trip_across_statements(
    factory: sessionmaker[Session], n_nodes: int, n_edges: int
) -> None:
    state = _state(n_nodes, n_edges)
    with factory() as session:
        row = store.create_map(session, name="bulk", state=state)
        session.commit()
        map_id = row.id
    _, loaded = store.read_map_state(factory, map_id)
    assert loaded.differences(state) == []


def test_rows_round_trip_across_blocks(
    factory: sessionmaker[Session], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(store, "INSERT_BLOCK", store.INSERT_ROWS + 50)
    state = _state(260, 3 * store.INSERT_ROWS + 10)
    with factory() as session:
        map_id = store.create_map(session, name="blocks", state=state).id
        session.commit()
    assert store.read_map_state(factory, map_id)[1].differences(state) == []


@pytest.mark.parametrize("n_edges", [1, store.INSERT_ROWS, 2 * store.INSERT_ROWS + 7])
def test_updates_round_trip_across_statements(
    factory: sessionmaker[Session], n_edges: int
) -> None:
    # every stored node and edge changed (PostgreSQL: UPDATE ... FROM (VALUES ...) in blocks of
    # INSERT_ROWS rows; SQLite: a statement per row), then read back bit for bit; a second map
    # with the same node indices and edge ids is left as it was
    state = _state(n_edges + 1, n_edges)
    with factory() as session:
        map_id = store.create_map(session, name="updates", state=state).id
        other_id = store.create_map(session, name="untouched", state=state).id
        session.commit()
    rng = np.random.default_rng(7)
    experience = rng.uniform(0, 9, (n_edges, 2))
    age = rng.uniform(0, 50, n_edges)
    experience[0] = [0.0, 5e-324]  # zero and the least double stay whole; ages too
    age[0] = 5e-324
    changed = dataclasses.replace(
        state,
        nodes=-state.nodes[::-1],
        edges=state.edges[:, ::-1].copy(),
        experience=experience,
        motors=rng.standard_normal(state.motors.shape),
        age=age,
    )
    none = np.zeros(0, dtype=np.int64)
    changes = StateChanges(nodes=np.arange(changed.n_nodes), edges=changed.edge_ids.copy(),
                           aged=none, removed=none)
    with factory() as session:
        row = store.lock_map(session, map_id)
        written = store.write_changes(session, row, changed, changes)
        session.commit()
    assert written == changed.n_nodes + n_edges
    assert store.read_map_state(factory, map_id)[1].differences(changed) == []
    assert store.read_map_state(factory, other_id)[1].differences(state) == []


@pytest.mark.parametrize("n_edges", [3, 2 * store.INSERT_ROWS + 7])
def test_aged_edges_are_written_age_only(factory: sessionmaker[Session], n_edges: int) -> None:
    # Every edge's experience, motors and age changed; the even ones are listed as aged, so the
    # store writes only their age (an age-only UPDATE, in blocks on PostgreSQL): read back, they
    # hold the old experience and motors and the new age; the odd ones are written whole.
    state = _state(n_edges + 1, n_edges)
    with factory() as session:
        map_id = store.create_map(session, name="aged", state=state).id
        session.commit()
    rng = np.random.default_rng(3)
    changed = dataclasses.replace(
        state,
        experience=state.experience + 1.0,
        motors=rng.standard_normal(state.motors.shape),
        age=state.age + rng.uniform(0.5, 2.0, n_edges),
    )
    aged = changed.edge_ids[::2].copy()
    changes = StateChanges(nodes=np.zeros(0, dtype=np.int64), edges=changed.edge_ids[1::2].copy(),
                           aged=aged, removed=np.zeros(0, dtype=np.int64))
    with factory() as session:
        written = store.write_changes(session, store.lock_map(session, map_id), changed, changes)
        session.commit()
    assert written == n_edges
    loaded = store.read_map_state(factory, map_id)[1]
    assert np.array_equal(loaded.age, changed.age)
    even = np.arange(n_edges) % 2 == 0
    for name in ("experience", "motors"):
        assert np.array_equal(getattr(loaded, name)[even], getattr(state, name)[even]), name
        assert np.array_equal(getattr(loaded, name)[~even], getattr(changed, name)[~even]), name


def test_changes_add_remove_and_age_in_one_write(factory: sessionmaker[Session]) -> None:
    # 15 stored edges, then: one learned, two aged, two removed, five created since (two of
    # them listed as aged, which a learner never does: they are inserted whole all the same).
    # Edges 0, 1 and 3 get new experience in the new state: written whole for 0, age only for
    # 1 and 3 (read back, they keep the stored experience).
    full = _state(12, 20)
    n = 15
    stored = dataclasses.replace(
        full, edge_ids=full.edge_ids[:n], edges=full.edges[:n], experience=full.experience[:n],
        motors=full.motors[:n], age=full.age[:n], next_edge_id=int(full.edge_ids[n]),
    )
    with factory() as session:
        map_id = store.create_map(session, name="mixed", state=stored).id
        session.commit()
    keep = np.setdiff1d(np.arange(20), [2, 5])  # edges 0, 1 and 3 are at positions 0, 1 and 2
    experience = full.experience[keep].copy()
    experience[[0, 1, 2]] += 1.0
    changed = dataclasses.replace(
        full, edge_ids=full.edge_ids[keep], edges=full.edges[keep],
        experience=experience, motors=full.motors[keep], age=full.age[keep] + 1.0,
    )
    ids = full.edge_ids
    changes = StateChanges(nodes=np.zeros(0, dtype=np.int64), edges=ids[[0, 15, 16, 17]],
                           aged=ids[[1, 3, 18, 19]], removed=ids[[2, 5]])
    with factory() as session:
        written = store.write_changes(session, store.lock_map(session, map_id), changed, changes)
        session.commit()
    assert written == 10
    loaded = store.read_map_state(factory, map_id)[1]
    # edges 4 and 6..14 were not listed: their rows keep the stored age; all else is changed's
    unlisted = np.isin(changed.edge_ids, ids[[4, *range(6, 15)]])
    assert np.array_equal(loaded.age[unlisted], full.age[keep][unlisted])
    assert np.array_equal(loaded.experience[[1, 2]], full.experience[[1, 3]])
    restored = loaded.experience.copy()
    restored[[1, 2]] += 1.0
    loaded = dataclasses.replace(loaded, experience=restored,
                                 age=np.where(unlisted, loaded.age + 1.0, loaded.age))
    assert loaded.differences(changed) == []
