"""The evaluation protocol of section III: 72 start-goal pairs, closed-loop runs.

Nine locations (left-most, centre and right-most free blocks of the top, centre
and bottom free rows) give 9 x 8 = 72 ordered start-goal pairs. The start and
goal nodes are the nodes nearest to the noiseless reading at each location. For
each pair, goal activity is propagated (eq. 3) and the robot, placed at the
start location, moves in closed loop (:mod:`tgng.controller`) until its active
node is the goal node (success) or ``max_steps`` have passed.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numba
import numpy as np

from tgng._tgng_kernel import nearest
from tgng.controller import MODES, motor_kernel
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import GAMMA, Constraints, NoPath, goal_field, plan
from tgng.world import _kernels
from tgng.world.env import DISTANCE_SCALE, STEP_LENGTH, _as_maze, _sensor_code, explore
from tgng.world.maze import Maze

__all__ = ["MAX_STEPS", "MapScore", "SeedResult", "score_map", "run_seed", "evaluate", "summarize"]

#: Default step limit of one closed-loop run (about 7 times the longest optimal
#: path of the shipped mazes at the default step length).
MAX_STEPS = 1000


@numba.njit(cache=True)
def _run_episode(grid, exits, start, sensor, scale, noise, rng, nodes, indptr, indices, motor,
                 activation, goal, weighted, max_steps, max_step):
    """One closed-loop run; returns (success, steps, walked length, +x walked, L1 walked)."""
    pos = start.copy()
    new = np.empty(2)
    d = nodes.shape[1]
    x = np.empty(d)
    mv = np.empty(motor.shape[1])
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
        if node == goal:
            return True, t, length, plus_x, l1
        if t == max_steps or not motor_kernel(indptr, indices, motor, activation, node,
                                              weighted, mv):
            break
        norm = math.sqrt(mv[0] * mv[0] + mv[1] * mv[1])
        if norm > max_step:
            mv[0] *= max_step / norm
            mv[1] *= max_step / norm
            norm = max_step
        _kernels.move(grid, exits, pos, mv, new)
        pos[0] = new[0]
        pos[1] = new[1]
        length += norm
        plus_x += max(mv[0], 0.0)
        l1 += abs(mv[0]) + abs(mv[1])
    return False, max_steps, length, plus_x, l1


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
              seed: int | None = 0) -> MapScore:
    """Run the 72 start-goal pairs on a learned map (section III).

    Parameters
    ----------
    graph : SensorimotorGraph
    maze : Maze or str
    sensor : {"xy", "distance"}
    noise : float
        Sensor noise during the runs (sensor units).
    mode : {"weighted", "best"}
        Motor selection (:func:`tgng.controller.control_motor`).
    constraints : Constraints, optional
        Per-query constraints, e.g. a +x penalty (Fig. 8).
    max_steps : int
        Step limit per run.
    n_edges : int, optional
        Undirected edge count to report (default: traversable directed edges).
    seed : int or None
        Seed of the sensor noise during the runs.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    maze = _as_maze(maze)
    code = _sensor_code(sensor)
    rng = np.random.default_rng(seed)
    locations = maze.evaluation_locations()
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
            if s == g:
                continue
            pairs += 1
            with contextlib.suppress(NoPath):  # the planned length counts planned pairs
                planned.append(plan(graph, start, goal, constraints, gamma=gamma,
                                    field=field).length)
            ok, _, length, px, pl1 = _run_episode(
                maze.grid, maze.exits, locations[s], code, distance_scale, float(noise), rng,
                graph.nodes, graph.indptr, graph.indices, graph.motor, field.activation, goal,
                mode == "weighted", int(max_steps), float(max_step))
            plus_x += px
            l1 += pl1
            if ok:
                success += 1
                walked.append(length)
                opt = optimal[s][maze.block_of(*locations[g])]
                ratios.append(length / opt)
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


@dataclass
class SeedResult:
    """One seed: a map learned for ``steps`` steps and its score."""

    seed: int
    steps: int
    seconds: float
    score: MapScore
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """Flat dict of the figures (JSON-friendly)."""
        return {"seed": self.seed, "steps": self.steps, "seconds": self.seconds,
                **asdict(self.score), **self.extra}


def run_seed(maze: Maze | str, *, sensor: str = "xy", steps: int | Sequence[int] = 100_000,
             seed: int = 0, noise: float = 0.0, learner: dict | None = None,
             mode: str = "weighted", constraints: Constraints | None = None,
             gamma: float = GAMMA, max_steps: int = MAX_STEPS,
             step_length: float = STEP_LENGTH) -> list[SeedResult]:
    """Explore and learn with one seed, scoring the map after each of ``steps``.

    ``steps`` may be a list of checkpoints (increasing); the map is learned once,
    continuing from one checkpoint to the next. ``learner`` holds TGNG parameters.
    Returns one :class:`SeedResult` per checkpoint.
    """
    checkpoints = [steps] if isinstance(steps, int) else list(steps)
    increasing = all(b > a for a, b in zip(checkpoints, checkpoints[1:], strict=False))
    if not increasing or checkpoints[0] < 1:
        raise ValueError(f"steps must be positive and increasing, got {checkpoints}")
    maze = _as_maze(maze)
    t0 = time.perf_counter()
    traj = explore(maze, checkpoints[-1], sensor=sensor, noise=noise, step_length=step_length,
                   seed=seed)
    model = TGNG(**(learner or {}))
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
             **kwargs) -> list[SeedResult]:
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
