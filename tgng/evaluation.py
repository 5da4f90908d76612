"""The evaluation protocol of section III: 72 start-goal pairs, closed-loop runs.

Nine locations (left-most, centre and right-most free blocks of the top, centre
and bottom free rows) give 9 x 8 = 72 ordered start-goal pairs. The start and
goal nodes are the nodes nearest to the noiseless reading at each location. For
each pair, goal activity is propagated (eq. 3) and the robot, placed at the
start location, moves in closed loop (:mod:`tgng.controller` driving
:class:`~tgng.world.MazeEnv`, compiled in :func:`run_episode`) until its active
node is the goal node (success) or ``max_steps`` have passed.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike

from tgng._tgng_kernel import nearest
from tgng.controller import check_mode, kernel_inputs, motor_kernel
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import GAMMA, Constraints, GoalField, NoPath, goal_field, plan
from tgng.world import _kernels
from tgng.world.env import (
    DISTANCE_SCALE,
    STEP_LENGTH,
    _as_maze,
    _sensor_code,
    clip_motor,
    explore,
)
from tgng.world.maze import Maze

__all__ = ["MAX_STEPS", "step_limit", "Episode", "MapScore", "SeedResult", "run_episode",
           "score_map", "MapLearner", "run_seed", "evaluate", "summarize"]

#: Default step limit of one closed-loop run (about 7 times the longest optimal
#: path of the shipped mazes at the default step length).
MAX_STEPS = 1000


@numba.njit(cache=True)
def _run_episode(grid: np.ndarray, exits: np.ndarray, start: np.ndarray, sensor: int,
                 scale: float, noise: float, rng: np.random.Generator, nodes: np.ndarray,
                 indptr: np.ndarray, indices: np.ndarray, motor: np.ndarray,
                 activation: np.ndarray, next_edge: np.ndarray, goal: int, mode: int,
                 max_steps: int, max_step: float, trace_nodes: np.ndarray,
                 trace_motors: np.ndarray,
                 trace_positions: np.ndarray) -> tuple[bool, int, float, float, float]:
    """One closed-loop run; returns (success, moves, walked length, +x walked, L1 walked).

    Compiled :class:`~tgng.controller.Controller` plus :class:`~tgng.world.MazeEnv`
    (``tests/test_evaluation.py`` pins the two together): each step reads the sensor
    at the position, makes the nearest node active, stops there if it is the goal,
    else takes the controller's motor (``motor_kernel``), shortens it to ``max_step``
    (``clip_motor``) and moves. A run also stops, failed, at ``max_steps`` moves or at
    a node without a motor (no out-edge; with the plan's edges, none there). If
    ``trace_nodes`` is not empty (length ``max_steps + 1``), row t of ``trace_nodes``,
    ``trace_positions`` and ``trace_motors`` gets step t's active node, position (where
    the reading was taken) and motor (as the controller chose it, before clipping).
    """
    record = trace_nodes.shape[0] > 0
    pos = start.copy()
    new = np.empty(2)
    d = nodes.shape[1]
    x = np.empty(d)
    m = motor.shape[1]
    mv = np.empty(m)
    length = 0.0
    plus_x = 0.0
    l1 = 0.0
    n = nodes.shape[0]
    for t in range(max_steps + 1):
        _kernels.sense(grid, pos, sensor, scale, x)
        if noise > 0.0:
            for k in range(d):
                x[k] += noise * rng.standard_normal()
        node, _ = nearest(nodes, n, x)
        if record:
            trace_nodes[t] = node
            trace_positions[t, 0] = pos[0]
            trace_positions[t, 1] = pos[1]
        if node == goal:
            return True, t, length, plus_x, l1
        if t == max_steps or not motor_kernel(indptr, indices, motor, activation, next_edge,
                                              node, mode, mv):
            return False, t, length, plus_x, l1
        if record:
            for k in range(m):
                trace_motors[t, k] = mv[k]
        norm = clip_motor(mv, max_step)
        _kernels.move(grid, exits, pos, mv, new)
        pos[0] = new[0]
        pos[1] = new[1]
        length += norm
        plus_x += max(mv[0], 0.0)
        l1 += abs(mv[0]) + abs(mv[1])
    return False, max_steps, length, plus_x, l1  # pragma: no cover - the loop returns


@dataclass(frozen=True)
class Episode:
    """One closed-loop run from a start position toward a goal node.

    Attributes
    ----------
    success : bool
        The active node became the goal node within ``max_steps`` moves.
    steps : int
        Moves made.
    length : float
        Walked length, the sum of the executed (clipped) motor vectors' norms, blocks.
    plus_x, l1 : float
        Walked movement in +x, and in L1 norm.
    nodes : ndarray of int64, shape (steps + 1,), or None
        The active node at each step (recorded runs only, as the next two).
    motors : ndarray, shape (steps, m), or None
        The motor vector the controller chose at each step, before clipping.
    positions : ndarray, shape (steps + 1, 2), or None
        The true position at each step's reading, the start first.
    """

    success: bool
    steps: int
    length: float
    plus_x: float
    l1: float
    nodes: np.ndarray | None = None
    motors: np.ndarray | None = None
    positions: np.ndarray | None = None


def run_episode(graph: SensorimotorGraph, maze: Maze | str, start: Sequence[float] | np.ndarray,
                goal: int, activation: np.ndarray | GoalField, *, sensor: str = "xy",
                mode: str = "weighted", noise: float = 0.0, rng: np.random.Generator | None = None,
                max_steps: int = MAX_STEPS, max_step: float = STEP_LENGTH,
                distance_scale: float = DISTANCE_SCALE, record: bool = False) -> Episode:
    """Drive from position ``start`` toward ``goal`` in closed loop (compiled).

    Step for step what :class:`~tgng.controller.Controller` (``mode``, goal
    ``activation``) driving a :class:`~tgng.world.MazeEnv` (``sensor``,
    ``max_step``) does, until the active node is ``goal`` or ``max_steps`` moves
    have passed.

    Parameters
    ----------
    start : array-like, shape (2,)
        Start position, blocks.
    activation : ndarray of shape (N,), or GoalField
        Goal activation, e.g. ``goal_field(graph, goal).activation``, or the goal field
        itself, which ``mode="plan"`` needs (:func:`tgng.controller.control_motor`).
    noise : float
        Sensor noise (sensor units), drawn from ``rng`` (not MazeEnv's generator).
    record : bool
        Also return the active nodes, motors and positions of every step.

    Raises
    ------
    ValueError
        If ``mode`` is not one of :data:`tgng.controller.MODES`.
    TypeError
        If ``mode`` is ``"plan"`` and ``activation`` is not a GoalField.
    """
    a, next_edge, code = kernel_inputs(activation, mode)
    maze = _as_maze(maze)
    m = graph.motor.shape[1]
    size = int(max_steps) + 1 if record else 0
    trace_nodes = np.zeros(size, dtype=np.int64)
    trace_motors = np.zeros((size, m))
    trace_positions = np.zeros((size, 2))
    ok, steps, length, plus_x, l1 = _run_episode(
        maze.grid, maze.exits, np.asarray(start, dtype=float), _sensor_code(sensor),
        float(distance_scale), float(noise), np.random.default_rng() if rng is None else rng,
        graph.nodes, graph.indptr, graph.indices, graph.motor,
        a, next_edge, int(goal), code, int(max_steps),
        float(max_step), trace_nodes, trace_motors, trace_positions)
    if not record:
        return Episode(bool(ok), int(steps), length, plus_x, l1)
    return Episode(bool(ok), int(steps), length, plus_x, l1, nodes=trace_nodes[:steps + 1],
                   motors=trace_motors[:steps], positions=trace_positions[:steps + 1])


@dataclass
class MapScore:
    """How well one learned map reaches the 72 goals.

    Attributes
    ----------
    success : int
        Goals reached, out of ``pairs``.
    pairs : int
        Start-goal pairs tried (72).
    path_ratio : float
        Mean over successful runs of walked length / approximate optimal length
        (footnote 4); NaN if none succeeded.
    walked_length, planned_length : float
        Mean walked path length (successful runs) and mean planned path length
        (pairs with a plan), in blocks.
    plus_x_share : float
        Share of all walked movement (L1) that went in +x (section III-D).
    nodes, edges : int
        Map size.
    """

    success: int
    pairs: int
    path_ratio: float
    walked_length: float
    planned_length: float
    plus_x_share: float
    nodes: int
    edges: int


def score_map(graph: SensorimotorGraph, maze: Maze | str, *, sensor: str = "xy",
              noise: float = 0.0, mode: str = "weighted",
              constraints: Constraints | None = None, gamma: float = GAMMA,
              max_steps: int = MAX_STEPS, max_step: float = STEP_LENGTH,
              distance_scale: float = DISTANCE_SCALE, n_edges: int | None = None,
              seed: int | None = 0, locations: ArrayLike | None = None) -> MapScore:
    """Run the 72 start-goal pairs on a learned map (section III).

    Parameters
    ----------
    graph : SensorimotorGraph
    maze : Maze or str
    sensor : {"xy", "distance"}
    noise : float
        Sensor noise during the runs (sensor units).
    mode : {"weighted", "best", "plan"}
        Motor selection (:func:`tgng.controller.control_motor`).
    constraints : Constraints, optional
        Per-query constraints, e.g. a +x penalty (Fig. 8).
    max_steps : int
        Step limit per run.
    n_edges : int, optional
        Undirected edge count to report (default: traversable directed edges).
    seed : int or None
        Seed of the sensor noise during the runs.
    locations : array-like of shape (9, 2), optional
        The start and goal positions (default: ``maze.evaluation_locations()``); e.g. the
        original maze's after the world changed. Pairs whose goal cannot be reached from
        the start in ``maze`` are not tried (nor counted in ``pairs``).
    """
    check_mode(mode)
    maze = _as_maze(maze)
    code = _sensor_code(sensor)
    rng = np.random.default_rng(seed)
    locations = (maze.evaluation_locations() if locations is None
                 else np.asarray(locations, dtype=np.float64))
    readings = np.empty((len(locations), graph.nodes.shape[1]))
    for i, loc in enumerate(locations):
        _kernels.sense(maze.grid, loc, code, distance_scale, readings[i])
    loc_nodes = [graph.nearest(r) for r in readings]
    optimal = [maze.optimal_distances(loc) for loc in locations]
    success, ratios, walked, planned = 0, [], [], []
    plus_x = l1 = 0.0
    pairs = 0
    for g, goal in enumerate(loc_nodes):
        field = goal_field(graph, goal, constraints, gamma=gamma)
        for s, start in enumerate(loc_nodes):
            goal_block = maze.block_of(*locations[g])
            if s == g or not math.isfinite(optimal[s][goal_block]):
                continue
            pairs += 1
            with contextlib.suppress(NoPath):  # the planned length counts planned pairs
                planned.append(plan(graph, start, goal, constraints, gamma=gamma,
                                    field=field).length)
            run = run_episode(graph, maze, locations[s], goal, field,
                              sensor=sensor, mode=mode, noise=noise, rng=rng,
                              max_steps=max_steps, max_step=max_step,
                              distance_scale=distance_scale)
            plus_x += run.plus_x
            l1 += run.l1
            if run.success:
                success += 1
                walked.append(run.length)
                opt = optimal[s][goal_block]
                ratios.append(run.length / opt)
    return MapScore(
        success=success,
        pairs=pairs,
        path_ratio=float(np.mean(ratios)) if ratios else math.nan,
        walked_length=float(np.mean(walked)) if walked else math.nan,
        planned_length=float(np.mean(planned)) if planned else math.nan,
        plus_x_share=plus_x / l1 if l1 > 0 else math.nan,
        nodes=graph.n_nodes,
        edges=len(graph.indices) if n_edges is None else n_edges,
    )


def step_limit(step_length: float) -> int:
    """The step limit of a goal-directed run: :data:`MAX_STEPS` at the default step length,
    scaled so that the robot may walk the same distance (500 blocks) at any step length."""
    return max(1, round(MAX_STEPS * STEP_LENGTH / step_length))


@dataclass
class SeedResult:
    """One seed: a map learned for ``steps`` steps and its score."""

    seed: int
    steps: int
    seconds: float
    score: MapScore
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Flat dict of the figures (JSON-friendly)."""
        return {"seed": self.seed, "steps": self.steps, "seconds": self.seconds,
                **asdict(self.score), **self.extra}


class MapLearner(Protocol):
    """What :func:`run_seed` needs of a map learner other than TGNG (e.g. the baselines of
    :mod:`tgng.baselines`): scikit-learn style parameters, streaming learning, the map."""

    def get_params(self, deep: bool = True) -> dict[str, Any]: ...

    def partial_fit(self, sensors: Any, motors: Any, resets: Any = None) -> Any: ...

    def graph(self) -> SensorimotorGraph: ...

    @property
    def n_edges_(self) -> int: ...


def run_seed(maze: Maze | str, *, sensor: str = "xy", steps: int | Sequence[int] = 100_000,
             seed: int = 0, noise: float = 0.0, learner: dict[str, Any] | None = None,
             mode: str = "weighted", constraints: Constraints | None = None,
             gamma: float = GAMMA, max_steps: int | None = None,
             step_length: float = STEP_LENGTH,
             model: MapLearner | None = None) -> list[SeedResult]:
    """Explore and learn with one seed, scoring the map after each of ``steps``.

    ``steps`` may be a list of checkpoints (increasing); the map is learned once,
    continuing from one checkpoint to the next. ``learner`` holds TGNG parameters.
    ``model``, if given, learns instead of TGNG (``learner`` is then not used): a fresh
    estimator of its class and parameters, ``type(model)(**model.get_params())``, learns
    the same exploration and is scored the same way (e.g. :class:`tgng.baselines.GNG`).
    ``max_steps`` is the step limit of a goal-directed run; by default
    :func:`step_limit` of the step length, the same distance at any step length.
    Returns one :class:`SeedResult` per checkpoint.
    """
    if max_steps is None:
        max_steps = step_limit(step_length)
    checkpoints = [steps] if isinstance(steps, int) else list(steps)
    increasing = all(b > a for a, b in zip(checkpoints, checkpoints[1:], strict=False))
    if not increasing or checkpoints[0] < 1:
        raise ValueError(f"steps must be positive and increasing, got {checkpoints}")
    maze = _as_maze(maze)
    t0 = time.perf_counter()
    traj = explore(maze, checkpoints[-1], sensor=sensor, noise=noise, step_length=step_length,
                   seed=seed)
    model = (TGNG(**(learner or {})) if model is None
             else type(model)(**model.get_params()))  # unfitted, whatever was passed
    out, done = [], 0
    for n in checkpoints:
        model.partial_fit(traj.sensors[done:n], traj.motors[done:n], traj.resets[done:n])
        done = n
        learned = time.perf_counter() - t0
        score = score_map(model.graph(), maze, sensor=sensor, noise=noise, mode=mode,
                          constraints=constraints, gamma=gamma, max_steps=max_steps,
                          max_step=step_length, n_edges=model.n_edges_, seed=seed)
        out.append(SeedResult(seed=seed, steps=n, seconds=learned, score=score))
    return out


def evaluate(maze: Maze | str, *, sensor: str = "xy", steps: int = 100_000, seeds: int = 10,
             **kwargs: Any) -> list[SeedResult]:
    """:func:`run_seed` for seeds ``0 .. seeds-1`` at one step count."""
    return [run_seed(maze, sensor=sensor, steps=steps, seed=s, **kwargs)[0] for s in range(seeds)]


def summarize(results: Sequence[SeedResult]) -> dict[str, tuple[float, float]]:
    """Mean and sample standard deviation over seeds of every figure of :class:`MapScore`.

    Runs without a value (e.g. no successful run for ``path_ratio``) are left out.
    """
    rows = [r.as_dict() for r in results]
    keys = ["success", "path_ratio", "walked_length", "planned_length", "plus_x_share",
            "nodes", "edges", "seconds"]
    out = {}
    for k in keys:
        v = np.array([row[k] for row in rows], dtype=float)
        v = v[np.isfinite(v)]
        sd = float(v.std(ddof=1)) if len(v) > 1 else 0.0  # sample SD over seeds
        out[k] = (float(v.mean()), sd) if len(v) else (math.nan, math.nan)
    return out
