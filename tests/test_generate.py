"""Generated maze layouts (tgng.world.generate) and the rules for the nine evaluation locations."""

import hashlib
import itertools

import numpy as np
import pytest

from tgng.world import FREE, LAYOUTS, STYLES, Maze, explore, generate_layout
from tgng.world.generate import MAX_ALIASING, _generate, aliased_fraction, corner_contacts
from tgng.world.maze import MIN_LOCATION_SEPARATION

SEEDS = range(12)

# The paper's rule on the shipped layouts: the published reproduction figures depend on these.
PAPER_LOCATIONS = [[1.5, 19.5], [10.5, 19.5], [19.5, 19.5],
                   [1.5, 10.5], [10.5, 10.5], [19.5, 10.5],
                   [1.5, 1.5], [10.5, 1.5], [19.5, 1.5]]


@pytest.fixture(scope="module")
def generated() -> dict[tuple[str, int], Maze]:
    return {(style, seed): Maze.load(f"generated:{style}:{seed}")
            for style in STYLES for seed in SEEDS}


def _assert_connected(maze: Maze) -> None:
    """Every free block reaches every other, walking and teleporting (Maze.optimal_distances)."""
    free = maze.grid == FREE
    for block in maze.free_blocks()[[0, -1]]:
        assert np.isfinite(maze.optimal_distances(maze.block_center(*block))[free]).all()
    # and the continuous robot can cut no corner that optimal_distances cannot
    assert not corner_contacts(maze.grid).any()


def _assert_spread_locations(maze: Maze) -> None:
    locations = maze.evaluation_locations()
    assert locations.shape == (9, 2)
    blocks = [maze.block_of(*loc) for loc in locations]
    assert all(maze.grid[b] == FREE for b in blocks)
    for a, b in itertools.combinations(blocks, 2):
        assert np.hypot(a[0] - b[0], a[1] - b[1]) >= MIN_LOCATION_SEPARATION
    distances = maze.optimal_distances(locations[0])
    assert all(np.isfinite(distances[b]) for b in blocks)


def test_every_generated_layout_is_connected(generated):
    for maze in generated.values():
        _assert_connected(maze)
        assert maze.components().max() == 1


def test_islands_are_joined_only_by_teleporters(generated):
    for (style, _), maze in generated.items():
        regions = maze.components(teleport=False).max()
        if style == "islands":
            assert regions >= 2  # no walkable path between two regions ...
            assert len(maze.pairs) >= regions - 1  # ... only teleporter pairs
        else:
            assert regions == 1 and maze.pairs == ()


def test_generated_layouts_are_markov_to_the_distance_sensors(generated):
    for maze in generated.values():
        assert aliased_fraction(maze) <= MAX_ALIASING


def test_generated_layouts_get_nine_spread_locations(generated):
    for maze in generated.values():
        assert maze.location_rule == "spread"
        _assert_spread_locations(maze)


def test_shipped_layouts_keep_the_papers_locations():
    for name in LAYOUTS:
        maze = Maze.load(name)
        assert maze.location_rule == "paper"
        assert maze.evaluation_locations().tolist() == PAPER_LOCATIONS


def test_a_layout_chooses_its_location_rule():
    text = Maze.load("maze").to_text()
    assert not text.startswith(";")  # the paper's rule is the default and not written
    spread = Maze.from_text("; location-rule: spread\n" + text)
    assert spread.location_rule == "spread"
    _assert_spread_locations(spread)
    assert spread.evaluation_locations().tolist() != PAPER_LOCATIONS
    again = Maze.from_text(spread.to_text())
    assert again.location_rule == "spread"
    assert np.array_equal(again.evaluation_locations(), spread.evaluation_locations())
    with pytest.raises(ValueError, match="unknown location rule 'nearest'"):
        Maze.from_text("; location-rule: nearest\n" + text)


def test_spread_locations_lie_in_the_largest_component():
    rows = ["#" * 15] + ["#.........#...#"] * 9 + ["#" * 15]  # rooms of 81 and 27 blocks
    maze = Maze.from_text("; location-rule: spread\n" + "\n".join(rows))
    _assert_spread_locations(maze)
    assert all(x < 10 for x, _ in maze.evaluation_locations())
    with pytest.raises(ValueError, match="fewer than nine"):
        Maze.from_text("; location-rule: spread\n#####\n#...#\n#...#\n#...#\n#####"
                       ).evaluation_locations()


def test_same_arguments_same_layout_and_seeds_differ():
    for style in STYLES:
        text = generate_layout(style, 7)
        _generate.cache_clear()  # make it again, not from the cache
        assert generate_layout(style, 7) == text
        bodies = {Maze.from_text(generate_layout(style, s)).to_text() for s in range(6)}
        assert len(bodies) == 6


def test_layouts_stay_the_same_across_versions():
    # Seeds 1000-1019 are held-out layouts: a change to a generator changes them all.
    # Update these only on purpose, and say so.
    expected = {"rooms": "0ebd74391b44", "corridors": "01e35fe29717",
                "caves": "0e2a3de86c62", "islands": "63e58af7582a"}
    got = {s: hashlib.sha1(generate_layout(s, 0).encode()).hexdigest()[:12] for s in STYLES}
    assert got == expected


@pytest.mark.parametrize("size", [11, 15, 27])
def test_other_sizes(size):
    for style in STYLES:
        for seed in range(3):
            maze = Maze.load(f"generated:{style}:{seed}:{size}")
            assert maze.shape == (size, size)
            _assert_connected(maze)
            _assert_spread_locations(maze)


def test_the_explorer_reaches_every_region_of_an_island_layout():
    maze = Maze.load("generated:islands:2")
    regions = maze.components(teleport=False)
    traj = explore(maze, 30_000, seed=0)
    visited = {regions[maze.block_of(x, y)] for x, y in traj.positions}
    assert visited == set(range(1, regions.max() + 1))


@pytest.mark.parametrize(
    "name",
    ["generated:mazes:1", "generated:rooms:x", "generated:rooms:-1", "generated:rooms",
     "generated:rooms:1:12", "generated:rooms:1:9", "generated:rooms:1:21:3", "generated:"],
)
def test_bad_generated_names_say_what_is_valid(name):
    with pytest.raises(ValueError, match="STYLE one of rooms, corridors, caves, islands"):
        Maze.load(name)


def test_bad_arguments_to_generate_layout():
    with pytest.raises(ValueError, match="expected one of rooms, corridors, caves, islands"):
        generate_layout("maze", 1)
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            generate_layout("rooms", seed)
    for size in (9, 12, 21.0):
        with pytest.raises(ValueError, match="odd integer >= 11"):
            generate_layout("rooms", 1, size)
    with pytest.raises(FileNotFoundError, match="not 'generated:STYLE:SEED"):
        Maze.load("rooms:1")
