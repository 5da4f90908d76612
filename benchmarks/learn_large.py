"""Learning speed on a large map: the winner search by the grid of ``tgng._grid`` against a scan.

    python benchmarks/learn_large.py [--theta 0.058] [--warm 1000000] [--steps 200000]

Learns ``--warm`` steps of a teleporter-maze exploration (x,y sensors) with a small threshold
so that the map grows to tens of thousands of nodes, then times ``--steps`` further steps
(exploration excluded, numba compiled beforehand) twice: with the grid, and with the scan of
every node (the grid switched off). Both must end in the identical state. Prints the node
count, ``steps_per_s_grid: N``, ``steps_per_s_scan: N`` and their ratio.
"""

import argparse
import copy
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tgng.learner import TGNG  # noqa: E402
from tgng.world import explore  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--theta", type=float, default=0.058)
    ap.add_argument("--warm", type=int, default=1_000_000)
    ap.add_argument("--steps", type=int, default=200_000)
    args = ap.parse_args()
    traj = explore("teleport", args.warm + args.steps, seed=0)
    S, M, R = traj.sensors, traj.motors, traj.resets
    base = TGNG(theta=args.theta).partial_fit(S[: args.warm], M[: args.warm], R[: args.warm])
    TGNG(theta=args.theta).partial_fit(S[:3000], M[:3000], R[:3000])  # compile outside the clock
    print(f"nodes after {args.warm:,} steps: {base.n_nodes_}")
    rates = {}
    states = {}
    for name, index_min in (("grid", TGNG._INDEX_MIN_NODES), ("scan", 10**12)):
        model = copy.deepcopy(base)
        model._INDEX_MIN_NODES = index_min
        if name == "scan":
            model._gint[2] = 0  # the grid the copy inherited is off, and never rebuilt
        lo, hi = args.warm, args.warm + args.steps
        t0 = time.perf_counter()
        model.partial_fit(S[lo:hi], M[lo:hi], R[lo:hi])
        rates[name] = args.steps / (time.perf_counter() - t0)
        states[name] = model.get_state()
    assert states["grid"].differences(states["scan"]) == [], "the grid's winners differ"
    print(f"nodes at the end: {states['grid'].n_nodes}")
    print(f"steps_per_s_grid: {rates['grid']:.0f}")
    print(f"steps_per_s_scan: {rates['scan']:.0f}")
    print(f"ratio: {rates['grid'] / rates['scan']:.1f}")


if __name__ == "__main__":
    main()
