"""The maze world: layouts, coordinates, sensors, the Gymnasium-style env, exploration."""

import math

import numpy as np
import pytest

from tgng.world import FREE, LAYOUTS, TELEPORTER, WALL, Maze, MazeEnv, explore
from tgng.world.env import DISTANCE_SCALE, STEP_LENGTH

TINY = """
; a 7x5 room with one teleporter pair
#######
A.....#
#.....#
#.....A
#######
"""


def test_shipped_layouts_share_size_and_block_count():
    mazes = {name: Maze.load(name) for name in LAYOUTS}
    assert {m.shape for m in mazes.values()} == {(21, 21)}
    assert len(mazes["maze"].free_blocks()) == len(mazes["teleport"].free_blocks())
    assert len(mazes["teleport"].pairs) == 3
    assert len(mazes["maze"].pairs) == 0
    # The teleporter maze is the maze with three pairs of wall blocks made teleporters.
    tele = mazes["teleport"].grid
    assert np.array_equal(np.where(tele == TELEPORTER, WALL, tele), mazes["maze"].grid)


def test_load_from_path(tmp_path):
    path = tmp_path / "tiny.txt"
    path.write_text(TINY)
    maze = Maze.load(path)
    assert maze.name == "tiny" and maze.shape == (5, 7)
    with pytest.raises(FileNotFoundError, match="no maze layout"):
        Maze.load(tmp_path / "missing.txt")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("###\n#x#\n###\n", "unknown maze character"),
        ("###\n#.#\n##\n", "differ in length"),
        ("###\n#..\n###\n", "border must be closed"),
        ("#A#\n#.#\n###\n", "appears 1 times"),
        ("#####\n#.A.#\n#...#\n#A###\n#####\n", "free orthogonal neighbours"),
    ],
)
def test_malformed_layouts_are_rejected(text, message):
    with pytest.raises(ValueError, match=message):
        Maze.from_text(text)


def test_coordinates_put_row_zero_on_top():
    maze = Maze.from_text(TINY)
    assert np.array_equal(maze.block_center(1, 1), [1.5, 3.5])
    assert maze.block_of(1.5, 3.5) == (1, 1)
    assert maze.block_of(5.99, 1.01) == (3, 5)


def test_evaluation_locations_are_free_block_centres():
    maze = Maze.load("maze")
    locs = maze.evaluation_locations()
    assert locs.shape == (9, 2)
    for x, y in locs:
        assert maze.grid[maze.block_of(x, y)] == FREE
    # top row first, left to right
    assert locs[0, 1] == locs[1, 1] == locs[2, 1] > locs[3, 1] > locs[6, 1]
    assert locs[0, 0] < locs[1, 0] < locs[2, 0]


def test_optimal_distances_use_eight_neighbours_and_teleporters():
    empty = Maze.load("empty")
    d = empty.optimal_distances((1.5, 1.5))
    assert d[empty.block_of(3.5, 3.5)] == pytest.approx(2 * math.sqrt(2))
    assert d[empty.block_of(5.5, 1.5)] == pytest.approx(4.0)
    tiny = Maze.from_text(TINY)
    # From the open side of A (1.5, 3.5) one teleport step reaches B's open side (5.5, 1.5).
    assert tiny.optimal_distances((1.5, 3.5))[tiny.block_of(5.5, 1.5)] == pytest.approx(1.0)
    maze, tele = Maze.load("maze"), Maze.load("teleport")
    a, b = maze.evaluation_locations()[[0, 8]]
    shortcut = tele.optimal_distances(a)[tele.block_of(*b)]
    assert shortcut < maze.optimal_distances(a)[maze.block_of(*b)]


def test_env_reset_with_seed_is_reproducible():
    env = MazeEnv("teleport", noise=0.1)
    obs1, info1 = env.reset(seed=3)
    obs2, info2 = env.reset(seed=3)
    assert np.array_equal(obs1, obs2)
    assert np.array_equal(info1["position"], info2["position"])


def test_env_step_moves_slides_along_walls_and_clips():
    env = MazeEnv(Maze.from_text(TINY))
    obs, _ = env.reset(options={"position": (2.5, 2.5)})
    obs, reward, terminated, truncated, info = env.step([0.25, 0.0])
    assert np.allclose(obs, [2.75, 2.5]) and reward == 0.0 and not terminated and not truncated
    env.reset(options={"position": (2.5, 3.8)})
    obs, *_ = env.step([0.3, 0.4])  # up into the top wall: keeps the x part
    assert np.allclose(obs, [2.8, 3.8])
    env.reset(options={"position": (2.5, 2.5)})
    obs, *_ = env.step([10.0, 0.0])  # clipped to max_step
    assert np.allclose(obs, [2.5 + STEP_LENGTH, 2.5])
    with pytest.raises(ValueError, match="finite"):
        env.step([np.nan, 0.0])


def test_env_teleporter_puts_robot_at_counterparts_open_side():
    env = MazeEnv(Maze.from_text(TINY))
    env.reset(options={"position": (1.3, 3.5)})
    obs, *_, info = env.step([-0.4, 0.0])  # into A at (0, 3.5)
    assert info["teleported"]
    assert np.allclose(obs, [5.5, 1.5])  # centre of the block left of B


def test_distance_sensor_reads_exact_ray_lengths():
    env = MazeEnv("empty", sensor="distance")
    reading = env.observe((1.5, 1.5))
    s = DISTANCE_SCALE
    # rays at 0, 45, ..., 315 degrees; the free room spans 1 <= x, y <= 20
    r2 = math.sqrt(2)
    expected = [18.5, 18.5 * r2, 18.5, 0.5 * r2, 0.5, 0.5 * r2, 0.5, 0.5 * r2]
    assert np.allclose(reading, np.array(expected) * s)


def test_sensor_noise_has_the_requested_deviation():
    traj = explore("empty", 20_000, sensor="xy", noise=0.3, seed=1)
    assert np.std(traj.sensors - traj.positions) == pytest.approx(0.3, rel=0.05)


def test_explore_same_seed_same_trajectory():
    a = explore("teleport", 5_000, sensor="distance", noise=0.5, seed=7)
    b = explore("teleport", 5_000, sensor="distance", noise=0.5, seed=7)
    c = explore("teleport", 5_000, sensor="distance", noise=0.5, seed=8)
    for field in ("sensors", "motors", "resets", "positions"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.positions, c.positions)


def test_explorer_never_enters_a_wall_and_steps_fixed_length():
    maze = Maze.load("teleport")
    traj = explore(maze, 50_000, seed=2)
    blocks = [maze.grid[maze.block_of(x, y)] for x, y in traj.positions]
    assert set(blocks) == {FREE}
    lengths = np.linalg.norm(traj.motors[1:], axis=1)
    assert np.allclose(lengths, STEP_LENGTH)
    assert traj.resets[0] and not traj.resets[1:].any()
    # teleports happen: some displacements are far longer than a step
    jumps = np.linalg.norm(np.diff(traj.positions, axis=0), axis=1)
    assert np.any(jumps > 2.0)
    # the turn probability p = .2: headings change on about a fifth of the steps
    # (plus redraws at walls)
    m = traj.motors[1:]
    changed = np.mean(np.any(~np.isclose(m[1:], m[:-1]), axis=1))
    assert 0.2 < changed < 0.4


def test_explore_visits_every_free_block_within_footnote_3_budget():
    maze = Maze.load("maze")
    traj = explore(maze, 30_000, seed=0)
    visited = {maze.block_of(x, y) for x, y in traj.positions}
    assert visited == {tuple(b) for b in maze.free_blocks()}


def test_layout_text_round_trip():
    maze = Maze.load("teleport")
    again = Maze.from_text(maze.to_text())
    assert np.array_equal(again.grid, maze.grid)
    assert np.array_equal(again.exits, maze.exits, equal_nan=True)


def test_changed_maze_closes_blocks_and_removes_teleporter_pairs():
    maze = Maze.load("teleport")
    block = tuple(int(v) for v in maze.free_blocks()[0])
    closed = maze.changed(close=[block])
    assert closed.grid[block] == WALL and maze.grid[block] == FREE  # the original is kept
    assert int((closed.grid != maze.grid).sum()) == 1
    gone = maze.changed(remove_pairs=[0])
    a, b = maze.pairs[0]
    assert gone.grid[a] == WALL and gone.grid[b] == WALL
    assert gone.pairs == maze.pairs[1:] and np.isnan(gone.exits[a]).all()
    with pytest.raises(ValueError, match="not a free block"):
        maze.changed(close=[(0, 0)])
    with pytest.raises(ValueError, match="no teleporter pair"):
        maze.changed(remove_pairs=[len(maze.pairs)])


def test_explore_can_start_where_an_earlier_exploration_ended():
    first = explore("maze", 50, seed=3)
    more = explore("maze", 20, seed=4, start=first.positions[-1])
    assert more.positions[0].tolist() == first.positions[-1].tolist()
    assert explore("maze", 20, seed=4, start=first.positions[-1]).sensors.tolist() == (
        more.sensors.tolist())
    with pytest.raises(ValueError, match="not a position in a free block"):
        explore("maze", 10, seed=0, start=(0.5, 0.5))  # a border wall


def test_the_papers_explorer_is_unchanged():
    # positions of seed 0 in `teleport`, written down at 88946de, before failed moves existed
    traj = explore("teleport", 20_000, seed=0)
    assert np.allclose(traj.positions[[1, 100, 5_000, 19_999]], [
        [12.997306414, 3.551829825], [17.564601134, 1.524954208], [18.5, 19.5],
        [1.640745164, 2.106274215]], rtol=0, atol=1e-8)


def test_explore_can_stream_failed_moves():
    maze = Maze.load("maze")
    traj = explore(maze, 3_000, seed=6, failed_moves=True)
    again = explore(maze, 3_000, seed=6, failed_moves=True)
    for field in ("sensors", "motors", "resets", "positions"):
        assert np.array_equal(getattr(traj, field), getattr(again, field))
    assert traj.resets[0] and not traj.resets[1:].any()
    stood = np.all(traj.positions[1:] == traj.positions[:-1], axis=1)
    assert np.array_equal(traj.failed[1:], stood) and not traj.failed[0]
    assert not explore(maze, 3_000, seed=6).failed.any()
    # a failed move is a row of its own: a step tried into a wall, the robot where it stood
    assert 0.05 < stood.mean() < 0.3
    tried = traj.positions[:-1][stood] + traj.motors[1:][stood]
    assert all(maze.grid[maze.block_of(x, y)] == WALL for x, y in tried)
    assert np.array_equal(traj.sensors[1:][stood], traj.sensors[:-1][stood])
    # every row keeps a step's motor, and the robot still never enters a wall
    assert np.allclose(np.linalg.norm(traj.motors[1:], axis=1), STEP_LENGTH)
    assert {maze.grid[maze.block_of(x, y)] for x, y in traj.positions} == {FREE}
    # after a failed move the heading is drawn again: the next row never repeats the push
    failed = np.flatnonzero(stood) + 1
    failed = failed[failed + 1 < len(traj.motors)]
    assert np.all(np.any(traj.motors[failed + 1] != traj.motors[failed], axis=1))


def test_env_step_says_when_a_wall_took_some_or_all_of_the_motor():
    env = MazeEnv(Maze.from_text(TINY), max_step=1.0)
    env.reset(options={"position": (2.5, 3.5)})  # next to the top wall
    *_, info = env.step([0.5, 0.0])  # free
    assert not info["blocked"] and not info["teleported"]
    *_, info = env.step([0.0, 0.9])  # into the top wall: no move
    assert info["blocked"] and info["position"].tolist() == [3.0, 3.5]
    *_, info = env.step([0.25, 0.9])  # slides along it
    assert info["blocked"] and info["position"].tolist() == [3.25, 3.5]
    env.reset(options={"position": (1.5, 3.5)})  # next to the teleporter at row 1, column 0
    *_, info = env.step([-0.6, 0.8])  # into the wall above, sliding into the teleporter
    assert info["blocked"] and info["teleported"]
    env.reset(options={"position": (1.5, 3.5)})
    *_, info = env.step([-0.6, 0.0])  # into the teleporter itself
    assert not info["blocked"] and info["teleported"]
