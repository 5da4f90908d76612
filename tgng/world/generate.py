"""Generated maze layouts in four styles, for held-out and larger evaluations (issue 8).

:func:`generate_layout` returns the text of a layout in the format of
:mod:`tgng.world.maze`; ``Maze.load("generated:STYLE:SEED[:SIZE]")`` loads it.
Styles:

``rooms``
    Recursive division of the free interior by walls, each with one doorway 1-3
    blocks wide (the free space is a tree of rooms, as in the paper's second
    maze). The two rooms a wall makes differ in width, since rooms alike read
    alike to the distance sensors.
``corridors``
    Corridors 1 or 2 blocks wide grown from a long first one, each branching off
    the side of an earlier one and ending in a dead end or, for a share of them,
    running into another corridor (a loop). Corridors keep a wall between them,
    and the straight free runs along corridors of one direction and width differ
    in length, since two runs of a length read alike to the distance sensors.
``caves``
    Irregular walls from a cellular automaton; components of the free space are
    joined by tunnels, and pockets too small to keep are filled.
``islands``
    Two to four rectangular regions, each divided into rooms, separated by walls
    2 blocks thick: no walkable path joins two regions; teleporter pairs in the
    walls do (a random spanning tree of the regions, sometimes one pair more).

Every layout returned is checked before it is: its free blocks form one component
(walking and teleporting, as :meth:`~tgng.world.maze.Maze.optimal_distances`);
no two free (or teleporter) blocks touch only at a corner, which the continuous
robot of :mod:`tgng.world.env` could squeeze through although the maze's
distances do not allow it; its nine ``spread`` evaluation locations exist; and at
most ``MAX_ALIASING`` of its positions have a distance-sensor alias within
``ALIASING_RADIUS`` (:func:`aliased_fraction`, the paper's footnote 2). A layout
that fails is redrawn from the same random stream, so a (style, seed, size)
always gives the same text. The aliasing check takes 10-25 ms per 21 x 21
layout (``benchmarks/perceptual_aliasing.py --styles ...`` prints it); between
a third and a fifth of the layouts drawn pass it at size 21 (nearly all caves),
so a layout takes about 0.1 s to make. Made layouts are cached per process.
"""

from __future__ import annotations

import functools
import zlib

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from tgng.world import _kernels
from tgng.world.env import DISTANCE_SCALE
from tgng.world.maze import FREE, GENERATED_PREFIX, TELEPORTER, WALL, Maze

__all__ = [
    "STYLES",
    "MIN_SIZE",
    "ALIASING_RADIUS",
    "MAX_ALIASING",
    "MAX_ATTEMPTS",
    "generate_layout",
    "parse_generated",
    "aliased_fraction",
    "corner_contacts",
]

#: The layout styles of :func:`generate_layout`.
STYLES = ("rooms", "corridors", "caves", "islands")
#: Smallest layout side, in blocks (sides must be odd).
MIN_SIZE = 11
#: Distance-sensor units within which two readings count as aliases (one block).
ALIASING_RADIUS = 10.0
#: Largest share of positions with an alias at ``ALIASING_RADIUS`` that a
#: generated layout may have (the issue's bound for held-out distance-sensor mazes).
MAX_ALIASING = 0.01
#: Positions nearer than this (blocks) are not each other's aliases.
ALIAS_MIN_SEPARATION = 1.5
#: Spacing of the sampled positions of :func:`aliased_fraction`, blocks.
ALIAS_SPACING = 0.25
#: Layouts drawn for one (style, seed, size) before giving up.
MAX_ATTEMPTS = 500

# rooms
ROOM_MIN_SIDE = 3  # no room narrower than this
DOOR_WIDTHS = (1, 2, 3)
ROOM_MIN_DIFFERENCE = 3  # the two rooms a wall makes differ in width by at least this
ROOM_STOP_SHARE = 0.22  # a chamber of at most this share of the interior ...
ROOM_P_STOP = 0.5  # ... is left undivided with this probability
# corridors
CORRIDOR_P_WIDE = 0.4  # share of corridors 2 blocks wide
CORRIDOR_P_LOOP = 0.3  # share of corridors that run on into another one (loops)
CORRIDOR_MIN_LENGTH = 2  # blocks
CORRIDOR_LENGTH_GAP = 2  # least difference in length of two corridors alike
CORRIDOR_FREE = 0.5  # grow until this share of the interior is free ...
CORRIDOR_TRIES = 300  # ... or so many branches did not fit
# caves
CAVE_FILL = 0.45  # initial share of walls
CAVE_STEPS = 4  # cellular-automaton steps
CAVE_WALL_AT = 5  # a block becomes wall with at least this many walls in its 3 x 3
CAVE_MIN_POCKET = 6  # smaller components are filled, larger ones joined
CAVE_MIN_FREE = 0.35  # least share of free interior blocks
# islands
ISLAND_WALL = 2  # thickness of the walls between regions (a teleporter needs one free side)
ISLAND_SIDE_SHARE = 7  # a region is at least 1 / this of the layout wide (and 2 blocks)
ISLAND_P_SPLIT = 0.7  # probability of splitting each half once more
ISLAND_P_EXTRA_PAIR = 0.5  # probability of one teleporter pair beyond the spanning tree


def generate_layout(style: str, seed: int, size: int = 21) -> str:
    """The text of a generated maze layout (the format of :mod:`tgng.world.maze`).

    Parameters
    ----------
    style : {"rooms", "corridors", "caves", "islands"}
        See the module docstring.
    seed : int
        Seed (>= 0) of the layout's random stream, a ``np.random.Generator`` seeded
        with ``(seed, size, crc32(style))``; the same arguments give the same text.
    size : int, default 21
        Side of the square layout in blocks, odd and at least ``MIN_SIZE``.

    Returns
    -------
    str
        Comment lines (the arguments, and a ``; location-rule: spread`` line) and
        the layout; :meth:`Maze.from_text <tgng.world.maze.Maze.from_text>` reads it.

    Raises
    ------
    ValueError
        On an unknown style, a negative seed or a bad size.
    RuntimeError
        If no layout drawn in ``MAX_ATTEMPTS`` passes the checks.

    Examples
    --------
    >>> text = generate_layout("rooms", seed=3, size=11)
    >>> print(text.splitlines()[0])  # doctest: +ELLIPSIS
    ; generated:rooms:3:11: 71 free blocks, 0 teleporter pairs (tgng.world.generate, draw 1)
    >>> maze = Maze.from_text(text)
    >>> maze.shape, maze.location_rule, int(maze.components().max())
    ((11, 11), 'spread', 1)
    """
    if style not in STYLES:
        raise ValueError(f"unknown layout style {style!r}: expected one of {', '.join(STYLES)}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if (isinstance(size, bool) or not isinstance(size, int | np.integer) or size < MIN_SIZE
            or size % 2 == 0):
        raise ValueError(f"size must be an odd integer >= {MIN_SIZE}, got {size!r}")
    return _generate(style, int(seed), int(size))


@functools.lru_cache(maxsize=64)
def _generate(style: str, seed: int, size: int) -> str:
    rng = np.random.default_rng([seed, size, zlib.crc32(style.encode())])
    draw = _GENERATORS[style]
    for attempt in range(1, MAX_ATTEMPTS + 1):
        drawn = draw(size, rng)
        if drawn is None:
            continue
        grid, pairs = drawn
        body = _render(grid, pairs)
        maze = Maze.from_text("; location-rule: spread\n" + body)
        if not (_connected(maze) and not corner_contacts(maze.grid).any()
                and _has_locations(maze)):
            continue
        aliasing = _markov_enough(maze)
        if aliasing is not None:
            return (f"; {GENERATED_PREFIX}{style}:{seed}:{size}: {len(maze.free_blocks())} free "
                    f"blocks, {len(pairs)} teleporter pairs (tgng.world.generate, "
                    f"draw {attempt})\n"
                    f"; distance-sensor aliasing at radius {ALIASING_RADIUS:g}: "
                    f"{100 * aliasing:.2f}% of positions\n"
                    "; location-rule: spread\n" + body)
    raise RuntimeError(f"no {style} layout of size {size} for seed {seed} passed the checks "
                       f"in {MAX_ATTEMPTS} attempts")


def parse_generated(spec: str) -> str:
    """The layout text of a name ``"generated:STYLE:SEED"`` or ``"generated:STYLE:SEED:SIZE"``.

    Raises
    ------
    ValueError
        If the name is not of that form or its parts are not valid (the message
        names the valid styles).

    Examples
    --------
    >>> parse_generated("generated:caves:0:11") == generate_layout("caves", 0, 11)
    True
    """
    usage = (f"a generated layout is '{GENERATED_PREFIX}STYLE:SEED' or "
             f"'{GENERATED_PREFIX}STYLE:SEED:SIZE' with STYLE one of {', '.join(STYLES)}, "
             f"SEED an integer >= 0 and SIZE an odd integer >= {MIN_SIZE} (default 21)")
    parts = spec.removeprefix(GENERATED_PREFIX).split(":") if spec.startswith(
        GENERATED_PREFIX) else []
    if len(parts) not in (2, 3):
        raise ValueError(f"{spec!r}: {usage}")
    style, *numbers = parts
    if style not in STYLES or not all(n.isascii() and n.isdigit() for n in numbers):
        raise ValueError(f"{spec!r}: {usage}")
    seed, size = int(numbers[0]), int(numbers[1]) if len(numbers) == 2 else 21
    if size < MIN_SIZE or size % 2 == 0:
        raise ValueError(f"{spec!r}: {usage}")
    return generate_layout(style, seed, size)


# ---------------------------------------------------------------------- checks
def aliased_fraction(maze: Maze, radius: float = ALIASING_RADIUS,
                     spacing: float = ALIAS_SPACING) -> float:
    """Share of sampled free positions with a distant position of similar reading.

    Positions lie on a grid of ``spacing`` blocks over the free space; a position
    has an *alias* if another one more than ``ALIAS_MIN_SEPARATION`` blocks away
    has a noiseless distance-sensor reading within ``radius`` sensor units
    (Euclidean over the eight rays). Where aliases exist, the nearest node can
    sit in another part of the maze (the paper's footnote 2).

    Examples
    --------
    >>> aliased_fraction(Maze.load("maze"))
    0.0
    """
    offsets = np.arange(spacing / 2, 1, spacing)
    return _aliased_positions(maze, radius, offsets) / (len(maze.free_blocks()) * len(offsets) ** 2)


def _aliased_positions(maze: Maze, radius: float, offsets: np.ndarray) -> int:
    """Number of positions with an alias, sampled at ``offsets`` (x and y) in each free block."""
    H = maze.shape[0]
    blocks = maze.free_blocks()
    dx, dy = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    pts = np.column_stack([
        (blocks[:, 1, None] + dx).ravel(),
        (H - 1 - blocks[:, 0, None] + dy).ravel(),
    ])
    readings = np.empty((len(pts), _kernels.N_RAYS))
    _sense_all(maze.grid, pts, DISTANCE_SCALE, readings)
    pairs = cKDTree(readings).query_pairs(radius, output_type="ndarray")
    far = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1) > ALIAS_MIN_SEPARATION
    return len(np.unique(pairs[far].ravel()))


def _markov_enough(maze: Maze) -> float | None:
    """The maze's :func:`aliased_fraction` if it is at most ``MAX_ALIASING``, else None.

    Every other sampled offset first: the positions with an alias among that
    quarter of the samples have one among all of them too, so when they alone
    exceed the bound the full check (16 times the pairs) can be skipped.
    """
    offsets = np.arange(ALIAS_SPACING / 2, 1, ALIAS_SPACING)
    n = len(maze.free_blocks()) * len(offsets) ** 2
    if _aliased_positions(maze, ALIASING_RADIUS, offsets[::2]) > MAX_ALIASING * n:
        return None
    share = _aliased_positions(maze, ALIASING_RADIUS, offsets) / n
    return share if share <= MAX_ALIASING else None


@numba.njit(cache=True)
def _sense_all(grid: np.ndarray, pts: np.ndarray, scale: float, out: np.ndarray) -> None:
    """Noiseless distance-sensor readings at every row of ``pts`` into ``out``."""
    for i in range(pts.shape[0]):
        _kernels.sense(grid, pts[i], 1, scale, out[i])  # sensor 1: the eight distances


def corner_contacts(grid: np.ndarray) -> np.ndarray:
    """Where two enterable blocks touch only at a corner.

    A 2 x 2 window whose two diagonal blocks are free or teleporters and whose
    other two are walls: the robot can cut that corner (a step only needs to end
    in a free block) but :meth:`~tgng.world.maze.Maze.optimal_distances` cannot.

    Returns
    -------
    ndarray of bool, shape (H - 1, W - 1)
        True at the top-left block of each such window.

    Examples
    --------
    >>> int(corner_contacts(Maze.from_text("####\\n#.##\\n##.#\\n####").grid).sum())
    1
    """
    open_: NDArray[np.bool_] = grid != WALL
    a, b, c, d = open_[:-1, :-1], open_[:-1, 1:], open_[1:, :-1], open_[1:, 1:]
    return (a & d & ~b & ~c) | (b & c & ~a & ~d)


def _connected(maze: Maze) -> bool:
    return int(maze.components().max()) == 1


def _has_locations(maze: Maze) -> bool:
    try:
        maze.evaluation_locations()
    except ValueError:
        return False
    return True


def _render(grid: np.ndarray, pairs: list[tuple[tuple[int, int], tuple[int, int]]]) -> str:
    chars = np.where(grid == WALL, "#", ".").astype(object)
    for i, (a, b) in enumerate(pairs):
        chars[a] = chars[b] = chr(ord("A") + i)
    return "\n".join("".join(row) for row in chars) + "\n"


# ------------------------------------------------------------------- styles
# Each style draws (grid, teleporter pairs) from ``rng``, or None to draw again.
_Drawn = tuple[np.ndarray, list[tuple[tuple[int, int], tuple[int, int]]]] | None


def _walled(size: int) -> np.ndarray:
    grid = np.full((size, size), WALL, dtype=np.int8)
    grid[1:-1, 1:-1] = FREE
    return grid


def _divide(grid: np.ndarray, chamber: tuple[int, int, int, int], rng: np.random.Generator,
            stop_area: float, p_stop: float) -> None:
    """Recursive division of ``chamber`` = (r0, r1, c0, c1), inclusive, in place.

    A dividing wall ends on walls at both ends (never in a doorway of the walls
    around it) and leaves rooms at least ``ROOM_MIN_SIDE`` wide; it gets one
    doorway of a width drawn from ``DOOR_WIDTHS``.
    """
    stack = [chamber]
    while stack:
        r0, r1, c0, c1 = stack.pop()
        h, w = r1 - r0 + 1, c1 - c0 + 1
        if h * w <= stop_area and rng.random() < p_stop:
            continue
        rows = [k for k in range(r0 + ROOM_MIN_SIDE, r1 - ROOM_MIN_SIDE + 1)
                if grid[k, c0 - 1] == WALL and grid[k, c1 + 1] == WALL]
        cols = [k for k in range(c0 + ROOM_MIN_SIDE, c1 - ROOM_MIN_SIDE + 1)
                if grid[r0 - 1, k] == WALL and grid[r1 + 1, k] == WALL]
        rows = _unequal(rows, r0, r1)
        cols = _unequal(cols, c0, c1)
        if not rows and not cols:
            continue
        horizontal = bool(rows) and (not cols or h > w or (h == w and rng.random() < 0.5))
        if horizontal:
            k = int(rng.choice(rows))
            width = min(int(rng.choice(DOOR_WIDTHS)), w)
            start = int(rng.integers(c0, c1 - width + 2))
            grid[k, c0:c1 + 1] = WALL
            grid[k, start:start + width] = FREE
            stack += [(r0, k - 1, c0, c1), (k + 1, r1, c0, c1)]
        else:
            k = int(rng.choice(cols))
            width = min(int(rng.choice(DOOR_WIDTHS)), h)
            start = int(rng.integers(r0, r1 - width + 2))
            grid[r0:r1 + 1, k] = WALL
            grid[start:start + width, k] = FREE
            stack += [(r0, r1, c0, k - 1), (r0, r1, k + 1, c1)]


def _unequal(walls: list[int], lo: int, hi: int) -> list[int]:
    """The walls across ``lo..hi`` whose two rooms differ in width the most, up to enough.

    Siblings share a side, and rooms of one shape read alike: keep the walls
    that make widths differing by at least ``ROOM_MIN_DIFFERENCE``, else the
    most unequal ones, else (only equal halves) none.
    """
    difference = {k: abs((k - lo) - (hi - k)) for k in walls}
    best = min(max(difference.values(), default=0), ROOM_MIN_DIFFERENCE)
    return [k for k in walls if difference[k] >= best] if best > 0 else []


def _stop_area(size: int) -> float:
    return ROOM_STOP_SHARE * (size - 2) ** 2


def _rooms(size: int, rng: np.random.Generator) -> _Drawn:
    grid = _walled(size)
    _divide(grid, (1, size - 2, 1, size - 2), rng, _stop_area(size), ROOM_P_STOP)
    return grid, []


def _corridors(size: int, rng: np.random.Generator) -> _Drawn:
    """Grow corridors 1 or 2 blocks wide, each branching off the side of an earlier one.

    A new corridor touches free blocks only where it leaves its parent and, for a
    loop, where its far end runs into another corridor (else it is a dead end);
    the free runs along corridors of one direction and width differ in length by
    at least ``CORRIDOR_LENGTH_GAP``, since two runs of a length read alike.
    """
    grid = np.full((size, size), WALL, dtype=np.int8)
    lo, hi = 1, size - 2
    width = 2 if rng.random() < CORRIDOR_P_WIDE else 1
    length = int(rng.integers((size - 2) // 2, size - 1))
    across, along = int(rng.integers(lo, hi - width + 2)), int(rng.integers(lo, hi - length + 2))
    vertical = rng.random() < 0.5
    trunk = (along, along + length - 1, across, across + width - 1)  # r0, r1, c0, c1
    if not vertical:
        trunk = (trunk[2], trunk[3], trunk[0], trunk[1])
    grid[trunk[0]:trunk[1] + 1, trunk[2]:trunk[3] + 1] = FREE
    segments = [trunk]
    # the free-run lengths along the corridors so far, by (runs down, width)
    lengths: dict[tuple[bool, int], list[int]] = {(vertical, width): [length]}
    interior = (size - 2) ** 2
    failures = 0
    while failures < CORRIDOR_TRIES and np.sum(grid == FREE) < CORRIDOR_FREE * interior:
        branch = _branch(grid, segments[int(rng.integers(len(segments)))], lengths, rng)
        if branch is None:
            failures += 1
            continue
        r0, r1, c0, c1 = branch
        grid[r0:r1 + 1, c0:c1 + 1] = FREE
        segments.append(branch)
    return grid, []


def _branch(grid: np.ndarray, parent: tuple[int, int, int, int],
            lengths: dict[tuple[bool, int], list[int]],
            rng: np.random.Generator) -> tuple[int, int, int, int] | None:
    """A corridor off a side of ``parent``, as (r0, r1, c0, c1), or None if none fits."""
    size = grid.shape[0]
    pr0, pr1, pc0, pc1 = parent
    vertical = pc1 - pc0 >= pr1 - pr0  # the parent runs across, so the branch runs down
    # Work as if the branch ran down the rows of ``g`` (transposed for one across).
    g = grid if vertical else grid.T
    a0, a1, b0, b1 = (pr0, pr1, pc0, pc1) if vertical else (pc0, pc1, pr0, pr1)
    width = 2 if rng.random() < CORRIDOR_P_WIDE else 1
    if b1 - b0 + 1 < width:
        return None
    b = int(rng.integers(b0, b1 - width + 2))
    step = 1 if rng.random() < 0.5 else -1
    first = a1 + 1 if step > 0 else a0 - 1
    cols = slice(b - 1, b + width + 1)  # the branch and a wall on either side
    run, row = 0, first  # rows on which the branch and its side walls would be all wall
    while 1 <= row <= size - 2 and np.all(g[row, cols] == WALL):
        run, row = run + 1, row + step
    same = lengths.setdefault((vertical, width), [])
    # The free run a ray along the branch sees goes on through its parent (and on
    # through the corridor a loop runs into): those runs must differ, not the lengths.
    behind = _free_run(g[:, b], first - step, -step)

    def distinct(run_length: int) -> bool:
        return all(abs(run_length - n) >= CORRIDOR_LENGTH_GAP for n in same)

    if 1 <= row <= size - 2 and run >= CORRIDOR_MIN_LENGTH and rng.random() < CORRIDOR_P_LOOP \
            and np.all(g[row, b:b + width] == FREE):
        length = run  # it runs into another corridor: a loop
        seen = behind + length + _free_run(g[:, b], row, step)
        if not distinct(seen):
            return None
    else:  # a dead end, with a wall (or the border) beyond it
        longest = min(run if row in (0, size - 1) else run - 1,
                      int(rng.integers(CORRIDOR_MIN_LENGTH, size)))
        fits = [n for n in range(longest, CORRIDOR_MIN_LENGTH - 1, -1) if distinct(behind + n)]
        if not fits:
            return None
        length = fits[0]
        seen = behind + length
    same.append(seen)
    lo, hi = sorted((first, first + step * (length - 1)))
    return (lo, hi, b, b + width - 1) if vertical else (b, b + width - 1, lo, hi)


def _free_run(line: np.ndarray, start: int, step: int) -> int:
    """Number of free blocks of ``line`` from ``start`` on in steps of ``step``."""
    n = 0
    while 0 <= start < len(line) and line[start] == FREE:
        n, start = n + 1, start + step
    return n


def _caves(size: int, rng: np.random.Generator) -> _Drawn:
    inner = (slice(1, size - 1), slice(1, size - 1))
    wall = np.ones((size, size), dtype=bool)
    wall[inner] = rng.random((size - 2, size - 2)) < CAVE_FILL
    kernel = np.ones((3, 3), dtype=int)
    for _ in range(CAVE_STEPS):  # the interior mirrored at the border, which is no wall of it
        count = ndimage.convolve(wall[inner].astype(int), kernel, mode="mirror")
        wall[inner] = count >= CAVE_WALL_AT
    while True:
        # open one wall of every corner contact: it joins the two blocks properly
        contacts = np.argwhere(corner_contacts(np.where(wall, WALL, FREE)))
        if len(contacts):
            for r, c in contacts:
                if wall[r, c + 1] and wall[r + 1, c]:  # the contact is (r, c)-(r+1, c+1)
                    blocks = [(r, c + 1), (r + 1, c)]
                else:
                    blocks = [(r, c), (r + 1, c + 1)]
                wall[blocks[int(rng.integers(2))]] = False
            continue
        labels, n = ndimage.label(~wall)
        if n <= 1:
            break
        sizes = np.bincount(labels.ravel())[1:]
        main = 1 + int(np.argmax(sizes))
        small = [k + 1 for k in range(n) if k + 1 != main and sizes[k] < CAVE_MIN_POCKET]
        if small:
            wall[np.isin(labels, small)] = True
            continue
        other = next(k + 1 for k in range(n) if k + 1 != main)
        _tunnel(wall, np.argwhere(labels == other), np.argwhere(labels == main), rng)
    grid = np.where(wall, WALL, FREE).astype(np.int8)
    return (grid, []) if np.mean(grid[inner] == FREE) >= CAVE_MIN_FREE else None


def _tunnel(wall: np.ndarray, src: np.ndarray, dst: np.ndarray,
            rng: np.random.Generator) -> None:
    """Carve an L-shaped tunnel between the nearest blocks of ``src`` and ``dst``."""
    dist, nearest = cKDTree(dst).query(src)
    i = int(np.argmin(dist))
    (r0, c0), (r1, c1) = src[i], dst[np.asarray(nearest)[i]]
    if rng.random() < 0.5:  # rows first, then columns, or the other way round
        wall[min(r0, r1):max(r0, r1) + 1, c0] = False
        wall[r1, min(c0, c1):max(c0, c1) + 1] = False
    else:
        wall[r0, min(c0, c1):max(c0, c1) + 1] = False
        wall[min(r0, r1):max(r0, r1) + 1, c1] = False


def _split(lo: int, hi: int, rng: np.random.Generator, avoid: int | None = None) -> int | None:
    """First block of a wall ``ISLAND_WALL`` thick that cuts ``lo..hi`` in two, or None.

    The two parts are at least ``max(2, size // ISLAND_SIDE_SHARE)`` long and
    differ in length by at least ``ROOM_MIN_DIFFERENCE`` where they can; the wall
    starts at least ``ROOM_MIN_DIFFERENCE`` blocks from ``avoid`` (another wall
    along it).
    """
    side = max(2, (hi + 2) // ISLAND_SIDE_SHARE)  # hi + 2: the layout's size
    options = np.arange(lo + side, hi - side - ISLAND_WALL + 2)
    if avoid is not None:
        options = options[np.abs(options - avoid) >= ROOM_MIN_DIFFERENCE]
    unequal = options[np.abs((options - lo) - (hi - options - ISLAND_WALL + 1))
                      >= ROOM_MIN_DIFFERENCE]
    options = unequal if len(unequal) else options
    return int(rng.choice(options)) if len(options) else None


def _islands(size: int, rng: np.random.Generator) -> _Drawn:
    grid = _walled(size)
    lo, hi = 1, size - 2
    regions = []
    vertical = rng.random() < 0.5  # the first wall runs down (else across) the layout
    k = _split(lo, hi, rng)
    assert k is not None, "a layout of at least MIN_SIZE always has room for the first wall"
    previous = None  # the second walls of the two halves do not line up
    for a, b in [(lo, k - 1), (k + ISLAND_WALL, hi)]:
        m = _split(lo, hi, rng, avoid=previous) if rng.random() < ISLAND_P_SPLIT else None
        previous = m if m is not None else previous
        parts = [(lo, hi)] if m is None else [(lo, m - 1), (m + ISLAND_WALL, hi)]
        for p, q in parts:
            regions.append((p, q, a, b) if vertical else (a, b, p, q))
    grid[1:-1, 1:-1] = WALL
    for r0, r1, c0, c1 in regions:
        grid[r0:r1 + 1, c0:c1 + 1] = FREE
        _divide(grid, (r0, r1, c0, c1), rng, _stop_area(size), ROOM_P_STOP)
    labels, n = ndimage.label(grid == FREE)
    order = rng.permutation(n) + 1
    links = [(int(order[i]), int(order[rng.integers(i)])) for i in range(1, n)]
    if n > 2 and rng.random() < ISLAND_P_EXTRA_PAIR:
        a, b = rng.choice(n, size=2, replace=False) + 1
        links.append((int(a), int(b)))
    pairs = []
    for a, b in links:
        end_a, end_b = [_place_teleporter(grid, labels, region, rng) for region in (a, b)]
        if end_a is None or end_b is None:
            return None  # no room for a teleporter: draw again
        pairs.append((end_a, end_b))
    return grid, pairs


def _place_teleporter(grid: np.ndarray, labels: np.ndarray, region: int,
                      rng: np.random.Generator) -> tuple[int, int] | None:
    """Turn a wall block with one free side, in ``region``, into a teleporter.

    Not a corner of the border, nor next to another teleporter (each keeps an
    open side of its own).
    """
    free = np.pad(grid == FREE, 1)
    label = np.pad(labels, 1)
    sides = [(slice(0, -2), slice(1, -1)), (slice(2, None), slice(1, -1)),
             (slice(1, -1), slice(0, -2)), (slice(1, -1), slice(2, None))]
    n_free = sum(free[s].astype(int) for s in sides)
    open_label = sum(free[s] * label[s] for s in sides)  # the one free side's label
    ok = (grid == WALL) & (n_free == 1) & (open_label == region)
    ok &= ~ndimage.maximum_filter(grid == TELEPORTER, size=3, mode="constant")
    ok[[0, 0, -1, -1], [0, -1, 0, -1]] = False
    candidates = [(int(r), int(c)) for r, c in np.argwhere(ok)]
    rng.shuffle(candidates)
    for r, c in candidates:
        grid[r, c] = TELEPORTER
        window = grid[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
        if not corner_contacts(window).any():
            return r, c
        grid[r, c] = WALL
    return None


_GENERATORS = {"rooms": _rooms, "corridors": _corridors, "caves": _caves, "islands": _islands}
