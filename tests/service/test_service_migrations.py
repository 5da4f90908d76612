"""The schema comes from the migrations only, matches the models, and migrates down and up."""

import json
import threading
from dataclasses import replace
from datetime import UTC, datetime

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import inspect, text

from service.config import Settings
from service.main import create_app
from service.storage import db, store
from tgng.learner import TGNG
from tgng.world import explore

TABLES = {"maps", "nodes", "edges", "api_keys"}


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
            conn.exec_driver_sql("DROP TABLE nodes")  # (edges: the view routing_edges needs it)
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


def _insert_old_map(engine, state) -> int:
    """A map as revision 60fc37588764 stored it: scalars in columns, edges by position."""
    prev = state.previous_input.astype("<f8").tobytes()
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO maps (name, sensor_dim, motor_dim, params, version, n_nodes, "
                "n_edges, n_steps, state_version, error, input_change, n_changes, "
                "previous_winner, previous_input, created_at, updated_at) VALUES ('old', 2, 2, "
                ":params, 3, :n, :e, :steps, 1, :error, :ic, :nc, :pw, :prev, :t, :t)"
            ),
            {"params": json.dumps(state.params), "n": state.n_nodes, "e": state.n_edges,
             "steps": state.n_steps, "error": state.error, "ic": state.input_change,
             "nc": state.n_changes, "pw": state.previous_winner, "prev": prev,
             "t": datetime.now(UTC)},
        )
        map_id = conn.execute(text("SELECT max(id) FROM maps")).scalar_one()
        conn.execute(
            text("INSERT INTO nodes (map_id, idx, prototype) VALUES (:m, :i, :p)"),
            [{"m": map_id, "i": i, "p": w.astype("<f8").tobytes()}
             for i, w in enumerate(state.nodes)],
        )
        conn.execute(
            text("INSERT INTO edges (map_id, idx, source, target, exp_forward, exp_backward, "
                 "age, motor_forward, motor_backward) VALUES (:m, :i, :u, :v, :a, :b, :g, :f, "
                 ":r)"),
            [{"m": map_id, "i": i, "u": int(u), "v": int(v), "a": float(a), "b": float(b),
              "g": float(g), "f": mv[0].astype("<f8").tobytes(),
              "r": mv[1].astype("<f8").tobytes()}
             for i, ((u, v), (a, b), g, mv) in enumerate(zip(state.edges, state.experience,
                                                             state.age, state.motors,
                                                             strict=True))],
        )
    return map_id


def test_upgrade_keeps_the_learner_state_of_existing_maps(empty_database_url: str) -> None:
    # A map stored before stable edge ids: the upgrade must keep every value bit for bit
    # (edge ids become the old positions), and downgrading gives the old rows back.
    traj = explore("teleport", 5_000, seed=3)
    model = TGNG(max_age=20).partial_fit(traj.sensors, traj.motors, traj.resets)
    state = model.get_state()
    assert state.edge_ids[-1] > len(state.edge_ids)  # ageing removed edges: ids are not positions
    as_stored = replace(state, edge_ids=np.arange(len(state.edge_ids)),
                        next_edge_id=len(state.edge_ids))
    engine = db.make_engine(Settings(database_url=empty_database_url))
    factory = db.make_sessionmaker(engine)
    try:
        db.upgrade(engine, "60fc37588764")
        map_id = _insert_old_map(engine, state)
        db.upgrade(engine)
        row, loaded = store.read_map_state(factory, map_id)
        assert loaded.differences(as_stored) == []
        loaded.validate()
        db.downgrade(engine, "60fc37588764")
        with engine.connect() as conn:
            idx = conn.execute(text("SELECT idx FROM edges WHERE map_id = :m ORDER BY idx"),
                               {"m": map_id}).scalars().all()
            error = conn.execute(text("SELECT error FROM maps WHERE id = :m"),
                                 {"m": map_id}).scalar_one()
        assert idx == list(range(len(state.edge_ids))) and error == state.error
        db.upgrade(engine)
        assert store.read_map_state(factory, map_id)[1].differences(as_stored) == []
    finally:
        engine.dispose()
