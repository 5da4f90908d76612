"""How many random-exploration steps until every free block has been visited (footnote 3).

Usage: python benchmarks/exploration_coverage.py [--seeds 20] [--step-length 0.25]
Prints, per maze, the median and range of the steps needed over seeds.
"""

from __future__ import annotations

import argparse

import numpy as np

from tgng.world import LAYOUTS, STEP_LENGTH, Maze, explore


def steps_to_cover(maze: Maze, seed: int, step_length: float, budget: int = 200_000) -> int:
    """Steps until the explorer has stood in every free block (budget if never)."""
    traj = explore(maze, budget, seed=seed, step_length=step_length)
    H = maze.shape[0]
    rows = H - 1 - np.floor(traj.positions[:, 1]).astype(int)
    cols = np.floor(traj.positions[:, 0]).astype(int)
    ids = rows * maze.shape[1] + cols
    free = {r * maze.shape[1] + c for r, c in maze.free_blocks()}
    _, first = np.unique(ids, return_index=True)
    firsts = {i: f for i, f in zip(np.unique(ids), first, strict=True) if i in free}
    if len(firsts) < len(free):
        return budget
    return int(max(firsts.values())) + 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--step-length", type=float, default=STEP_LENGTH)
    args = parser.parse_args()
    for name in LAYOUTS:
        maze = Maze.load(name)
        steps = [steps_to_cover(maze, s, args.step_length) for s in range(args.seeds)]
        print(f"{name}: free blocks {len(maze.free_blocks())}, steps to visit all: "
              f"median {int(np.median(steps))}, min {min(steps)}, max {max(steps)}")


if __name__ == "__main__":
    main()
