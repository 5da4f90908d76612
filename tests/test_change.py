"""A world that changes (tgng.change): what is closed, how a plan is judged to cross it, and
the failed-move rule re-routing a hand-built map."""

import numpy as np
import pytest

import tgng.change
from tgng.change import (
    BUMP_NEAR,
    apply_change,
    busiest_pair,
    busiest_passage,
    crosses,
    drive_learning,
    format_changes,
    near_blocks,
    reachable_pairs,
    run_change,
)
from tgng.cli import main
from tgng.exceptions import NoPath
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import goal_field, plan
from tgng.world import FREE, WALL, Maze

#: A square loop walked both ways, then two pushes (+1, 0) at node 0 that change nothing.
LOOP_X = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0], [0.0, 1.0],
                   [1.0, 1.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
LOOP_M = np.vstack([[0.0, 0.0], np.diff(LOOP_X[:9], axis=0), [[1.0, 0.0], [1.0, 0.0]]])
LOOP_PARAMS = {"theta": 0.4, "delta": 1.0, "max_age": None, "stall": 0.1}


def test_failed_moves_reroute_a_plan_around_the_blocked_edge():
    before = TGNG(**LOOP_PARAMS).partial_fit(LOOP_X[:9], LOOP_M[:9])
    after = TGNG(**LOOP_PARAMS).partial_fit(LOOP_X, LOOP_M)
    assert plan(before.graph(), 0, 1).nodes == [0, 1]
    assert plan(after.graph(), 0, 1).nodes == [0, 3, 2, 1]  # the long way round
    plain = TGNG(**{**LOOP_PARAMS, "stall": 0.0}).partial_fit(LOOP_X, LOOP_M)
    assert plan(plain.graph(), 0, 1).nodes == [0, 1]  # without the rule nothing changes


CORRIDORS = """\
#########
#.......#
#.#####.#
#.#...#.#
#.#...#.#
#.......#
#########
"""


def test_busiest_passage_closes_a_corridor_that_routes_can_go_around():
    maze = Maze.from_text(CORRIDORS, name="loops")
    run = busiest_passage(maze)
    changed = maze.changed(close=run)
    assert all(changed.grid[b] == WALL for b in run) and 1 <= len(run) <= 3
    # every location stays reachable, and some route got longer
    labels = changed.components()
    locs = maze.evaluation_locations()
    assert len({int(labels[maze.block_of(*p)]) for p in locs}) == 1
    before = maze.optimal_distances(tuple(locs[0]))
    after = changed.optimal_distances(tuple(locs[0]))
    assert any(after[maze.block_of(*q)] > before[maze.block_of(*q)] for q in locs[1:])


def test_busiest_pair_needs_teleporters():
    with pytest.raises(ValueError, match="no teleporter pair"):
        busiest_pair(Maze.load("empty"))
    assert 0 <= busiest_pair(Maze.load("teleport")) < len(Maze.load("teleport").pairs)


def test_apply_change_closes_the_busiest_passage_or_takes_the_busiest_pair_away():
    maze = Maze.load("teleport")
    locs = maze.evaluation_locations()
    gone, closed = apply_change(maze, "close", locs)
    assert gone == busiest_passage(maze, locs)
    assert all(maze.grid[b] == FREE and closed.grid[b] == WALL for b in gone)
    assert int(np.count_nonzero(closed.grid != maze.grid)) == len(gone)
    gone, without = apply_change(maze, "teleporter", locs)
    pair = busiest_pair(maze, locs)
    assert gone == list(maze.pairs[pair]) and len(gone) == 2
    assert all(without.grid[b] == WALL for b in gone)
    assert len(without.pairs) == len(maze.pairs) - 1


def test_reachable_pairs_are_the_ordered_pairs_a_changed_maze_still_connects():
    halves = Maze.from_text("#######\n#..#..#\n#..#..#\n#######\n", name="halves")
    locs = np.array([halves.block_center(*b) for b in [(1, 1), (1, 4), (2, 2), (2, 5)]])
    assert reachable_pairs(halves, locs) == [(0, 2), (1, 3), (2, 0), (3, 1)]
    assert reachable_pairs(halves, locs[:2]) == []


def _graph(nodes: np.ndarray, edges: list[list[int]]) -> SensorimotorGraph:
    """Prototypes ``nodes`` joined by ``edges``, each traversed once both ways, with no motor
    (:func:`crosses` reads only the path's prototypes)."""
    k = len(edges)
    return SensorimotorGraph.from_edges(nodes, edges, np.ones((k, 2)), np.zeros((k, 2, 2)))


def test_crosses_by_the_line_between_nodes_or_a_teleport():
    maze = Maze.from_text(CORRIDORS, name="loops")
    H = maze.shape[0]
    nodes = np.array([[1.5, H - 1 - 1 + 0.5], [2.5, H - 1 - 1 + 0.5], [3.5, H - 1 - 1 + 0.5],
                      [7.5, H - 1 - 5 + 0.5]])
    graph = _graph(nodes, [[0, 1], [1, 2], [2, 3]])
    assert crosses(graph, [0, 1, 2], maze, [(1, 2)])  # through it, from (1, 1) to (1, 3)
    assert crosses(graph, [0, 2], maze, [(1, 2)])  # a hop over it
    assert not crosses(graph, [0, 1], maze, [(1, 3)])
    assert not crosses(graph, [2, 3], maze, [(5, 5)])  # a long hop far from it
    # no teleporter explains the long hop from (1, 3) to (5, 7): its line is tested
    assert crosses(graph, [2, 3], maze, [(3, 5)])


#: Two teleporter pairs: A joins the blocks in front of (2, 1) and (1, 6), B those in front
#: of (3, 1) and (5, 5); A's (2, 1) is diagonal to the block in front of B's (3, 1).
TWO_PAIRS = """\
#########
#.....A##
#A#######
#B......#
#####.###
#####B###
#########
"""


def test_a_teleport_crosses_only_by_a_pair_taken_away():
    maze = Maze.from_text(TWO_PAIRS, name="two pairs")
    centre = maze.block_center
    nodes = np.array([centre(1, 1), centre(1, 5), centre(3, 2), centre(4, 5), centre(3, 6)])
    graph = _graph(nodes, [[0, 1], [2, 3], [2, 4]])
    pair_a = [(2, 1), (1, 6)]
    assert crosses(graph, [0, 1], maze, pair_a)  # by A, which is gone
    assert crosses(graph, [1, 0], maze, pair_a)  # either way
    # by B, which is still there, though it starts 1.41 blocks from A's (2, 1)
    assert not crosses(graph, [2, 3], maze, pair_a)
    assert not crosses(graph, [2, 3], maze, [(3, 4)])  # a teleport is not judged by its line
    assert crosses(graph, [2, 4], maze, [(3, 4)])  # a long hop no pair explains is
    assert not crosses(graph, [], maze, pair_a) and not crosses(graph, [0], maze, pair_a)
    # the teleport lands on a node inside a closed block, left out: the line from the node
    # before the teleport to the one after it spans the teleport and is not tested
    assert not crosses(graph, [2, 3, 4], maze, [(4, 5), (3, 4)])


def test_a_plan_that_touches_a_sliver_at_the_wall_and_turns_back_does_not_cross():
    # node 1 lies inside the closed block (1, 2), 0.1 from its face with block (1, 1): its
    # cell is readings at that face, which the robot still reaches from (1, 1)
    maze = Maze.from_text(CORRIDORS, name="loops")
    y = maze.shape[0] - 1 - 1 + 0.5
    nodes = np.array([[1.5, y], [2.1, y], [1.6, y + 0.3], [3.5, y]])
    graph = _graph(nodes, [[0, 1], [1, 2], [1, 3]])
    assert not crosses(graph, [0, 1, 2], maze, [(1, 2)])
    assert not crosses(graph, [0, 1], maze, [(1, 2)])  # a plan may end at the face, too
    assert crosses(graph, [0, 1, 3], maze, [(1, 2)])  # on through the wall to (1, 3)


def test_a_plan_through_a_wall_in_short_hops_crosses_however_far_apart_the_nodes_left():
    # hops of 0.9, 0.6 and 0.9 blocks straight through the closed block (1, 2): without the
    # two nodes inside it, the nodes left are 2.4 blocks apart, which is no teleport
    maze = Maze.from_text(CORRIDORS, name="loops")
    y = maze.shape[0] - 1 - 1 + 0.5
    nodes = np.array([[1.3, y], [2.2, y], [2.8, y], [3.7, y]])
    graph = _graph(nodes, [[0, 1], [1, 2], [2, 3]])
    assert crosses(graph, [0, 1, 2, 3], maze, [(1, 2)])
    assert not crosses(graph, [0, 1, 2, 3], maze, [(1, 4)])


def test_run_change_scores_only_reachable_pairs_and_is_reproducible():
    kwargs = {"seed": 0, "change": "close", "steps": 3000, "further": (0, 500)}
    rows = run_change(CORRIDOR_MAZE, **kwargs)
    assert [r["further"] for r in rows] == ["before", "driven", 0, 500]
    assert all(0 <= r["success"] <= r["pairs"] for r in rows)
    assert rows[0]["pairs"] == 72
    assert rows == run_change(CORRIDOR_MAZE, **kwargs)
    driven = rows[1]
    assert 0 <= driven["still_unbumped"] <= driven["still_crossing"] <= driven["pairs"]


def test_run_change_with_noise_is_reproducible_and_noisy_everywhere(monkeypatch):
    kwargs = {"seed": 0, "change": "close", "steps": 3000, "further": (0, 500)}
    seen: dict[str, set[float]] = {"explore": set(), "drive": set(), "score": set()}

    def spy(name, fn):
        def wrapped(*args, **kw):
            seen[name].add(kw.get("noise", 0.0))
            return fn(*args, **kw)
        return wrapped

    for name, attr in (("explore", "explore"), ("drive", "drive_learning"),
                       ("score", "score_map")):
        monkeypatch.setattr(tgng.change, attr, spy(name, getattr(tgng.change, attr)))
    noisy = run_change(CORRIDOR_MAZE, **kwargs, noise=0.2)
    assert seen == {"explore": {0.2}, "drive": {0.2}, "score": {0.2}}
    assert noisy == run_change(CORRIDOR_MAZE, **kwargs, noise=0.2)


CORRIDOR_MAZE = Maze.from_text(CORRIDORS, name="loops")


def test_more_drives_leave_the_first_drive_and_the_further_rows_as_they_were():
    kwargs = {"seed": 0, "change": "close", "steps": 3000, "further": (0, 500)}
    once, thrice = run_change(CORRIDOR_MAZE, **kwargs), run_change(CORRIDOR_MAZE, **kwargs,
                                                                   drives=3)
    assert once[1]["still_by_drive"] == [once[1]["still_crossing"]]
    assert len(thrice[1].pop("still_by_drive")) == 3
    once[1].pop("still_by_drive")
    assert thrice == once
    with pytest.raises(ValueError, match="drives"):
        run_change(CORRIDOR_MAZE, **kwargs, drives=0)


def test_a_pair_whose_plan_still_crosses_is_driven_again_up_to_drives_times(monkeypatch):
    # faked: drives that leave the map as it is, the second of which bumps into the closed
    # passage; the plan of pair (s, g) crosses until its drive number (s + g) % 3 + 1 (never
    # after the first drive, after the first only, after the first two)
    centre = CORRIDOR_MAZE.block_center(*busiest_passage(CORRIDOR_MAZE)[0])
    last: list[tuple[int, int, int]] = []  # (s, g, k) of the drive just made
    pairs: list[tuple[int, int]] = []
    modes = set()

    def drive(model, maze, start, goal, **kw):
        modes.add(kw["mode"])
        _, k2, s, g = kw["seed"]  # drive k of pair (s, g) has the seed [seed, 2 + k, s, g]
        pairs.extend([(s, g)] if k2 == 2 else [])
        last.append((s, g, k2 - 2))
        bumps = np.array([centre]) if k2 == 3 else np.empty((0, 2))
        return {"success": k2 > 2, "steps": 1, "blocked": len(bumps), "bumps": bumps}

    def crosses(*args):
        if not last:
            return True  # the plan before the pair's first drive
        s, g, k = last.pop()
        return k < (s + g) % 3

    monkeypatch.setattr(tgng.change, "drive_learning", drive)
    monkeypatch.setattr(tgng.change, "crosses", crosses)
    rows = run_change(CORRIDOR_MAZE, seed=0, change="close", steps=3000, further=(0,),
                      drives=3)
    assert modes == {"plan"} and rows[1]["drive_mode"] == "plan"  # the default
    driven = rows[1]
    n = [(s + g) % 3 for s, g in pairs]
    assert driven["pairs"] == len(pairs) > 3 and {0, 1, 2} <= set(n)
    expected = [sum(k < m for m in n) for k in range(3)]
    assert driven["still_by_drive"] == expected and expected[2] == 0 < expected[1]
    assert driven["still_crossing"] == expected[0]
    # bumps and successes are the first drive's (which neither bumped nor arrived)
    assert driven["still_unbumped"] == expected[0] and driven["success"] == 0
    assert f"{expected[1]}, {expected[2]}" in format_changes(rows).splitlines()[1]
    modes.clear()
    weighted = run_change(CORRIDOR_MAZE, seed=0, change="close", steps=3000, further=(0,),
                          drive_mode="weighted")
    assert modes == {"weighted"} and all(r["drive_mode"] == "weighted" for r in weighted)
    with pytest.raises(ValueError, match="drive_mode"):
        run_change(CORRIDOR_MAZE, seed=0, change="close", steps=3000, drive_mode="random")


@pytest.mark.parametrize(("flag", "streamed", "noise", "drives"), [
    ([], True, 0.0, 1), (["--no-failed-moves"], False, 0.0, 1),
    (["--noise", "0.2"], True, 0.2, 1), (["--drives", "3"], True, 0.0, 3),
    (["--drive-mode", "weighted"], True, 0.0, 1)])
def test_experiment_change_passes_failed_moves_noise_and_drives(flag, streamed, noise, drives,
                                                               monkeypatch, tmp_path):
    seen = {}

    def fake(layouts, **kwargs):
        seen.update(kwargs)
        return []

    monkeypatch.setattr(tgng.change, "run_changes", fake)
    assert main(["experiment", "change", "--mazes", "maze", "--out", str(tmp_path), *flag]) == 0
    assert seen["failed_moves"] is streamed
    assert seen["noise"] == noise
    assert seen["drives"] == drives
    assert seen["drive_mode"] == ("weighted" if "--drive-mode" in flag else "plan")


def test_a_drive_from_a_node_with_no_way_on_explores_instead_of_giving_up():
    # a walk along the top corridor, rightwards only: no node has a traversed way back left,
    # so the goal (the walk's first node) has no activation at the walk's last node
    y = CORRIDOR_MAZE.block_center(1, 1)[1]
    xs = np.arange(1.5, 7.51, 0.25)
    walk = np.c_[xs, np.full_like(xs, y)]
    model = TGNG(theta=0.4).fit(walk, np.vstack([[0.0, 0.0], np.diff(walk, axis=0)]))
    graph = model.graph()
    goal, start = graph.nearest(walk[0]), graph.nearest(walk[-1])
    with pytest.raises(NoPath):
        plan(graph, start, goal)

    def drive(seed: int) -> dict:
        copy = TGNG.from_state(model.get_state())
        return drive_learning(copy, CORRIDOR_MAZE, walk[-1], goal, max_steps=500, seed=seed)

    run = drive(1)
    assert run["success"] and 0 < run["steps"] < 500  # random steps taught it a way back
    # the random steps met walls; each failed move left the robot in a free block
    assert run["blocked"] > 0 and run["bumps"].shape == (run["blocked"], 2)
    assert all(CORRIDOR_MAZE.grid[CORRIDOR_MAZE.block_of(*pos)] == FREE for pos in run["bumps"])
    again = drive(1)
    assert again["steps"] == run["steps"] and np.array_equal(again["bumps"], run["bumps"])


def test_a_drive_bumped_into_what_is_gone_if_a_failed_move_was_near_a_gone_block():
    centres = np.array([[1.5, 1.5], [9.5, 1.5]])
    assert near_blocks(np.empty((0, 2)), centres).tolist() == []  # no failed move at all
    # .5 from the first; far from both
    assert near_blocks(np.array([[5.0, 5.0], [2.0, 1.5]]), centres).tolist() == [False, True]
    assert near_blocks(np.array([[9.5, 1.5 + BUMP_NEAR]]), centres).tolist() == [True]  # limit
    assert not near_blocks(np.array([[5.0, 1.5], [9.5, 3.0]]), centres).any()  # too far


def _record_motors(model: TGNG) -> list[np.ndarray]:
    """The motors ``model.partial_fit`` is given from now on (its last row's, per call)."""
    streamed: list[np.ndarray] = []
    learn = model.partial_fit

    def spy(X, M, *args, **kw):
        streamed.append(np.array(M[-1]))
        return learn(X, M, *args, **kw)

    model.partial_fit = spy
    return streamed


#: An open room; the row of blocks at y in [2, 3] closes after learning (``ROOM.changed``).
ROOM = Maze.from_text("#######\n#.....#\n#.....#\n#.....#\n#.....#\n#######\n", name="room")


def test_a_drive_that_bumps_follows_one_edge_so_that_its_pushes_contradict_it():
    # from u two edges lead up to the goal, up-left and up-right (each traversed once); their
    # weighted blend points straight up, within 45 degrees of neither
    u, a, b, g = [3.5, 1.5], [1.5, 2.5], [5.5, 2.5], [3.5, 3.5]
    x = np.array([u, a, g, u, b, g])
    m = np.array([[0, 0], [-2, 1], [2, 1], [0, 0], [2, 1], [-2, 1]], dtype=float)
    resets = np.array([True, False, False, True, False, False])
    model = TGNG(theta=1.0, delta=1.0, max_age=None).fit(x, m, resets)
    start, left, right, goal = (model.graph().nearest(np.array(p)) for p in (u, a, b, g))
    assert plan(model.graph(), start, goal).nodes in ([start, left, goal], [start, right, goal])
    row = [ROOM.block_of(col + 0.5, 2.5) for col in range(1, 6)]
    closed = ROOM.changed(close=row)  # the goal is cut off: every push up fails
    run = drive_learning(model, closed, np.array(u), goal, max_steps=20, mode="weighted", seed=0)
    assert not run["success"] and run["blocked"] > 0
    # the robot pushed each edge's own motor into the new wall, so both were forgotten; the
    # blend, pushed for ever, would have contradicted neither
    ends = [tuple(e) for e in model.edges_]
    for v in (left, right):
        e = ends.index((start, v)) if (start, v) in ends else ends.index((v, start))
        assert model.experience_[e, 0 if model.edges_[e, 0] == start else 1] == 0.0
    with pytest.raises(NoPath):
        plan(model.graph(), start, goal)


def test_a_drive_in_plan_mode_tries_the_plan_and_forgets_its_edge():
    # a room walked from u up-left to the goal (twice) and up-right to it (once): the plan
    # takes the up-left edge, the better traversed one
    u, a, b, g = [3.5, 1.5], [1.5, 2.5], [5.5, 2.5], [3.5, 3.5]
    x = np.array([u, a, g, u, a, g, u, b, g])
    m = np.array([[0, 0], [-2, 1], [2, 1]] * 2 + [[0, 0], [2, 1], [-2, 1]], dtype=float)
    resets = np.array([True, False, False] * 3)
    model = TGNG(theta=1.0, delta=1.0, max_age=None).fit(x, m, resets)
    start, left, goal = (model.graph().nearest(np.array(p)) for p in (u, a, g))
    first = plan(model.graph(), start, goal)
    assert first.nodes == [start, left, goal]
    streamed = _record_motors(model)
    closed = ROOM.changed(close=[ROOM.block_of(col + 0.5, 2.5) for col in range(1, 6)])
    drive_learning(model, closed, np.array(u), goal, max_steps=20, mode="plan", seed=0)
    # after the start's reading (no motor), the first motor is the plan's first edge's
    assert np.array_equal(streamed[1], first.motors[0])
    ends = [tuple(e) for e in model.edges_]
    e = ends.index((start, left)) if (start, left) in ends else ends.index((left, start))
    assert model.experience_[e, 0 if model.edges_[e, 0] == start else 1] == 0.0
    with pytest.raises(NoPath):  # then the up-right edge's turn: the goal is cut off
        plan(model.graph(), start, goal)
    with pytest.raises(ValueError, match="mode must be one of"):
        drive_learning(model, closed, np.array(u), goal, max_steps=1, mode="random")


def test_the_plan_mode_takes_the_plans_edge_where_best_takes_the_most_active_neighbour():
    # from u the goal is one hop beyond b (up-right, traversed once) and two beyond a (left,
    # traversed five times): b is the more active neighbour, but the edge to it has a fifth
    # of u's traffic, and its low confidence makes the plan go by a
    u, a, a2, b, g = [3.5, 1.5], [1.5, 1.5], [1.5, 3.5], [5.5, 2.5], [3.5, 3.5]
    walks = [[u, a, a2, g]] * 5 + [[u, b, g]]
    x = np.array([p for w in walks for p in w])
    m = np.vstack([np.vstack([[0.0, 0.0], np.diff(np.array(w), axis=0)]) for w in walks])
    resets = np.array([i == 0 for w in walks for i in range(len(w))])
    model = TGNG(theta=1.0, delta=1.0, max_age=None).fit(x, m, resets)
    graph = model.graph()
    start, left, right, goal = (graph.nearest(np.array(p)) for p in (u, a, b, g))
    assert plan(graph, start, goal).nodes[:2] == [start, left]
    assert goal_field(graph, goal).activation[right] > goal_field(graph, goal).activation[left]

    def first_motor(mode):
        copy = TGNG.from_state(model.get_state())
        streamed = _record_motors(copy)
        drive_learning(copy, ROOM, np.array(u), goal, max_steps=1, mode=mode, seed=0)
        return streamed[1]

    assert np.array_equal(first_motor("plan"), [-2.0, 0.0])  # u -> a
    assert np.array_equal(first_motor("best"), [2.0, 1.0])  # u -> b
