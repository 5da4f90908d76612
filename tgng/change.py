"""A world that changes: close a passage or take a teleporter pair away after learning.

The paper's maps only grow. Here a map learned in one maze keeps learning in the same maze
after it changed, and is scored on the start-goal pairs that are still reachable:

* :func:`busiest_passage` and :func:`busiest_pair` choose what to change: the corridor
  cross-section (or teleporter pair) whose loss makes the most routes between the nine
  evaluation locations longer, among those that leave every location reachable, so that
  the map must re-route rather than give up, and :func:`apply_change` makes that change;
* :func:`run_change` learns ``steps`` readings, changes the maze, streams further random
  exploration from where the robot stood, and scores the map (on the original nine
  locations) after each number of further steps;
* :func:`drive_learning` drives to a goal in closed loop *while learning* (by default
  following the plan), so that the map sees the robot's own failed moves (the learner's
  ``stall`` rule), re-plans, and :func:`run_change` records whether any plan still crosses
  what is gone.

The exploring robot streams its failed moves (a step tried into a wall is a row of its
own, :func:`tgng.world.explore` with ``failed_moves``), as a robot that does not know a
passage has closed finds out by bumping into it. Two mechanisms forget: GNG's edge ageing
(``max_age``: an edge whose ends keep winning without it being traversed is removed) and
the learner's failed-move rule (``stall``: a motor that did not change the input halves
the experience of the out-edges it contradicts, and ages the edges of the winner's
neighbours; a failure only the robot reports, whose reading moved, only halves).
``tgng experiment change`` runs it (docs/robustness.md, section 7).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tgng.controller import MODES, check_mode, control_motor
from tgng.evaluation import score_map, step_limit
from tgng.exceptions import NoPath
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import GoalField, goal_field, plan
from tgng.state import TGNGState
from tgng.world.env import STEP_LENGTH, MazeEnv, Trajectory, _as_maze, explore
from tgng.world.maze import FREE, Maze

__all__ = ["CHANGES", "DRIVE_MODES", "FURTHER", "apply_change", "busiest_passage", "busiest_pair",
           "crosses", "drive_learning", "explore_on", "format_changes", "near_blocks",
           "reachable_pairs", "run_change", "run_changes"]

#: What can change: a passage closes, or a teleporter pair is taken away.
CHANGES = ("close", "teleporter")
#: Further exploration steps after the change at which the map is scored.
FURTHER = (0, 1_000, 2_000, 5_000, 10_000, 20_000)
#: How a drive chooses its motor (:func:`tgng.controller.control_motor`'s modes), the plan's
#: edge first, the drive's default.
DRIVE_MODES = ("plan", *(mode for mode in MODES if mode != "plan"))


def _route_counts(maze: Maze, locations: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per block, how many of the ordered location pairs have a shortest route through it."""
    dist = [maze.optimal_distances(tuple(loc)) for loc in locations]
    counts = np.zeros(maze.shape, dtype=np.int64)
    for s, ds in enumerate(dist):
        for g, dg in enumerate(dist):
            total = ds[maze.block_of(*locations[g])]
            if s == g or not math.isfinite(total):
                continue
            # a block is on a shortest route iff d(s, b) + d(b, g) = d(s, g)
            # (moves are symmetric, so d(b, g) = d(g, b))
            counts += np.isclose(ds + dg, total, rtol=0, atol=1e-9)
    return counts, dist


def _all_reachable(maze: Maze, locations: np.ndarray) -> bool:
    labels = maze.components()
    ids = {int(labels[maze.block_of(*loc)]) for loc in locations}
    return len(ids) == 1 and 0 not in ids


def _cross_section(maze: Maze, block: tuple[int, int], axis: int,
                   widest: int) -> list[tuple[int, int]] | None:
    """The run of free blocks through ``block`` along ``axis`` (0: a column, 1: a row), or
    None if it is wider than ``widest`` blocks."""
    run = [block]
    for sign in (-1, 1):
        r, c = block
        while True:
            r, c = (r + sign, c) if axis == 0 else (r, c + sign)
            if maze.grid[r, c] != FREE:
                break
            run.append((r, c))
            if len(run) > widest:
                return None
    return sorted(run)


def busiest_passage(maze: Maze, locations: np.ndarray | None = None, *, widest: int = 3,
                    candidates: int = 40) -> list[tuple[int, int]]:
    """The passage to close: the cross-section of a corridor (a run of at most ``widest``
    free blocks across it, along a row or a column) whose closing lengthens the most
    routes between the locations, preferring cross-sections that leave every location
    reachable (the map must then find another way); in a maze without loops every closing
    cuts some pairs off, and the one that cuts or lengthens the most routes is taken.
    Tried through the ``candidates`` blocks the most shortest routes cross; never a
    location's own block or a teleporter's open side. Ties go to the first found.

    Raises
    ------
    ValueError
        If no route crosses such a cross-section.
    """
    locations = maze.evaluation_locations() if locations is None else np.asarray(locations)
    counts, dist = _route_counts(maze, locations)
    own = {maze.block_of(*loc) for loc in locations}
    sides = {_front(maze, t) for pair in maze.pairs for t in pair}
    for block in own:
        counts[block] = 0
    order = [(int(b[0]), int(b[1])) for b in np.argwhere(counts > 0)]
    order.sort(key=lambda b: -int(counts[b]))
    goals = [maze.block_of(*loc) for loc in locations]
    best: tuple[tuple[bool, int], list[tuple[int, int]]] | None = None
    seen: set[tuple[tuple[int, int], ...]] = set()
    for block in order[:candidates]:
        for axis in (0, 1):
            run = _cross_section(maze, block, axis, widest)
            if run is None or tuple(run) in seen or (own | sides) & set(run):
                continue
            seen.add(tuple(run))
            changed = maze.changed(close=run)
            after = [changed.optimal_distances(tuple(loc)) for loc in locations]
            longer = sum(after[s][goals[g]] > dist[s][goals[g]] + 1e-9
                         for s in range(len(goals)) for g in range(len(goals)) if s != g)
            key = (_all_reachable(changed, locations), longer)
            if longer and (best is None or key > best[0]):
                best = (key, run)
    if best is None:
        raise ValueError(f"{maze.name}: no route between the locations crosses a corridor "
                         f"at most {widest} blocks wide")
    return best[1]


def _front(maze: Maze, teleporter: tuple[int, int]) -> tuple[int, int]:
    """The open side of a teleporter block (its one free orthogonal neighbour)."""
    r, c = teleporter
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if 0 <= r + dr < maze.shape[0] and 0 <= c + dc < maze.shape[1] \
                and maze.grid[r + dr, c + dc] == FREE:
            return (r + dr, c + dc)
    raise ValueError(f"teleporter {teleporter} has no open side")


def busiest_pair(maze: Maze, locations: np.ndarray | None = None) -> int:
    """The index (into ``maze.pairs``) of the teleporter pair whose open-side blocks the
    most shortest routes use, preferring pairs whose removal leaves every location
    reachable.

    Raises
    ------
    ValueError
        If the maze has no teleporter.
    """
    if not maze.pairs:
        raise ValueError(f"{maze.name} has no teleporter pair")
    locations = maze.evaluation_locations() if locations is None else np.asarray(locations)
    counts, _ = _route_counts(maze, locations)

    def used(i: int) -> int:
        return int(max(counts[_front(maze, t)] for t in maze.pairs[i]))

    order = sorted(range(len(maze.pairs)), key=lambda i: -used(i))
    for i in order:
        if _all_reachable(maze.changed(remove_pairs=[i]), locations):
            return i
    return order[0]


#: A failed move bumped into what is gone if the robot stood within this many blocks of the
#: centre of a gone block (the robot at a block's face is .5 from its centre, .71 at a corner).
#: A slide along a side wall next to a closed block counts too, up to .87 blocks along it:
#: the count errs towards drives that bumped, which is the stricter side for the target.
BUMP_NEAR = 1.0
#: Spacing, in blocks, of the points at which :func:`crosses` tests a hop.
CROSS_STEP = 0.05
#: A hop longer than this (blocks) may be a teleport ...
TELEPORT_HOP = 2.0
#: ... by a pair whose two teleporters lie within this many blocks of its two ends.
TELEPORT_NEAR = 1.5


def apply_change(maze: Maze, change: str, locations: np.ndarray
                 ) -> tuple[list[tuple[int, int]], Maze]:
    """The blocks a change takes away, and the maze without them.

    Parameters
    ----------
    maze : Maze
        The maze before the change.
    change : {"close", "teleporter"}
        ``"close"``: the passage :func:`busiest_passage` chooses closes; ``"teleporter"``:
        the pair :func:`busiest_pair` chooses is taken away (both its blocks).
    locations : ndarray, shape (9, 2)
        The evaluation locations the choice is made for.

    Returns
    -------
    gone : list of (int, int)
        The blocks closed or taken away.
    changed : Maze
        ``maze`` with them gone.
    """
    if change == "close":
        gone = busiest_passage(maze, locations)
        return gone, maze.changed(close=gone)
    pair = busiest_pair(maze, locations)
    return list(maze.pairs[pair]), maze.changed(remove_pairs=[pair])


def explore_on(changed: Maze, before: Trajectory, steps: int, *, seed: int,
               step_length: float = STEP_LENGTH, failed_moves: bool = True,
               noise: float = 0.0) -> Trajectory:
    """The robot's exploration after the change, on from where it stood.

    Parameters
    ----------
    changed : Maze
        The maze after the change.
    before : Trajectory
        The exploration before it: the robot goes on from its last position, or from the
        centre of a random free block if that block is now closed.
    steps : int
        Readings of the new exploration (as ``explore``'s ``n_steps``).
    seed : int
        The seed ``before`` was explored with; this exploration draws from
        ``np.random.default_rng([seed, 1])``.
    step_length : float, default STEP_LENGTH
        The robot's step, blocks.
    failed_moves : bool, default True
        Stream the robot's failed moves too (``explore``'s, whose default is False).
    noise : float, default 0
        Sensor noise σ, as ``explore``'s.

    Returns
    -------
    Trajectory
        ``steps`` readings in ``changed``, x,y sensors; its first row is a reset (no edge
        links it to the last reading of ``before``).

    Raises
    ------
    ValueError
        As :func:`tgng.world.env.explore`, on a bad ``steps`` or ``step_length``.
    """
    last = before.positions[-1]
    start = last if changed.grid[changed.block_of(*last)] == FREE else None
    return explore(changed, steps, step_length=step_length, seed=np.random.default_rng([seed, 1]),
                   start=start, failed_moves=failed_moves, noise=noise)


def reachable_pairs(changed: Maze, locations: np.ndarray) -> list[tuple[int, int]]:
    """The (start, goal) pairs of indices into ``locations``, start before goal in row-major
    order and never equal, whose blocks ``changed`` still connects (teleporters counted)."""
    part = changed.components()
    label = [part[changed.block_of(*loc)] for loc in locations]
    return [(s, g) for s in range(len(locations)) for g in range(len(locations))
            if s != g and label[s] == label[g]]


def near_blocks(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Whether each of ``points`` (shape (k, 2)) is within :data:`BUMP_NEAR` blocks of one of
    the ``centres`` (shape (c, 2)) of blocks gone; bool, shape (k,)."""
    gaps = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)  # (k, c)
    near: np.ndarray = np.any(gaps <= BUMP_NEAR, axis=1)
    return near


def crosses(graph: SensorimotorGraph, path: Sequence[int], maze: Maze,
            blocks: Sequence[tuple[int, int]]) -> bool:
    """Whether a planned path (x,y prototypes) goes through any of ``blocks``.

    ``maze`` is the maze before the change, whose pairs still include any pair taken away.
    A hop longer than ``TELEPORT_HOP`` blocks whose ends lie within ``TELEPORT_NEAR`` blocks
    of the two teleporters of one of ``maze``'s pairs is a teleport by that pair (entering
    one teleporter puts the robot at the centre of the block in front of the other): it
    crosses if both of the pair's blocks are among ``blocks`` (a pair taken away), and is
    not judged otherwise. For the other hops, the path's nodes inside the blocks are left
    out (a node whose cell a new wall cut down to a sliver stands for readings at the
    wall's face, which the robot still reaches), and the path crosses if the straight line
    between two consecutive nodes left, tested every ``CROSS_STEP`` blocks, passes through
    one of the blocks; a line that spans a teleport is not tested (the robot does not
    travel it).
    """
    targets = {tuple(b) for b in blocks}
    pts = graph.nodes[np.asarray(path, dtype=np.int64)]
    hops = np.hypot(*(pts[1:] - pts[:-1]).T)
    teleport = np.zeros(len(hops), dtype=bool)
    for pair in maze.pairs:
        ends = np.array([maze.block_center(*b) for b in pair])
        near = [np.hypot(*(pts - c).T) <= TELEPORT_NEAR for c in ends]
        # a hop from beside one teleporter of the pair to beside the other, either way
        by_pair = (hops > TELEPORT_HOP) & ((near[0][:-1] & near[1][1:])
                                           | (near[1][:-1] & near[0][1:]))
        if by_pair.any() and all(tuple(b) in targets for b in pair):
            return True
        teleport |= by_pair
    kept = [i for i, p in enumerate(pts) if maze.block_of(*p) not in targets]
    for i, j in zip(kept[:-1], kept[1:], strict=True):
        if teleport[i:j].any():
            continue  # spans a teleport by a pair still there
        a, b = pts[i], pts[j]
        n = max(2, math.ceil(float(np.hypot(*(b - a))) / CROSS_STEP) + 1)
        if any(maze.block_of(*(a + f * (b - a))) in targets for f in np.linspace(0.0, 1.0, n)):
            return True
    return False


def drive_learning(model: TGNG, maze: Maze, start: np.ndarray, goal: int, *,
                   max_steps: int, step_length: float = STEP_LENGTH,
                   mode: str = "plan", noise: float = 0.0,
                   seed: int | Sequence[int] | np.random.Generator | None = None
                   ) -> dict[str, Any]:
    """Drive from position ``start`` to node ``goal`` in closed loop, learning every step.

    Each reading and the motor that led to it are streamed into ``model``, its failed moves
    marked as a robot with a bumper would (``failed``: the wall took some or all of the
    motor, a slide along it included). The goal field is recomputed whenever the map gains
    a node or a traversable direction, or loses one: the closed loop of a robot that keeps
    its map up to date while it acts. A change of experience alone does not recompute it (a
    traversal's +1, a failed push's halving that leaves the direction traversable, which
    move the edges' confidence), so at one node the robot keeps to its plan's edge until
    the map forgets it; re-planning after every failed move too was tried, and left more
    plans crossing (docs/robustness.md, section 7, *Driving the plan*). Where the map knows no way
    on from the robot's node, the robot takes a step of random heading.

    With ``mode="plan"`` the robot follows the plan: at each step it takes the motor of the
    plan's next edge from its node (:attr:`tgng.planner.GoalField.next_edge`, the edge
    :func:`tgng.planner.plan` takes there), so that what it tries, and fails at, is the plan
    itself. With the controller's modes, after a failed move the next step follows the best
    edge alone (``"best"`` for that step): next to a new wall the weighted average of the
    edges toward the goal can point into the wall within 45 degrees of none of them, so its
    failure contradicts no edge and the same push would come back for ever; the best edge's
    motor, failing, contradicts that edge.

    Parameters
    ----------
    model : TGNG
        The map, learning as the robot drives (changed in place).
    maze : Maze
        The world the robot drives in (x,y sensors).
    start : ndarray, shape (2,)
        The robot's start position.
    goal : int
        The goal node.
    max_steps : int
        Steps before the drive gives up.
    step_length : float
        The longest step, blocks.
    mode : {"plan", "weighted", "best"}
        How the robot chooses its motor: :func:`tgng.controller.control_motor`'s mode
        (``"plan"``: the motor of :attr:`~tgng.planner.GoalField.next_edge` at its node),
        with ``"best"`` for the step after a failed move in the ``"weighted"`` mode.
    noise : float
        Standard deviation of the x,y sensor noise, blocks.
    seed : int, sequence of int, Generator or None
        Seeds the random steps and the noise (None: not reproducible). The noise draws from
        a child of this generator (``spawn``), so the random steps are the same with and
        without noise; a Generator passed in is advanced.

    Returns
    -------
    dict
        ``success``, ``steps``, ``blocked`` (the number of failed moves) and ``bumps`` (the
        robot's position after each, shape (blocked, 2)).

    Raises
    ------
    ValueError
        If ``mode`` is not one of ``DRIVE_MODES``.
    """
    check_mode(mode)
    rng = np.random.default_rng(seed)
    env = MazeEnv(maze, max_step=step_length, noise=noise)
    noise_seed = int(rng.spawn(1)[0].integers(2**63))  # a child: the steps stay the same
    obs, _ = env.reset(seed=noise_seed, options={"position": tuple(start)})
    m = model.motors_.shape[2]
    model.partial_fit(obs[None], np.zeros((1, m)), np.ones(1, dtype=bool))
    signature: tuple[int, int] | None = None
    bumps: list[np.ndarray] = []
    graph = field = None
    failed = False
    for step in range(max_steps + 1):
        now = (model.n_nodes_, int(np.count_nonzero(model.experience_ > 0)))
        if now != signature:
            signature, graph = now, model.graph()
            field = goal_field(graph, goal)
        assert graph is not None and field is not None
        node = graph.nearest(obs)
        if node == goal:
            return _driven(True, step, bumps)
        if step == max_steps:
            break
        motor = _drive_motor(graph, field, node, mode, failed, rng, step_length)
        obs, _, _, _, info = env.step(motor)
        failed = bool(info["blocked"])
        if failed:
            bumps.append(np.array(info["position"], dtype=np.float64))
        model.partial_fit(obs[None], motor[None], failed=[failed])
    return _driven(False, step, bumps)


def _drive_motor(graph: SensorimotorGraph, field: GoalField, node: int, mode: str,
                 failed: bool, rng: np.random.Generator, step_length: float) -> np.ndarray:
    """drive_learning's motor at ``node``, ``failed`` saying whether the last move failed."""
    if field.activation[node] > 0:
        # with the controller's modes, after a failed move one edge's motor: its failure
        # contradicts that edge (a node with activation has a plan's edge, GoalField)
        return control_motor(graph, field, node, "best" if failed and mode != "plan" else mode)
    # The map knows no way on from here, say from a node just grown at the robot's reading
    # (its edges have no traversal yet): a step of random heading, as the exploring robot
    # makes, until the robot is at a node with a way to the goal.
    heading = rng.uniform(0.0, 2.0 * math.pi)
    motor: np.ndarray = step_length * np.array([math.cos(heading), math.sin(heading)])
    return motor


def _driven(success: bool, steps: int, bumps: list[np.ndarray]) -> dict[str, Any]:
    """drive_learning's result."""
    return {"success": success, "steps": steps, "blocked": len(bumps),
            "bumps": np.array(bumps, dtype=np.float64).reshape(-1, 2)}


def run_change(layout: str | Maze, *, seed: int = 0, change: str = "close",
               steps: int = 100_000, further: Sequence[int] = FURTHER,
               learner: dict[str, Any] | None = None, step_length: float = STEP_LENGTH,
               drive: bool = True, failed_moves: bool = True,
               noise: float = 0.0, drives: int = 1,
               drive_mode: str = "plan") -> list[dict[str, Any]]:
    """Learn ``steps`` readings, change the maze, keep exploring; score after each of
    ``further`` further steps (x,y sensors, with Gaussian ``noise`` of that standard
    deviation, in blocks, while exploring, driving and scoring, as ``tgng evaluate``).

    With ``failed_moves`` (the default) the exploring robot streams its failed moves,
    before the change and after it (:func:`tgng.world.explore`), and marks them as failed
    (``TGNG.partial_fit``'s ``failed``), as a robot with a bumper: one that does not know the
    wall is there finds it by bumping into it. Without, it explores as the paper's robot,
    which never tries a step into a wall.

    Scores are on the original maze's nine locations, counting only the pairs still
    reachable in the changed maze. With ``drive``, each pair whose plan (on the map learned
    before the change) crossed what is gone is then driven with :func:`drive_learning` on a
    copy of the map at 0 further steps (``drive_mode``, by default following the plan, so
    that the failed attempts are the plan's own), and the row ``further = "driven"``
    records how many reached their goal, how many of their plans from the start still
    cross afterwards (``still_crossing``), and how many of those after a drive that never
    bumped into what is gone (``still_unbumped``: its closed loop went another way). With
    ``drives`` > 1 a pair whose plan still crosses is driven again from its start, on the
    map the drives before it left, up to ``drives`` times: ``still_by_drive[k]`` counts the
    plans still crossing after drive k + 1 (``still_by_drive[0]`` is ``still_crossing``).

    Parameters
    ----------
    layout : str or Maze
        The maze learned before the change (a layout name, file or Maze).
    seed : int, default 0
        Seeds the exploration before and after the change, the scoring and the drives.
    change : {"close", "teleporter"}, default "close"
        The passage :func:`busiest_passage` chooses closes, or the pair
        :func:`busiest_pair` chooses is taken away.
    steps : int, default 100_000
        Exploration steps learned before the change.
    further : sequence of int, default FURTHER
        Steps of exploration after the change (streamed to the map, its failed moves too with
        ``failed_moves``) at which the map is scored on the changed maze.
    learner : dict or None, default None
        Keyword parameters of :class:`tgng.learner.TGNG` (None: its defaults).
    step_length : float, default STEP_LENGTH
        The explorer's step, blocks; the goal-directed runs' step limit scales with it
        (:func:`tgng.evaluation.step_limit`).
    drive : bool, default True
        Whether to add the driven row: the map, right after the change, drives the robot
        between the reachable pairs whose plan crosses what is gone (``drive_learning``),
        learning from what it senses, its failed moves always included.
    failed_moves : bool, default True
        Whether the explorations, before the change and after it, stream the robot's failed
        moves too (as :func:`tgng.world.env.explore`'s ``failed_moves``).
    noise : float, default 0
        Sensor noise σ of the explorations, the scoring and the drives (as ``explore``'s).
    drives : int, default 1
        Drives per pair at most: a pair whose plan still crosses after a drive is driven again.
    drive_mode : {"plan", "weighted", "best"}, default "plan"
        :func:`drive_learning`'s ``mode``.

    Returns
    -------
    list of dict
        One row per entry of ``further`` (and the driven row): ``layout``, ``change``,
        ``gone`` (the blocks closed or taken away), ``seed``, ``steps``, ``drive_mode``,
        ``further``, ``success``, ``pairs``, ``nodes``, ``edges``, and in the driven row
        ``still_crossing``, ``still_unbumped`` and ``still_by_drive``. The pairs to drive,
        and the plans after, start from the noiseless reading at each location, as
        ``score_map``'s goals do.

    Raises
    ------
    ValueError
        If ``change`` or ``drive_mode`` is not one of the values above, or ``drives`` < 1.
    """
    if change not in CHANGES:
        raise ValueError(f"change must be one of {CHANGES}, got {change!r}")
    if drives < 1:
        raise ValueError(f"drives must be >= 1, got {drives!r}")
    check_mode(drive_mode, "drive_mode")
    maze = _as_maze(layout)
    locations = maze.evaluation_locations()
    gone, changed = apply_change(maze, change, locations)
    limit = step_limit(step_length)
    traj = explore(maze, steps, step_length=step_length, seed=seed, failed_moves=failed_moves,
                   noise=noise)
    model = TGNG(**(learner or {})).fit(traj.sensors, traj.motors, traj.resets, traj.failed)
    base = {"layout": maze.name, "change": change, "gone": [list(b) for b in gone],
            "seed": seed, "steps": steps, "drive_mode": drive_mode}

    def score(m: TGNG, where: Maze) -> dict[str, Any]:
        s = score_map(m.graph(), where, locations=locations, max_steps=limit,
                      max_step=step_length, n_edges=m.n_edges_, seed=seed, noise=noise)
        return {"success": s.success, "pairs": s.pairs, "nodes": s.nodes, "edges": s.edges}

    rows = [{**base, "further": "before", **score(model, maze)}]
    if drive:
        rows.append({**base, "further": "driven",
                     **_drive_crossing(model, maze, changed, locations, gone, limit,
                                       step_length, seed, noise, drives, drive_mode)})
    more = explore_on(changed, traj, max(further) + 1, seed=seed, step_length=step_length,
                      failed_moves=failed_moves, noise=noise)
    done = 0
    for k in sorted(further):
        model.partial_fit(more.sensors[done:k + 1], more.motors[done:k + 1],
                          more.resets[done:k + 1], more.failed[done:k + 1])
        done = k + 1
        rows.append({**base, "further": k, **score(model, changed)})
    return rows


def _drive_crossing(model: TGNG, maze: Maze, changed: Maze, locations: np.ndarray,
                    gone: list[tuple[int, int]], limit: int, step_length: float,
                    seed: int, noise: float, drives: int,
                    drive_mode: str) -> dict[str, Any]:
    """Drive (learning) each pair whose plan crossed what is gone; count successes, the
    plans from the pair's start that still cross afterwards, and how many of those come
    after a drive that never bumped into what is gone (its closed loop took another way,
    so the map had no failed attempt to learn from); drive a pair whose plan still crosses
    again, up to ``drives`` drives in all (successes and bumps: the first drive's)."""
    graph = model.graph()
    centres = np.array([maze.block_center(*b) for b in gone])
    readings = [MazeEnv(maze).observe(loc) for loc in locations]
    nodes = [graph.nearest(r) for r in readings]
    state = model.get_state()
    tried = reached = unbumped = 0
    still = [0] * drives  # plans still crossing after each drive
    for s, g in reachable_pairs(changed, locations):
        goal = nodes[g]
        try:
            path = plan(graph, nodes[s], goal).nodes
        except NoPath:
            continue
        if not crosses(graph, path, maze, gone):
            continue
        tried += 1
        first, crossing = _drive_pair(state, changed, maze, gone, locations[s],
                                      readings[s], goal, drives=drives, limit=limit,
                                      step_length=step_length, noise=noise,
                                      seed=[seed, s, g], mode=drive_mode)
        reached += first["success"]
        for k, still_crossing in enumerate(crossing):
            still[k] += still_crossing
        if crossing[0]:
            unbumped += not near_blocks(first["bumps"], centres).any()
    return {"success": reached, "pairs": tried, "still_crossing": still[0],
            "still_unbumped": unbumped, "still_by_drive": still, "nodes": graph.n_nodes,
            "edges": model.n_edges_}


def _drive_pair(state: TGNGState, changed: Maze, maze: Maze, gone: list[tuple[int, int]],
                start: np.ndarray, reading: np.ndarray, goal: int, *, drives: int, limit: int,
                step_length: float, noise: float, seed: list[int],
                mode: str) -> tuple[dict[str, Any], list[bool]]:
    """Drive a copy of the map ``state`` from ``start`` to ``goal`` (in ``changed``), again
    while the plan from ``reading`` still crosses ``gone``, up to ``drives`` drives; the
    first drive's result, and for each drive made whether the plan crossed after it (no
    plan does not cross). ``seed`` is ``[run seed, s, g]``; drive k draws from
    ``[run seed, 2 + k, s, g]``."""
    model = TGNG.from_state(state)
    runs: list[dict[str, Any]] = []
    crossing: list[bool] = []
    while len(runs) < drives and (not crossing or crossing[-1]):
        runs.append(drive_learning(model, changed, start, goal, max_steps=limit,
                                   step_length=step_length, noise=noise, mode=mode,
                                   seed=[seed[0], 2 + len(runs), *seed[1:]]))
        after = model.graph()
        try:
            again = plan(after, after.nearest(reading), goal).nodes
        except NoPath:
            crossing.append(False)
        else:
            crossing.append(crosses(after, again, maze, gone))
    return runs[0], crossing


def run_changes(layouts: Sequence[str], *, seeds: int = 3, jobs: int = 1,
                learner: dict[str, Any] | None = None, steps: int = 100_000,
                further: Sequence[int] = FURTHER, failed_moves: bool = True,
                noise: float = 0.0, drives: int = 1,
                drive_mode: str = "plan") -> list[dict[str, Any]]:
    """:func:`run_change` for every layout, seed and change it allows (a passage closes on
    every layout; a teleporter pair goes where there is one), ``jobs`` in parallel."""
    tasks = []
    for layout in layouts:
        maze = _as_maze(layout)
        for change in CHANGES:
            if change == "teleporter" and not maze.pairs:
                continue
            tasks += [(layout, change, seed) for seed in range(seeds)]

    options: dict[str, Any] = {"steps": steps, "further": further, "learner": learner,
                               "failed_moves": failed_moves, "noise": noise, "drives": drives,
                               "drive_mode": drive_mode}
    if jobs <= 1:
        return [row for layout, change, seed in tasks
                for row in run_change(layout, seed=seed, change=change, **options)]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(jobs) as pool:
        futures = [pool.submit(run_change, layout, seed=seed, change=change, **options)
                   for layout, change, seed in tasks]
        return [row for f in futures for row in f.result()]


def format_changes(rows: Sequence[dict[str, Any]]) -> str:
    """A table: per layout and change, the mean success over seeds (out of the reachable
    pairs) before, at each number of further steps, and of the driven pairs; then the plans
    still crossing after the driven runs, and in brackets how many of those came after a
    drive that never bumped into what is gone; with more than one drive per pair (the rows
    of one :func:`run_changes`, whose driven rows all have the same number), the plans still
    crossing after each further drive."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["layout"], row["change"]), []).append(row)
    columns = ["before", *sorted({r["further"] for r in rows if isinstance(r["further"], int)})]
    drives = max((len(r.get("still_by_drive", [])) for r in rows), default=1)
    head = ["layout", "change", *[str(c) for c in columns], "driven",
            "still crossing (no bump)"]
    if drives > 1:
        head.append("after drives " + ", ".join(str(k) for k in range(2, drives + 1)))
    lines = [head]
    for (layout, change), group in groups.items():
        cells = [layout, change]
        for c in columns:
            sel = [r for r in group if r["further"] == c]
            cells.append(f"{np.mean([r['success'] for r in sel]):.1f}/"
                         f"{np.mean([r['pairs'] for r in sel]):.0f}")
        driven = [r for r in group if r["further"] == "driven"]
        cells.append(f"{sum(r['success'] for r in driven)}/{sum(r['pairs'] for r in driven)}")
        cells.append(f"{sum(r['still_crossing'] for r in driven)} "
                     f"({sum(r['still_unbumped'] for r in driven)})")
        if drives > 1:
            cells.append(", ".join(str(sum(r["still_by_drive"][k] for r in driven))
                                   for k in range(1, drives)))
        lines.append(cells)
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=True))
                     for line in lines)
