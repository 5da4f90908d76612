"""Learning throughput: explore the teleporter maze and learn, world simulation included.

Usage: python benchmarks/learn.py [--steps 1000000] [--repeats 5] [--sensor xy]

Times explore() + TGNG.partial_fit() over ``--steps`` steps (x,y sensors,
theta = .4 by default) on one core, ``--repeats`` times after a warm-up that
compiles the kernels, and prints each time, the median, and last
``steps/s: N`` (steps divided by the median time).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from tgng.learner import TGNG  # noqa: E402
from tgng.world import explore  # noqa: E402


def learn_once(steps: int, sensor: str, theta: float, seed: int) -> tuple[float, TGNG]:
    """Seconds to explore and learn ``steps`` steps, and the learned model."""
    t0 = time.perf_counter()
    traj = explore("teleport", steps, sensor=sensor, seed=seed)
    model = TGNG(theta=theta).partial_fit(traj.sensors, traj.motors, traj.resets)
    return time.perf_counter() - t0, model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sensor", choices=("xy", "distance"), default="xy")
    parser.add_argument("--theta", type=float, default=None,
                        help="default: 0.4 for xy, 5 for distance")
    args = parser.parse_args()
    theta = args.theta if args.theta is not None else (0.4 if args.sensor == "xy" else 5.0)
    learn_once(2_000, args.sensor, theta, seed=0)  # compile / load the numba cache
    times = []
    for r in range(args.repeats):
        seconds, model = learn_once(args.steps, args.sensor, theta, seed=r)
        times.append(seconds)
        print(f"run {r}: {seconds:.3f} s, {model.n_nodes_} nodes, {model.n_edges_} edges")
    median = statistics.median(times)
    print(f"median seconds for {args.steps:,} steps: {median:.3f}")
    print(f"steps/s: {args.steps / median:.0f}")


if __name__ == "__main__":
    main()
