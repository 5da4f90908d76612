"""Rows an ingest writes: a 100-observation ingest into a map of 1,000,000 steps.

    python benchmarks/ingest_rows.py [--steps 1000000] [--batch 100] [--batches 5]

Learns ``--steps`` steps of a teleporter-maze exploration with the library, stores the map in a
fresh SQLite file through ``service.storage.store``, then learns ``--batches`` further batches of
``--batch`` observations each as an ingest does (restore, ``partial_fit``, ``take_changes``,
``write_changes``) and prints, per batch, the node and edge rows written against the rows the
map holds, then ``rows_written_median: N`` and ``rows_total: N``.
"""

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from service.config import Settings  # noqa: E402
from service.storage import db, store  # noqa: E402
from tgng.learner import TGNG  # noqa: E402
from tgng.world import explore  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--batches", type=int, default=5)
    args = ap.parse_args()
    n = args.steps + args.batch * args.batches
    traj = explore("teleport", n, seed=0)
    model = TGNG().partial_fit(traj.sensors[: args.steps], traj.motors[: args.steps],
                               traj.resets[: args.steps])
    with tempfile.TemporaryDirectory() as folder:
        settings = Settings(database_url=f"sqlite:///{folder}/rows.sqlite")
        engine = db.make_engine(settings)
        db.upgrade(engine)
        factory = db.make_sessionmaker(engine)
        with factory() as session:
            map_id = store.create_map(session, name="rows", state=model.get_state()).id
            session.commit()
        written = []
        for k in range(args.batches):
            lo = args.steps + k * args.batch
            hi = lo + args.batch
            with db.write_session(factory) as session:
                row = store.lock_map(session, map_id)
                learner = TGNG.from_state(store.load_state(session, row))
                learner.partial_fit(traj.sensors[lo:hi], traj.motors[lo:hi])
                state = learner.get_state().validate()
                rows = store.write_changes(session, row, state, learner.take_changes())
                session.commit()
            total = state.n_nodes + len(state.edge_ids)
            written.append(rows)
            print(f"batch {k}: {rows} rows written of {total} "
                  f"({state.n_nodes} node rows, {len(state.edge_ids)} edge rows)")
        engine.dispose()
    print(f"rows_written_median: {statistics.median(written):g}")
    print(f"rows_total: {total}")


if __name__ == "__main__":
    main()
