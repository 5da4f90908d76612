"""How Markovian the distance sensors are in each maze (the paper's footnote 2).

Usage: python benchmarks/perceptual_aliasing.py [--radius 5 10 20]

Samples positions on a grid of 1/4 block over the free space and counts the
positions that have an *alias*: another position more than 1.5 blocks away whose
noiseless distance-sensor reading lies within ``radius`` sensor units. Where
aliases exist, the nearest node can sit in another part of the maze and the map
links places the robot cannot move between.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from tgng.world import LAYOUTS, Maze, MazeEnv


def aliased_fraction(maze: Maze, radius: float, spacing: float = 0.25) -> float:
    """Share of sampled free positions with a distant position of similar reading."""
    env = MazeEnv(maze, sensor="distance")
    offsets = np.arange(spacing / 2, 1, spacing)
    H = maze.shape[0]
    pts = np.array([(c + dx, H - 1 - r + dy) for r, c in maze.free_blocks()
                    for dx in offsets for dy in offsets])
    readings = np.array([env.observe(p) for p in pts])
    pairs = cKDTree(readings).query_pairs(radius, output_type="ndarray")
    far = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1) > 1.5
    return len(np.unique(pairs[far].ravel())) / len(pts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--radius", type=float, nargs="+", default=[5.0, 10.0, 20.0])
    args = parser.parse_args()
    for name in LAYOUTS:
        maze = Maze.load(name)
        shares = ", ".join(f"radius {r:g}: {100 * aliased_fraction(maze, r):.1f}%"
                           for r in args.radius)
        print(f"{name}: positions with an alias {shares}")


if __name__ == "__main__":
    main()
