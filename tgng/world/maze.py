"""Maze layouts: a grid of square blocks that are free, wall, or teleporter.

Coordinates
-----------
A block is 1 unit wide. Position ``(x, y)`` is continuous with ``x`` growing to
the right and ``y`` growing *up*: the block in text row ``r`` (0 = first line of
the layout file) and column ``c`` covers ``c <= x < c + 1`` and
``H - 1 - r <= y < H - r``, where ``H`` is the number of rows. So the first line
of a layout file is the top of the maze, and ``+x``/``+y`` are right/up.

Layout files
------------
Plain text, one character per block; lines starting with ``;`` are comments::

    ; a tiny room with one teleporter pair
    #######
    #A...B#
    #.....#
    #B...A#   <- not valid: each letter must appear exactly twice
    #######

``#`` is a wall, ``.`` is free, and a letter ``A``-``Z`` is a teleporter; each
letter must appear exactly twice (a pair) and each teleporter block must have
exactly one free orthogonal neighbour, its *open side*. Entering a teleporter
block puts the agent at the centre of the open-side block of its counterpart.
The outer border must be walls or teleporters so that the agent cannot leave.

A comment line ``; location-rule: spread`` chooses how the nine evaluation
locations are picked (see :meth:`Maze.evaluation_locations`); without it a layout
gets the paper's rule (``paper``), as the three shipped layouts do. Generated
layouts (:func:`tgng.world.generate.generate_layout`) carry ``spread``.

Generated layouts
-----------------
:meth:`Maze.load` also accepts ``"generated:STYLE:SEED"`` or
``"generated:STYLE:SEED:SIZE"`` (e.g. ``"generated:rooms:3"``), the layout that
:func:`~tgng.world.generate.generate_layout` makes for those arguments.
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["FREE", "WALL", "TELEPORTER", "Maze", "LAYOUTS", "LOCATION_RULES",
           "GENERATED_PREFIX", "MIN_LOCATION_SEPARATION"]

FREE = 0
WALL = 1
TELEPORTER = 2

#: Names of the layouts shipped with the package (the paper's three mazes).
LAYOUTS = ("empty", "maze", "teleport")

#: Rules for the nine evaluation locations (:meth:`Maze.evaluation_locations`).
LOCATION_RULES = ("paper", "spread")
#: Prefix of a generated layout's name in :meth:`Maze.load`.
GENERATED_PREFIX = "generated:"
#: Least distance, in blocks between block centres, of two locations of the
#: ``spread`` rule.
MIN_LOCATION_SEPARATION = 3.0

_ORTHOGONAL = ((-1, 0), (1, 0), (0, -1), (0, 1))  # (d_row, d_col)
_LOCATION_RULE_LINE = re.compile(r"^;\s*location-rule\s*:\s*(\S*)\s*$")


@dataclass(frozen=True, eq=False)
class Maze:
    """A maze of square blocks.

    Parameters
    ----------
    grid : ndarray of int8, shape (H, W)
        ``FREE``, ``WALL`` or ``TELEPORTER`` per block; row 0 is the top.
    exits : ndarray of float64, shape (H, W, 2)
        For a teleporter block, the ``(x, y)`` position at which entering it puts
        the agent (the centre of its counterpart's open-side block); NaN elsewhere.
    pairs : tuple of ((row, col), (row, col))
        The teleporter pairs.
    name : str
        A label (the layout name or file stem).
    location_rule : {"paper", "spread"}
        How :meth:`evaluation_locations` picks the nine locations; set by a
        ``; location-rule:`` line of the layout, ``"paper"`` without one.

    Use :meth:`load` or :meth:`from_text` rather than building one by hand.
    """

    grid: np.ndarray
    exits: np.ndarray
    pairs: tuple[tuple[tuple[int, int], tuple[int, int]], ...] = ()
    name: str = "maze"
    location_rule: str = "paper"

    def __post_init__(self) -> None:
        if self.location_rule not in LOCATION_RULES:
            raise ValueError(f"location rule must be one of {LOCATION_RULES}, "
                             f"got {self.location_rule!r}")

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, name_or_path: str | Path) -> Maze:
        """Load a shipped layout by name, a generated layout, or a layout file by path.

        ``name_or_path`` is one of ``LAYOUTS``, ``"generated:STYLE:SEED"`` or
        ``"generated:STYLE:SEED:SIZE"`` (see
        :func:`~tgng.world.generate.generate_layout`; the maze's name is that
        string), or the path of a layout file (the maze's name is its stem).

        Raises
        ------
        FileNotFoundError
            If it is neither a shipped layout, nor a generated one, nor an
            existing file.
        ValueError
            If the layout is malformed (see :meth:`from_text`), or a generated
            layout's style, seed or size is not valid.

        Examples
        --------
        >>> Maze.load("teleport")
        Maze('teleport', 21x21, free=304, teleporter_pairs=3)
        >>> Maze.load("generated:rooms:3").location_rule
        'spread'
        """
        if isinstance(name_or_path, str) and name_or_path in LAYOUTS:
            text = resources.files("tgng.world").joinpath(f"layouts/{name_or_path}.txt").read_text()
            return cls.from_text(text, name=name_or_path)
        if isinstance(name_or_path, str) and name_or_path.startswith(GENERATED_PREFIX):
            from tgng.world.generate import parse_generated  # generate imports this module

            return cls.from_text(parse_generated(name_or_path), name=name_or_path)
        path = Path(name_or_path)
        if not path.is_file():
            raise FileNotFoundError(
                f"no maze layout {str(name_or_path)!r}: not one of {LAYOUTS}, not "
                f"'{GENERATED_PREFIX}STYLE:SEED[:SIZE]' and not a file"
            )
        return cls.from_text(path.read_text(), name=path.stem)

    @classmethod
    def from_text(cls, text: str, *, name: str = "maze") -> Maze:
        """Parse a layout (see the module docstring for the format).

        Raises
        ------
        ValueError
            On ragged rows, unknown characters, an open border, a teleporter letter
            that does not appear exactly twice, or a teleporter without exactly one
            free orthogonal neighbour; or on an unknown ``; location-rule:``.
        """
        location_rule = "paper"
        for line in text.splitlines():
            match = _LOCATION_RULE_LINE.match(line.strip())
            if match:
                location_rule = match.group(1)
                if location_rule not in LOCATION_RULES:
                    raise ValueError(f"unknown location rule {location_rule!r}: "
                                     f"expected one of {LOCATION_RULES}")
        rows = [line.rstrip("\n") for line in text.splitlines()]
        rows = [r for r in rows if r.strip() and not r.lstrip().startswith(";")]
        if not rows:
            raise ValueError("empty maze layout")
        width = len(rows[0])
        if any(len(r) != width for r in rows):
            raise ValueError("maze layout rows differ in length")
        H, W = len(rows), width
        grid = np.empty((H, W), dtype=np.int8)
        letters: dict[str, list[tuple[int, int]]] = {}
        for r, line in enumerate(rows):
            for c, ch in enumerate(line):
                if ch == "#":
                    grid[r, c] = WALL
                elif ch == ".":
                    grid[r, c] = FREE
                elif "A" <= ch <= "Z":
                    grid[r, c] = TELEPORTER
                    letters.setdefault(ch, []).append((r, c))
                else:
                    raise ValueError(f"unknown maze character {ch!r} at row {r}, column {c}")
        border = np.concatenate([grid[0], grid[-1], grid[:, 0], grid[:, -1]])
        if np.any(border == FREE):
            raise ValueError("the maze border must be closed (walls or teleporters)")
        exits = np.full((H, W, 2), np.nan)
        pairs = []
        for ch, blocks in sorted(letters.items()):
            if len(blocks) != 2:
                raise ValueError(f"teleporter {ch!r} appears {len(blocks)} times, not twice")
            open_sides = [_open_side(grid, b, ch) for b in blocks]
            for (r, c), (orow, ocol) in zip(blocks, reversed(open_sides), strict=True):
                exits[r, c] = _center(H, orow, ocol)
            pairs.append((blocks[0], blocks[1]))
        if not np.any(grid == FREE):
            raise ValueError("the maze has no free block")
        return cls(grid=grid, exits=exits, pairs=tuple(pairs), name=name,
                   location_rule=location_rule)

    # --------------------------------------------------------------- geometry
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: rows and columns of blocks."""
        return self.grid.shape

    def block_center(self, row: int, col: int) -> np.ndarray:
        """The ``(x, y)`` centre of the block in text row ``row``, column ``col``."""
        return np.array(_center(self.shape[0], row, col))

    def block_of(self, x: float, y: float) -> tuple[int, int]:
        """The ``(row, col)`` of the block containing position ``(x, y)``."""
        return self.shape[0] - 1 - math.floor(y), math.floor(x)

    def free_blocks(self) -> np.ndarray:
        """``(row, col)`` of every free block, shape (K, 2), in reading order."""
        return np.argwhere(self.grid == FREE)

    # ------------------------------------------------------------ evaluation
    def evaluation_locations(self) -> np.ndarray:
        """The nine test locations of section III, as block centres, shape (9, 2).

        Rule ``"paper"`` (:attr:`location_rule`; the shipped layouts): the
        left-most, centre and right-most free blocks of the top, centre and
        bottom rows that contain a free block, in that order (top-left first).
        The centre row is the free row nearest to the middle row (the upper one on
        a tie); the centre block of a row is its free block nearest to the middle
        column (the left one on a tie). On an irregular layout two of these can be
        one block, or neighbours, or in different components.

        Rule ``"spread"`` (generated layouts): take the largest :meth:`components`
        component (walking and teleporting; the first one in reading order on a
        tie) and split its bounding box into 3 x 3 equal regions; for each region
        in reading order (top-left first), take the block of the component nearest
        to the region's centre, by Euclidean distance between block indices, among
        those at least ``MIN_LOCATION_SEPARATION`` blocks from every block already
        taken (ties go to the first block in reading order). So the nine are
        distinct, pairwise at least that far apart, and reachable from each other.

        Raises
        ------
        ValueError
            For ``"spread"``, if fewer than nine blocks so far apart exist.

        Examples
        --------
        >>> Maze.load("maze").evaluation_locations()[:3]
        array([[ 1.5, 19.5],
               [10.5, 19.5],
               [19.5, 19.5]])
        """
        if self.location_rule == "spread":
            return self._spread_locations()
        H, W = self.shape
        free_rows = [r for r in range(H) if np.any(self.grid[r] == FREE)]
        mid_row = min(free_rows, key=lambda r: (abs(r - (H - 1) / 2), r))
        out = []
        for r in (free_rows[0], mid_row, free_rows[-1]):
            cols = np.flatnonzero(self.grid[r] == FREE)
            mid_col = min(cols, key=lambda c: (abs(c - (W - 1) / 2), c))
            for c in (cols[0], mid_col, cols[-1]):
                out.append(self.block_center(r, int(c)))
        return np.array(out)

    def _spread_locations(self) -> np.ndarray:
        labels = self.components()
        biggest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
        blocks = np.argwhere(labels == biggest)  # reading order
        low, span = blocks.min(axis=0), np.ptp(blocks, axis=0) + 1  # the bounding box
        chosen: list[np.ndarray] = []
        for i in range(3):
            for j in range(3):
                target = low + np.array([2 * i + 1, 2 * j + 1]) * span / 6 - 0.5
                ok = np.ones(len(blocks), dtype=bool)
                for b in chosen:
                    ok &= np.hypot(*(blocks - b).T) >= MIN_LOCATION_SEPARATION
                if not ok.any():
                    raise ValueError(f"{self.name}: fewer than nine connected free blocks "
                                     f"{MIN_LOCATION_SEPARATION:g} blocks apart")
                candidates = blocks[ok]
                chosen.append(candidates[np.argmin(np.hypot(*(candidates - target).T))])
        return np.array([self.block_center(int(r), int(c)) for r, c in chosen])

    def components(self, *, teleport: bool = True) -> np.ndarray:
        """Label the free blocks by the connected part of the maze they are in.

        Two free blocks are connected if the agent can walk from one to the other
        (orthogonal steps; the diagonal steps of :meth:`optimal_distances` join
        nothing more, as they need both orthogonal blocks free) and, if
        ``teleport``, also go through teleporter pairs.

        Returns
        -------
        ndarray of int, shape (H, W)
            0 for walls and teleporters; free blocks numbered 1, 2, ... by
            component, in the reading order of each component's first block.

        Examples
        --------
        >>> tele = Maze.load("teleport")
        >>> int(tele.components().max()), int(tele.components(teleport=False).max())
        (1, 1)
        """
        from scipy import ndimage

        labels, n = ndimage.label(self.grid == FREE)  # 4-connected, in scan order
        parent = list(range(n + 1))

        def root(k: int) -> int:
            while parent[k] != k:
                parent[k] = parent[parent[k]]
                k = parent[k]
            return k

        if teleport:
            for a, b in self.pairs:
                ra = root(labels[_open_side(self.grid, a, "?")])
                rb = root(labels[_open_side(self.grid, b, "?")])
                parent[max(ra, rb)] = min(ra, rb)
        roots = np.array([root(k) for k in range(n + 1)])
        _, first = np.unique(roots[labels], return_inverse=True)  # 0 stays 0: roots[0] = 0
        return first.reshape(labels.shape)

    def optimal_distances(self, source: tuple[float, float]) -> np.ndarray:
        """Approximate shortest path lengths from a position (footnote 4).

        Movements go from the centre of a free block to the centre of any of its
        eight neighbours (length 1 or sqrt 2; a diagonal move only where both
        orthogonal blocks it passes are free, so no corner is cut), and through a
        teleporter from the block on its open side to the open-side block of its
        counterpart (length 1: one step into the teleporter).

        Returns
        -------
        ndarray of float64, shape (H, W)
            Distance from the block containing ``source`` to every block; inf for
            walls, teleporters and unreachable blocks.
        """
        H, W = self.shape
        g = self.grid
        dist = np.full((H, W), np.inf)
        start = self.block_of(*source)
        if g[start] != FREE:
            raise ValueError(f"source {source} is not in a free block")
        jumps: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for (r, c) in map(tuple, np.argwhere(g == TELEPORTER)):
            front = _open_side(g, (r, c), "?")
            dest = self.block_of(*self.exits[r, c])
            jumps.setdefault(front, []).append(dest)
        dist[start] = 0.0
        heap = [(0.0, start)]
        # Invariant: a block popped with d == dist[block] has its final distance.
        while heap:
            d, (r, c) = heapq.heappop(heap)
            if d > dist[r, c]:
                continue
            moves = []
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    if dr == dc == 0:
                        continue
                    nr, nc = r + dr, c + dc
                    if g[nr, nc] != FREE:
                        continue
                    if dr and dc and (g[r + dr, c] != FREE or g[r, c + dc] != FREE):
                        continue
                    moves.append(((nr, nc), math.hypot(dr, dc)))
            moves.extend((dest, 1.0) for dest in jumps.get((r, c), ()))
            for (nr, nc), w in moves:
                if d + w < dist[nr, nc]:
                    dist[nr, nc] = d + w
                    heapq.heappush(heap, (d + w, (nr, nc)))
        return dist

    def changed(self, *, close: Sequence[tuple[int, int]] = (),
                remove_pairs: Sequence[int] = ()) -> Maze:
        """The same maze after the world changed: a new :class:`Maze` (this one is kept).

        Parameters
        ----------
        close : sequence of (row, col)
            Free blocks that become walls (a passage closes).
        remove_pairs : sequence of int
            Indices into :attr:`pairs` of teleporter pairs that are taken away; both of
            their blocks become walls, so a step into one fails as into any wall.

        The name and the location rule are kept; the evaluation locations of the changed
        maze may differ, so an experiment that compares before and after keeps the
        original's (:func:`tgng.evaluation.score_map` ``locations``).

        Raises
        ------
        ValueError
            If a block to close is not free, or a pair index is out of range.

        Examples
        --------
        >>> m = Maze.load("teleport")
        >>> len(m.changed(remove_pairs=[0]).pairs) == len(m.pairs) - 1
        True
        """
        grid = self.grid.copy()
        exits = self.exits.copy()
        for row, col in close:
            if not (0 <= row < grid.shape[0] and 0 <= col < grid.shape[1]) \
                    or grid[row, col] != FREE:
                raise ValueError(f"block ({row}, {col}) is not a free block of {self.name}")
            grid[row, col] = WALL
        drop = set()
        for i in remove_pairs:
            if not 0 <= i < len(self.pairs):
                raise ValueError(f"{self.name} has no teleporter pair {i} "
                                 f"(it has {len(self.pairs)})")
            drop.add(i)
            for block in self.pairs[i]:
                grid[block] = WALL
                exits[block] = np.nan
        pairs = tuple(p for i, p in enumerate(self.pairs) if i not in drop)
        return Maze(grid=grid, exits=exits, pairs=pairs, name=self.name,
                    location_rule=self.location_rule)

    def __repr__(self) -> str:
        H, W = self.shape
        n_tel = int(np.sum(self.grid == TELEPORTER)) // 2
        free = len(self.free_blocks())
        return f"Maze({self.name!r}, {H}x{W}, free={free}, teleporter_pairs={n_tel})"

    def to_text(self) -> str:
        """The layout as text that :meth:`from_text` reads (teleporter letters renumbered).

        A ``; location-rule:`` line comes first unless the rule is ``"paper"``.
        """
        chars = np.where(self.grid == WALL, "#", ".").astype(object)
        for i, (a, b) in enumerate(self.pairs):
            chars[a] = chars[b] = chr(ord("A") + i)
        head = "" if self.location_rule == "paper" else f"; location-rule: {self.location_rule}\n"
        return head + "\n".join("".join(row) for row in chars) + "\n"


def _center(H: int, row: int, col: int) -> tuple[float, float]:
    return (col + 0.5, H - 1 - row + 0.5)


def _open_side(grid: np.ndarray, block: tuple[int, int], label: str) -> tuple[int, int]:
    r, c = block
    H, W = grid.shape
    sides = [
        (r + dr, c + dc)
        for dr, dc in _ORTHOGONAL
        if 0 <= r + dr < H and 0 <= c + dc < W and grid[r + dr, c + dc] == FREE
    ]
    if len(sides) != 1:
        raise ValueError(
            f"teleporter {label!r} at row {r}, column {c} has {len(sides)} free "
            "orthogonal neighbours; it needs exactly one (its open side)"
        )
    return sides[0]
