"""Closed-loop control: from the active node, move toward higher goal activity."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

from tgng.graph import SensorimotorGraph
from tgng.planner import GAMMA, Constraints, goal_activation

__all__ = ["MODES", "control_motor", "Controller"]

#: Motor selection modes: activity-weighted average (the paper's best), or best edge.
MODES = ("weighted", "best")


@numba.njit(cache=True)
def motor_kernel(indptr: np.ndarray, indices: np.ndarray, motor: np.ndarray,
                 activation: np.ndarray, node: int, weighted: bool, out: np.ndarray) -> bool:
    """Write the motor vector for ``node`` into ``out``; return False if it has no edge.

    best: the motor vector of the out-edge to the neighbour of highest activation.
    weighted: the average of the motor vectors of out-edges to neighbours whose
    activation is higher than the node's own, weighted by that activation; if no
    neighbour is higher, the best edge's.
    """
    lo = indptr[node]
    hi = indptr[node + 1]
    if lo == hi:
        return False
    m = out.shape[0]
    for k in range(m):
        out[k] = 0.0
    if weighted:
        total = 0.0
        a_i = activation[node]
        for e in range(lo, hi):
            a_j = activation[indices[e]]
            if a_j > a_i:
                total += a_j
                for k in range(m):
                    out[k] += a_j * motor[e, k]
        if total > 0.0:
            for k in range(m):
                out[k] /= total
            return True
    best = lo
    for e in range(lo + 1, hi):
        if activation[indices[e]] > activation[indices[best]]:
            best = e
    for k in range(m):
        out[k] = motor[best, k]
    return True


def control_motor(graph: SensorimotorGraph, activation: np.ndarray, node: int,
                  mode: str = "weighted") -> np.ndarray:
    """The motor vector to execute at active node ``node`` (section II-B).

    Parameters
    ----------
    graph : SensorimotorGraph
    activation : ndarray, shape (N,)
        Goal activation, e.g. from :func:`tgng.planner.goal_activation`.
    node : int
        The active node (the node nearest to the current reading).
    mode : {"weighted", "best"}
        ``"weighted"``: activity-weighted average over the edges to neighbours of
        higher activation (falls back to the best edge if none is higher);
        ``"best"``: the edge to the neighbour of highest activation.

    Returns
    -------
    ndarray, shape (m,)
        Zeros if the node has no out-edge.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    out = np.zeros(graph.motor.shape[1])
    motor_kernel(graph.indptr, graph.indices, graph.motor, np.asarray(activation, dtype=float),
                 int(node), mode == "weighted", out)
    return out


class Controller:
    """Drive toward a goal node in closed loop.

    The active node is the node nearest to the current reading; it stays active
    as long as it is nearest. Each call of :meth:`act` returns the motor vector
    to execute next.

    Parameters
    ----------
    graph : SensorimotorGraph
    goal : int
        Goal node.
    constraints : Constraints, optional
    mode : {"weighted", "best"}
    gamma : float

    Examples
    --------
    >>> from tgng.world import MazeEnv, explore
    >>> from tgng.learner import TGNG
    >>> traj = explore("empty", 20_000, seed=1)
    >>> g = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).graph()
    >>> env = MazeEnv("empty")
    >>> obs, _ = env.reset(options={"position": (2.5, 2.5)})
    >>> goal = int(g.nodes[:, 0].argmax())  # the right-most node
    >>> ctl = Controller(g, goal)
    >>> for _ in range(500):
    ...     node, motor = ctl.act(obs)
    ...     if node == ctl.goal:
    ...         break
    ...     obs, *_ = env.step(motor)
    >>> node == ctl.goal
    True
    """

    def __init__(self, graph: SensorimotorGraph, goal: int, constraints: Constraints | None = None,
                 *, mode: str = "weighted", gamma: float = GAMMA) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.graph = graph
        self.goal = int(goal)
        self.mode = mode
        self.activation = goal_activation(graph, self.goal, constraints, gamma=gamma)

    def active_node(self, sensor: ArrayLike) -> int:
        """The node nearest to ``sensor``."""
        return self.graph.nearest(sensor)

    def act(self, sensor: ArrayLike) -> tuple[int, np.ndarray]:
        """``(active node, motor vector)`` for the current reading."""
        node = self.active_node(sensor)
        return node, control_motor(self.graph, self.activation, node, self.mode)
