"""Time and peak memory of one streamed snapshot export of a synthetic large map.

    python benchmarks/export_stream.py {json,graphml} [gzip] [--nodes 100000] [--edges 200000]

Builds a valid 2-D learner state of ``--nodes`` random prototypes and ``--edges`` random
distinct edges, then consumes ``service.storage.export.iter_node_link`` or ``iter_graphml``
(through the route's streamed gzip with ``gzip``) in this process, as the snapshot route sends
it. Prints one line: bytes produced, seconds, and the process's peak RSS before and after.
"""

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from service.api.routes.snapshots import gzipped  # noqa: E402
from service.storage import export  # noqa: E402
from tgng.state import TGNGState  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("format", choices=["json", "graphml"])
    ap.add_argument("gzip", nargs="?", choices=["gzip"])
    ap.add_argument("--nodes", type=int, default=100_000)
    ap.add_argument("--edges", type=int, default=200_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.nodes
    pairs = np.sort(rng.integers(0, n, (3 * args.edges, 2)), axis=1)
    pairs = np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)[: args.edges]
    e = len(pairs)
    state = TGNGState(
        params={}, sensor_dim=2, motor_dim=2, nodes=rng.random((n, 2)) * 20,
        edge_ids=np.arange(e), edges=pairs, experience=rng.random((e, 2)),
        motors=rng.normal(size=(e, 2, 2)), age=rng.random(e) * 10, next_edge_id=e,
        previous_input=np.zeros(2), previous_winner=0, n_steps=10**6,
    ).validate()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    if args.format == "graphml":
        pieces = export.iter_graphml("m", state)
    else:
        pieces = export.iter_node_link("m", state)
    size = sum(len(p) for p in (gzipped(pieces) if args.gzip else pieces))
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    label = args.format + (" gzip" if args.gzip else "")
    print(f"{label}: {n} nodes, {e} edges: {size / 1e6:.1f} MB in {seconds:.2f} s; "
          f"peak RSS {before:.0f} MB before, {after:.0f} MB after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
