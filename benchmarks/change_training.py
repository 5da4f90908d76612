"""A world that changes, on training layouts only (docs/robustness.md, section 7).

Runs :func:`tgng.change.run_change` on one of the two sets of training changes that section 7
chooses its rules on, with the learner's defaults overridden by each ``--set`` (values as
JSON), and sums the driven pairs over the runs:

* ``22``: the closings of ``corridors:0,2,3,4,6,7,8,9,10,12,13,14,15``, ``caves:0,8,14,21``
  and ``islands:9``, and the removed teleporter of ``islands:4,6,7,9``;
* ``60``: the closings of ``corridors:16``-``59`` and of
  ``caves:1,4,5,6,9,11,12,13,16,17,18,19,34,41,44,54``.

    python benchmarks/change_training.py 22
    python benchmarks/change_training.py 60 --further 0 --set stall=0.1

With ``--exploring`` no pair is driven: after each number of further steps of the exploring
robot (failed moves streamed), it counts the plans that cross what is gone and the robot's
failed moves within ``tgng.change.BUMP_NEAR`` blocks of it so far.

Prints the mean success before the change and after each number of further steps; the
driven pairs reached / driven; the plans still crossing after each drive, with in brackets
those after a first drive that never bumped into what is gone; and the runs where a plan
still crosses after the first drive (layout, seed, plans). ``--exploring`` prints the sums of
plans crossing and the median failed moves per checkpoint.
"""
import argparse
import contextlib
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from tgng.change import apply_change, crosses, explore_on, near_blocks, reachable_pairs, run_change
from tgng.experiments import parse_setting
from tgng.learner import TGNG
from tgng.planner import NoPath, plan
from tgng.world.env import MazeEnv, explore
from tgng.world.maze import Maze

SETS: dict[str, list[tuple[str, str]]] = {
    "22": ([(f"generated:corridors:{i}", "close") for i in (0, 2, 3, 4, 6, 7, 8, 9, 10, 12, 13,
                                                             14, 15)]
           + [(f"generated:caves:{i}", "close") for i in (0, 8, 14, 21)]
           + [("generated:islands:9", "close")]
           + [(f"generated:islands:{i}", "teleporter") for i in (4, 6, 7, 9)]),
    "60": ([(f"generated:corridors:{i}", "close") for i in range(16, 60)]
           + [(f"generated:caves:{i}", "close") for i in (1, 4, 5, 6, 9, 11, 12, 13, 16, 17, 18,
                                                          19, 34, 41, 44, 54)]),
}
#: Further steps at which ``--exploring`` counts the plans that cross.
CHECKPOINTS = (0, 500, 1_000, 2_000, 5_000, 10_000, 20_000)


def driven(task: tuple[str, str, int, Sequence[int], int, dict[str, Any]]
           ) -> list[dict[str, Any]]:
    """run_change's rows for one (layout, change, seed)."""
    layout, change, seed, further, drives, learner = task
    return run_change(layout, seed=seed, change=change, further=further, drives=drives,
                      learner=learner)


def exploring(task: tuple[str, str, int, dict[str, Any]]) -> list[tuple[int, int]]:
    """(failed moves near what is gone so far, plans crossing it) at each checkpoint."""
    layout, change, seed, learner = task
    maze = Maze.load(layout)
    locations = maze.evaluation_locations()
    gone, changed = apply_change(maze, change, locations)
    # as run_change: 100,000 steps, the change, exploration on from where the robot stood
    traj = explore(maze, 100_000, seed=seed, failed_moves=True)
    model = TGNG(**learner).fit(traj.sensors, traj.motors, traj.resets, traj.failed)
    more = explore_on(changed, traj, max(CHECKPOINTS) + 1, seed=seed)
    centres = np.array([maze.block_center(*b) for b in gone])
    bumps = np.cumsum(more.failed & near_blocks(more.positions, centres))
    readings = [MazeEnv(maze).observe(loc) for loc in locations]
    pairs = reachable_pairs(changed, locations)
    out, done = [], 0
    for k in CHECKPOINTS:
        model.partial_fit(more.sensors[done:k + 1], more.motors[done:k + 1],
                          more.resets[done:k + 1], more.failed[done:k + 1])
        done = k + 1
        graph = model.graph()
        nodes = [graph.nearest(r) for r in readings]
        crossing = 0
        for s, g in pairs:
            with contextlib.suppress(NoPath):  # no plan crosses nothing
                crossing += crosses(graph, plan(graph, nodes[s], nodes[g]).nodes, maze, gone)
        out.append((int(bumps[k]), crossing))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("changes", choices=sorted(SETS))
    p.add_argument("--seeds", type=int, default=2, help="seeds 0..N-1 per change (default: 2)")
    p.add_argument("--further", default="0,20000",
                   help="further steps to score at, comma-separated (default: 0,20000)")
    p.add_argument("--drives", type=int, default=3, help="drives per pair at most (default: 3)")
    p.add_argument("--exploring", action="store_true",
                   help="count the plans crossing while the robot explores; drive no pair")
    p.add_argument("--set", type=parse_setting, action="append", default=[],
                   metavar="KEY=VALUE", help="a learner parameter, its value as JSON (repeatable)")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default: 2)")
    a = p.parse_args()
    learner = dict(a.set)
    runs = [(layout, change, seed) for layout, change in SETS[a.changes]
            for seed in range(a.seeds)]
    with ProcessPoolExecutor(a.jobs) as pool:
        if a.exploring:
            counts = np.array(list(pool.map(exploring, [(*r, learner) for r in runs])))
            print("further steps   ", list(CHECKPOINTS))
            print("plans crossing  ", counts[:, :, 1].sum(axis=0).tolist())
            print("runs with one   ", (counts[:, :, 1] > 0).sum(axis=0).tolist(), "of", len(runs))
            print("median failed moves near what is gone",
                  np.median(counts[:, :, 0], axis=0).tolist())
            return
        further = [int(k) for k in a.further.split(",")]
        rows = [row for rs in pool.map(driven, [(*r, further, a.drives, learner) for r in runs])
                for row in rs]

    def mean(at: object) -> float:
        return float(np.mean([r["success"] for r in rows if r["further"] == at]))

    drove = [r for r in rows if r["further"] == "driven"]
    still = [sum(r["still_by_drive"][k] for r in drove if len(r["still_by_drive"]) > k)
             for k in range(a.drives)]
    scores = ", ".join(f"{k}: {mean(k):.2f}" for k in further)
    print(f"before {mean('before'):.2f}; {scores}")
    print(f"driven {sum(r['success'] for r in drove):,}/{sum(r['pairs'] for r in drove):,}; "
          f"still crossing {still[0]} ({sum(r['still_unbumped'] for r in drove)})"
          + "".join(f"; after drive {k + 1}: {still[k]}" for k in range(1, a.drives)))
    print("runs still crossing:", [(r["layout"], r["seed"], r["still_crossing"]) for r in drove
                                   if r["still_crossing"]])


if __name__ == "__main__":
    main()
