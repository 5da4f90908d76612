"""How Markovian the distance sensors are in each maze (the paper's footnote 2).

Usage: python benchmarks/perceptual_aliasing.py [--radius 5 10 20]
           [--generated STYLE:SEED[:SIZE] ...] [--styles STYLE ...] [--seeds 0-9] [--size 21]

Samples positions on a grid of 1/4 block over the free space and counts the
positions that have an *alias*: another position more than 1.5 blocks away whose
noiseless distance-sensor reading lies within ``radius`` sensor units
(:func:`tgng.world.generate.aliased_fraction`). Where aliases exist, the nearest
node can sit in another part of the maze and the map links places the robot
cannot move between.

Without options it measures the three shipped layouts. ``--generated`` names
generated layouts one by one; ``--styles`` (default: all four) with ``--seeds``
(a range ``0-9`` or a list ``0,3,7``) measures each style for each seed. One
line per layout: the share of positions with an alias at each radius, how long
the check took at the first radius, and how long the layout took to make
(the generator redraws layouts above ``MAX_ALIASING`` at ``ALIASING_RADIUS``).
"""

from __future__ import annotations

import argparse
import time

from tgng.world import LAYOUTS, STYLES, Maze
from tgng.world.generate import ALIASING_RADIUS, GENERATED_PREFIX, MAX_ALIASING, aliased_fraction


def seed_list(text: str) -> list[int]:
    """``"0-9"`` or ``"0,3,7"`` (or a mix, ``"0-4,10"``) as a list of seeds."""
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds.extend(range(int(lo), int(hi or lo) + 1))
    return seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--radius", type=float, nargs="+", default=[5.0, 10.0, 20.0])
    parser.add_argument("--generated", nargs="+", default=[], metavar="STYLE:SEED[:SIZE]",
                        help="generated layouts to measure")
    parser.add_argument("--styles", nargs="+", choices=STYLES, default=None,
                        help="styles to measure for each of --seeds (default: all)")
    parser.add_argument("--seeds", type=seed_list, default=None,
                        help="seeds of --styles, e.g. 0-9 or 0,3,7")
    parser.add_argument("--size", type=int, default=21, help="side of --styles layouts")
    args = parser.parse_args()
    names = [GENERATED_PREFIX + g.removeprefix(GENERATED_PREFIX) for g in args.generated]
    if args.styles is not None or args.seeds is not None:
        names += [f"{GENERATED_PREFIX}{style}:{seed}:{args.size}"
                  for style in args.styles or STYLES for seed in args.seeds or [0]]
    if not names:
        names = list(LAYOUTS)
    else:
        print(f"(generated layouts are redrawn above {100 * MAX_ALIASING:g}% at radius "
              f"{ALIASING_RADIUS:g})")
    for name in names:
        t0 = time.perf_counter()
        maze = Maze.load(name)
        made = time.perf_counter() - t0
        shares, took = [], None
        for r in args.radius:
            t0 = time.perf_counter()
            shares.append(f"radius {r:g}: {100 * aliased_fraction(maze, r):.1f}%")
            took = time.perf_counter() - t0 if took is None else took
        timing = f"check {1000 * took:.0f} ms"
        if name.startswith(GENERATED_PREFIX):
            timing += f", made in {made:.2f} s"
        print(f"{name}: positions with an alias {', '.join(shares)} ({timing})")


if __name__ == "__main__":
    main()
