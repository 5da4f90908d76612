"""Where a full-size ingest's time goes: learning, building the state, and each kind of SQL.

    python benchmarks/ingest_profile.py [--database-url URL] [--batches 6] [--batch 10000]
    python benchmarks/ingest_profile.py --database-url postgresql+psycopg://postgres@127.0.0.1:5432/tgng_profile

Stores the map of ``benchmarks/scale.py`` (its cached snapshot, or learned now: about 91,000
nodes and 317,000 edges) in a fresh SQLite file, or in the database ``--database-url`` names
(which should be empty: the map is added to it), then ingests ``--batches`` batches of
``--batch`` observations of a new walk as ``service.domain.learning.learn`` does (lock, restore
once, ``partial_fit``, ``get_state().validate()``, ``write_changes``, commit), timing each part
and each kind of SQL statement (SQLAlchemy's cursor events; ``executemany`` counts one call).
With ``--vacuum`` (PostgreSQL) ``VACUUM ANALYZE`` runs after the map is stored, as autovacuum
would have by then where it is on.

Prints per batch the edges written whole (``StateChanges.edges``) and how many of the stored
ones changed only their age, the edges whose age alone is written (``aged``; the run stops if
one of them changed more: experience and motors are compared), the milliseconds of each part
and the three slowest kinds of statement; then the medians over the batches after the first
(which restores the learner from the rows) as ``name: value`` lines.
"""

import argparse
import collections
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import event, text

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from scale import snapshot as scale_snapshot  # noqa: E402
from scale import walk  # noqa: E402

from service.config import Settings  # noqa: E402
from service.domain.snapshots import parse_snapshot  # noqa: E402
from service.storage import db, store  # noqa: E402
from tgng.learner import TGNG  # noqa: E402

SCALE, STEPS = 0.08, 2_800_000  # scale.py's full-size map


def age_only(before: Any, after: Any, changed: np.ndarray) -> tuple[int, int]:
    """(changed edges stored before, of which only the age changed)."""
    kept = changed[np.isin(changed, before.edge_ids) & np.isin(changed, after.edge_ids)]
    a, b = before.edge_rows(kept), after.edge_rows(kept)
    same = ((before.experience[a] == after.experience[b]).all(axis=1)
            & (before.motors[a] == after.motors[b]).all(axis=(1, 2)))
    return len(kept), int(same.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--database-url", default=None)
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--vacuum", action="store_true")
    ap.add_argument("--cache-dir", type=Path, default=Path(tempfile.gettempdir()) / "tgng-scale")
    args = ap.parse_args()
    folder = tempfile.TemporaryDirectory()
    url = args.database_url or f"sqlite:///{folder.name}/profile.sqlite"
    engine = db.make_engine(Settings(database_url=url))
    db.upgrade(engine)
    factory = db.make_sessionmaker(engine)
    name, state = parse_snapshot(scale_snapshot(SCALE, STEPS, args.cache_dir), max_nodes=10**7,
                                 max_degree=10**4)
    with db.write_session(factory) as session:
        map_id = store.create_map(session, name=name, state=state).id
        session.commit()
    print(f"map: {state.n_nodes} nodes, {len(state.edge_ids)} edges on {engine.dialect.name}")
    del state
    if args.vacuum:
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.execute(text("VACUUM ANALYZE"))

    sql: dict[str, list[float]] = collections.defaultdict(lambda: [0, 0.0])

    @event.listens_for(engine, "before_cursor_execute")
    def started(conn: Any, cursor: Any, statement: str, *_: Any) -> None:
        conn.info["t0"] = time.perf_counter()

    @event.listens_for(engine, "after_cursor_execute")
    def ended(conn: Any, cursor: Any, statement: str, *_: Any) -> None:
        words = statement.split()  # "INSERT INTO nodes", "UPDATE edges AS t SET age", ...
        kind = " ".join(words[: words.index("SET") + 2 if words[0] == "UPDATE" else 3])
        sql[kind][0] += 1
        sql[kind][1] += time.perf_counter() - conn.info["t0"]

    walked = walk(SCALE, args.batches * args.batch, seed=7)
    model = None
    figures: dict[str, list[float]] = collections.defaultdict(list)
    for k in range(args.batches):
        lo, hi = k * args.batch, (k + 1) * args.batch
        resets = walked.resets[lo:hi].copy()
        resets[0] = True  # a new walk: no edge from the map's last reading
        sql.clear()
        ms: dict[str, float] = {}
        t0 = time.perf_counter()
        with db.write_session(factory) as session:
            row = store.lock_map(session, map_id)
            if model is None:
                model = TGNG.from_state(store.load_state(session, row))
                model.take_changes()
            ms["lock_restore"] = time.perf_counter() - t0
            t = time.perf_counter()
            before = model.get_state()  # for the age-only check below, not an ingest's: untimed
            untimed = time.perf_counter() - t
            t = time.perf_counter()
            model.partial_fit(walked.sensors[lo:hi], walked.motors[lo:hi], resets=resets)
            ms["fit"] = time.perf_counter() - t
            t = time.perf_counter()
            after = model.get_state().validate()
            ms["state"] = time.perf_counter() - t
            changes = model.take_changes()
            t = time.perf_counter()
            rows = store.write_changes(session, row, after, changes)
            ms["write"] = time.perf_counter() - t
            t = time.perf_counter()
            session.commit()
            ms["commit"] = time.perf_counter() - t
        ms["total"] = time.perf_counter() - t0 - untimed
        stored, same = age_only(before, after, changes.edges)
        aged, aged_same = age_only(before, after, changes.aged)
        if aged_same != aged:
            sys.exit(f"batch {k}: {aged - aged_same} edges listed as aged changed more than age")
        share = 100 * aged / (aged + stored)
        slowest = sorted(sql.items(), key=lambda kv: -kv[1][1])[:3]
        print(f"batch {k}: {rows} rows written; {len(changes.edges)} edges written whole "
              f"({stored} stored before, {same} of them changed only in age), {aged} only "
              f"their age ({share:.1f}% of the stored edges rewritten); "
              + ", ".join(f"{p} {1000 * v:.0f} ms" for p, v in ms.items()) + "; "
              + ", ".join(f"{kind!r} {n:.0f} calls {1000 * s:.0f} ms" for kind, (n, s) in slowest))
        if k:
            figures["obs_per_s"].append(args.batch / ms["total"])
            figures["rows_written"].append(rows)
            figures["age_only_pct"].append(share)
            for p, v in ms.items():
                figures[f"{p}_ms"].append(1000 * v)
            for kind, (_, s) in sql.items():
                figures[f"sql {kind} ms"].append(1000 * s)
    for key, values in figures.items():
        print(f"{key}: {statistics.median(values):.1f}")
    engine.dispose()
    folder.cleanup()


if __name__ == "__main__":
    main()
