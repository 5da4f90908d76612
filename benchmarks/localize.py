"""Localising one reading: the compiled scan of every node against a scipy KD-tree query.

    python benchmarks/localize.py [--dims 2 8] [--repeats 7]

A KD-tree query has a fixed cost per call (argument checks and array set-up in Python) that
a scan of a small map does not: for each sensor dimension d and map size N (uniform random
prototypes) it prints the median microseconds per single-reading query of both, then
``crossover_nodes_d{d}: N``, the smallest N of those tried at which the KD-tree is the faster
(``none`` if it never is). ``service.domain.views.SCAN_MAX_NODES`` is set from it.
"""

import argparse
import statistics
import time

import numpy as np
from scipy.spatial import cKDTree

from tgng.graph import SensorimotorGraph

SIZES = (250, 500, 1000, 2000, 4000, 8000, 16000, 32000, 64000)


def per_query_us(fn, queries: np.ndarray, repeats: int) -> float:
    """Median over ``repeats`` of the mean microseconds per call of ``fn(q)``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for q in queries:
            fn(q)
        times.append((time.perf_counter() - t0) / len(queries) * 1e6)
    return statistics.median(times)


def graph_of(nodes: np.ndarray) -> SensorimotorGraph:
    """A graph with these prototypes and no edges (localisation reads only the nodes)."""
    return SensorimotorGraph.from_edges(nodes, np.zeros((0, 2)), np.zeros((0, 2)),
                                        np.zeros((0, 2, 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 8])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--queries", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    for d in args.dims:
        crossover = None
        for n in SIZES:
            nodes = rng.uniform(0.0, 20.0, (n, d))
            queries = rng.uniform(0.0, 20.0, (args.queries, d))
            graph, tree = graph_of(nodes), cKDTree(nodes)
            graph.nearest(queries[0])  # compile outside the clock
            scan = per_query_us(graph.nearest, queries, args.repeats)
            kd = per_query_us(lambda q, tree=tree: tree.query(q, k=1), queries, args.repeats)
            print(f"d={d} N={n}: scan {scan:.1f} us, kd-tree {kd:.1f} us")
            if crossover is None and kd < scan:
                crossover = n
        print(f"crossover_nodes_d{d}: {crossover or 'none'}")


if __name__ == "__main__":
    main()
