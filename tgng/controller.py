"""Closed-loop control: from the active node, move toward higher goal activity."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

from tgng.graph import SensorimotorGraph
from tgng.planner import GAMMA, Constraints, GoalField, goal_field

__all__ = ["MODES", "check_mode", "control_motor", "Controller"]

#: Motor selection modes: activity-weighted average (the paper's best), the edge to the most
#: active neighbour, or the edge the plan takes (:attr:`tgng.planner.GoalField.next_edge`).
MODES = ("weighted", "best", "plan")


def check_mode(mode: str, name: str = "mode") -> None:
    """Raise ValueError unless ``mode`` is one of :data:`MODES` (``name``: the argument's)."""
    if mode not in MODES:
        raise ValueError(f"{name} must be one of {MODES}, got {mode!r}")


def kernel_inputs(field: ArrayLike | GoalField,
                  mode: str) -> tuple[np.ndarray, np.ndarray, int]:
    """What :func:`motor_kernel` reads for ``mode``: the goal activation, the best edges and
    the mode's code (its position in :data:`MODES`).

    ``field`` is a :class:`~tgng.planner.GoalField`, or (but for ``"plan"``) an activation.
    """
    check_mode(mode)
    code = MODES.index(mode)
    if isinstance(field, GoalField):
        return field.activation, field.next_edge, code
    if mode == "plan":
        raise TypeError("mode 'plan' follows the plan's edges: pass the GoalField "
                        "(tgng.planner.goal_field), not an activation")
    return np.asarray(field, dtype=float), np.empty(0, dtype=np.int64), code


@numba.njit(cache=True)
def motor_kernel(indptr: np.ndarray, indices: np.ndarray, motor: np.ndarray,
                 activation: np.ndarray, next_edge: np.ndarray, node: int, mode: int,
                 out: np.ndarray) -> bool:
    """Write the motor vector for ``node`` into ``out``; return False if there is none.

    ``mode`` is a position in :data:`MODES`. weighted (0): the average of the motor vectors
    of out-edges to neighbours whose activation is higher than the node's own, weighted by
    that activation; if no neighbour is higher, the best edge's. best (1): the motor vector
    of the out-edge to the neighbour of highest activation. plan (2): the motor vector of
    ``next_edge[node]``, the edge a plan takes at the node (none at the goal or where the
    activation is 0). ``next_edge`` is read only by plan.
    """
    lo = indptr[node]
    hi = indptr[node + 1]
    m = out.shape[0]
    for k in range(m):
        out[k] = 0.0
    if mode == 2:
        e = next_edge[node]
        if e < 0:
            return False
        for k in range(m):
            out[k] = motor[e, k]
        return True
    if lo == hi:
        return False
    if mode == 0:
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


def control_motor(graph: SensorimotorGraph, activation: ArrayLike | GoalField, node: int,
                  mode: str = "weighted") -> np.ndarray:
    r"""The motor vector to execute at active node ``node`` (section II-B).

    Parameters
    ----------
    graph : SensorimotorGraph
    activation : ndarray of shape (N,), or GoalField
        Goal activation, e.g. from :func:`tgng.planner.goal_activation`, or the goal field
        (:func:`tgng.planner.goal_field`), which ``"plan"`` needs.
    node : int
        The active node (the node nearest to the current reading).
    mode : {"weighted", "best", "plan"}
        ``"weighted"``: activity-weighted average over the edges to neighbours of
        higher activation (falls back to the best edge if none is higher);
        ``"best"``: the edge to the neighbour of highest activation;
        ``"plan"``: the edge :func:`tgng.planner.plan` takes at the node
        (:attr:`~tgng.planner.GoalField.next_edge`, the out-edge maximising
        :math:`\gamma_{ij} a_j - e \|mv_{ij}\|`, eq. 3 with effort, so with edge
        confidence and constraints the edge's own factor counts, which ``"best"`` leaves
        out).

    Returns
    -------
    ndarray, shape (m,)
        Zeros if the node has no out-edge (with ``"plan"``: at the goal, or where the
        activation is 0).

    Raises
    ------
    ValueError
        If ``mode`` is not one of :data:`MODES`.
    TypeError
        If ``mode`` is ``"plan"`` and ``activation`` is not a GoalField.
    """
    a, next_edge, code = kernel_inputs(activation, mode)
    out = np.zeros(graph.motor.shape[1])
    motor_kernel(graph.indptr, graph.indices, graph.motor, a, next_edge, int(node), code, out)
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
    mode : {"weighted", "best", "plan"}
        :func:`control_motor`'s.
    gamma : float

    Attributes
    ----------
    field : GoalField
        The goal field (:func:`tgng.planner.goal_field`) toward ``goal`` under the
        constraints, computed once.
    activation : ndarray, shape (N,)
        Its goal activation (read-only).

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
        check_mode(mode)
        self.graph = graph
        self.goal = int(goal)
        self.mode = mode
        self.field = goal_field(graph, self.goal, constraints, gamma=gamma)

    @property
    def activation(self) -> np.ndarray:
        """The goal activation of :attr:`field`."""
        return self.field.activation

    def active_node(self, sensor: ArrayLike) -> int:
        """The node nearest to ``sensor``."""
        return self.graph.nearest(sensor)

    def act(self, sensor: ArrayLike) -> tuple[int, np.ndarray]:
        """``(active node, motor vector)`` for the current reading."""
        node = self.active_node(sensor)
        return node, control_motor(self.graph, self.field, node, self.mode)
