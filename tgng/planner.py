r"""Goal-directed activity propagation (eq. 3) and plans on a sensorimotor graph.

The activation of node :math:`i` toward a goal obeys eq. 3,

.. math:: a_i \leftarrow a_i + \beta_a \left(\max\{a_i(g),\ \max_{j:\,exp_{ij}>0}
          \gamma_{ij} a_j - e \|mv_{ij}\|\} - a_i\right),

with goal significance :math:`a_i(g)` (1 at the goal, 0 elsewhere), propagation
factor :math:`\gamma_{ij}` (:math:`\gamma` lowered by direction penalties, section
III-D) and an effort :math:`e` per unit of motor-vector norm (0 by default):
traversing edge :math:`ij` costs :math:`e \|mv_{ij}\|` activity, the paper's
"fixed 'effort' penalty dependent on the executed motor vector" (section II-B).
Activity is clipped at 0 (an edge cannot propagate negative activity). The
fixed point is
:math:`a_i = \max_{\text{paths } i \to g} \prod \gamma_{ij}` when :math:`e = 0`:
a shortest-path problem on weights :math:`-\log \gamma_{ij}`, solved exactly by
Dijkstra (:func:`goal_activation`); with :math:`e > 0` a label-setting search on
the same order solves it exactly too. :func:`propagate_activity` iterates eq. 3
as written, for reference and tests.
"""

from __future__ import annotations

import heapq
import math
import re
import threading
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from itertools import count

import numba
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from tgng.exceptions import NodeNotFound, NoPath
from tgng.graph import SensorimotorGraph

__all__ = [
    "GAMMA",
    "MIN_ACTIVATION",
    "Constraints",
    "NoPath",
    "NodeNotFound",
    "Plan",
    "GoalField",
    "goal_field",
    "propagation_factors",
    "goal_activation",
    "propagate_activity",
    "plan",
    "goal_fields",
    "FieldPaths",
    "field_paths",
    "plan_lower_bounds",
    "Reachable",
    "reachable_within",
    "parse_direction",
    "reachable_from",
    "no_path",
]

#: Default :math:`\gamma`, the activity kept per traversed edge.
GAMMA = 0.9
#: The smallest activation a plan follows (the smallest normal float64, exp(-708.4)): below it a
#: product gamma_ij a_j can round to a_j itself (subnormal floats keep few digits), which would
#: break the strict increase of activation along a plan, so lower activations count as 0 (no
#: path). Only a goal more than 708 nats away gets there: at gamma = .9 about 6,700 hops, or a
#: few edges whose confidence is nearly 0.
MIN_ACTIVATION = float(np.finfo(np.float64).tiny)


def _activation(dist: np.ndarray) -> np.ndarray:
    """Activation exp(-d) of distances ``d`` (costs to the goal), 0 below MIN_ACTIVATION."""
    a: np.ndarray = np.exp(-dist)
    a[a < MIN_ACTIVATION] = 0.0
    return a

_AXIS_NAMES = {"x": 0, "y": 1}
_DIRECTION = re.compile(r"^([+-])(x|y|\d+)$")


def parse_direction(key: str, motor_dim: int) -> tuple[int, int]:
    """``"+x"`` -> (0, +1), ``"-y"`` -> (1, -1), ``"+2"`` -> (2, +1).

    Raises
    ------
    ValueError
        If the key is malformed or names an axis beyond ``motor_dim``.
    """
    m = _DIRECTION.match(key)
    if not m:
        raise ValueError(f"direction {key!r} must be '+x', '-x', '+y', '-y' or '+k'/'-k'")
    axis = _AXIS_NAMES.get(m.group(2))
    if axis is None:
        axis = int(m.group(2))
    if axis >= motor_dim:
        raise ValueError(f"direction {key!r} names axis {axis}, but motors have {motor_dim}")
    return axis, (1 if m.group(1) == "+" else -1)


@dataclass(frozen=True)
class Constraints:
    """Per-query constraints; they change the plan, never the map.

    Parameters
    ----------
    direction_penalties : mapping of str to float
        Penalty :math:`p_k \\in [0, 1]` per direction (``"+x"``, ``"-y"``,
        ``"+2"``, ...). An edge whose motor vector has share :math:`s_k` of its
        movement in direction :math:`k` (share of the L1 norm) propagates
        :math:`\\gamma (1 - \\sum_k p_k s_k)` instead of :math:`\\gamma`: with 70% in
        +x and a .25 penalty, :math:`\\gamma ((1 - .25) .7 + .3) = .825 \\gamma`.
    avoid_nodes : iterable of int
        Nodes a plan may not enter (their activation is 0).
    effort : float
        Activity :math:`e \\ge 0` lost per unit of motor-vector norm: traversing
        edge :math:`ij` propagates :math:`\\gamma_{ij} a_j - e \\|mv_{ij}\\|` (eq. 3
        with effort; Euclidean norm, in the motor vectors' units).
    """

    direction_penalties: Mapping[str, float] = field(default_factory=dict)
    avoid_nodes: frozenset[int] = frozenset()
    effort: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction_penalties", dict(self.direction_penalties))
        object.__setattr__(self, "avoid_nodes", frozenset(int(n) for n in self.avoid_nodes))
        for key, p in self.direction_penalties.items():
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ValueError(f"penalty for {key!r} must be in [0, 1], got {p!r}")
        if not (math.isfinite(self.effort) and self.effort >= 0):
            raise ValueError(f"effort must be a finite number >= 0, got {self.effort!r}")


@dataclass(frozen=True)
class Plan:
    """A plan from a start node to a goal node.

    Attributes
    ----------
    nodes : list of int
        The node path, start first, goal last.
    motors : ndarray, shape (hops, m)
        The motor vector of each traversed edge.
    activation : float
        The start's activation toward the goal (fixed point of eq. 3).
    cost : float
        ``-log(activation)``: with no effort, the sum of :math:`-\\log \\gamma_{ij}`.
    length : float
        Sum of the motor vectors' norms.
    """

    nodes: list[int]
    motors: np.ndarray
    activation: float
    cost: float
    length: float

    @property
    def hops(self) -> int:
        """Number of traversed edges."""
        return len(self.nodes) - 1


def _check_gamma(gamma: float) -> None:
    # gamma < 1 keeps activation strictly decreasing away from the goal, so that
    # following it can never loop (gamma = 1 would make every node equally good).
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma!r}")


def propagation_factors(graph: SensorimotorGraph, constraints: Constraints | None = None,
                        *, gamma: float = GAMMA) -> np.ndarray:
    r"""The factor :math:`\gamma_{ij}` of every out-edge of ``graph``, shape (nnz,).

    :math:`\gamma_{ij} = \gamma \kappa_{ij} (1 - \sum_k p_k s_{ij,k})`, where
    :math:`s_{ij,k} = \max(\pm mv_{ij,a}, 0) / \|mv_{ij}\|_1` is the share of edge
    :math:`ij`'s movement in penalised direction :math:`k` = (axis :math:`a`, sign), and
    :math:`\kappa_{ij}` the edge's confidence (``graph.confidence``; 1 without it).
    Edges into avoided nodes get 0.

    Raises
    ------
    ValueError
        If ``gamma`` is not in (0, 1) or a direction is malformed.
    """
    _check_gamma(gamma)
    factor = np.full(len(graph.indices), float(gamma))
    if graph.confidence is not None:
        # A map's own doubt about an edge, the same for every query: gamma kappa_ij < gamma,
        # and > 0, so an edge the map doubts is dearer but still traversable.
        factor *= graph.confidence
    if constraints is None:
        return factor
    motor_dim = graph.motor.shape[1]
    if constraints.direction_penalties:
        safe = _motor_l1(graph)
        loss = np.zeros(len(factor))
        for key, p in constraints.direction_penalties.items():
            axis, sign = parse_direction(key, motor_dim)
            share = np.maximum(sign * graph.motor[:, axis], 0.0) / safe
            loss += p * share
        # section III-D: gamma * ((1 - p) s + (1 - s)) = gamma (1 - p s)
        factor *= np.clip(1.0 - loss, 0.0, 1.0)
    if constraints.avoid_nodes:
        avoid = np.zeros(graph.n_nodes, dtype=bool)
        avoid[[n for n in constraints.avoid_nodes if 0 <= n < graph.n_nodes]] = True
        factor[avoid[graph.indices]] = 0.0
    return factor


def _check_node(graph: SensorimotorGraph, node: int, what: str) -> int:
    node = int(node)
    if not 0 <= node < graph.n_nodes:
        raise NodeNotFound(f"{what} node {node} is not in the map (0..{graph.n_nodes - 1})")
    return node


def goal_activation(graph: SensorimotorGraph, goal: int, constraints: Constraints | None = None,
                    *, gamma: float = GAMMA) -> np.ndarray:
    """Exact fixed point of eq. 3 for goal significance 1 at ``goal``, shape (N,).

    With no effort this is Dijkstra on weights :math:`-\\log \\gamma_{ij}` over the
    reversed edges (activity flows from j back to i along i -> j), via
    ``scipy.sparse.csgraph``. With effort :math:`e > 0`, the update
    :math:`a \\mapsto \\max(\\gamma_{ij} a - e \\|mv_{ij}\\|, 0)` is still monotone
    and never increases activity, so a label-setting search (Dijkstra's, popping
    the highest activation first) is exact too.

    Raises
    ------
    NodeNotFound
        If ``goal`` is not a node.
    """
    goal = _check_node(graph, goal, "goal")
    return _fixed_point(graph, goal, constraints,
                        propagation_factors(graph, constraints, gamma=gamma))


def _effort_costs(graph: SensorimotorGraph, constraints: Constraints | None) -> np.ndarray | None:
    r""":math:`e \|mv_{ij}\|`, the activity each out-edge costs, shape (nnz,); None if
    :math:`e = 0`."""
    if constraints is None or constraints.effort == 0.0:
        return None
    costs: np.ndarray = constraints.effort * graph.motor_norm
    return costs


def _fixed_point(graph: SensorimotorGraph, goal: int, constraints: Constraints | None,
                 factor: np.ndarray) -> np.ndarray:
    """:func:`goal_activation` for precomputed propagation factors."""
    if constraints and goal in constraints.avoid_nodes:
        return np.zeros(graph.n_nodes)
    cost = _effort_costs(graph, constraints)
    if cost is None:
        keep = factor > 0
        kept = factor[keep]
        # Reversed graph: an edge j <- i of weight -log gamma_ij, > 0 since gamma_ij < 1
        # (scipy would read an explicit 0 as "no edge"); one factor has one weight.
        one = len(kept) > 0 and bool((kept == kept[0]).all())
        weight = -np.log(kept[:1] if one else kept)
        if len(weight) and (weight == weight[0]).all():
            indptr, indices, _ = _reversed_structure(graph, keep)
            dist = _uniform_distances(indptr, indices, goal, float(weight[0]))
        else:
            dist = dijkstra(_reversed_csr(graph, keep, weight), directed=True, indices=[goal])[0]
        return _activation(dist)
    return _activation_with_effort(graph, goal, factor, cost)


@dataclass(frozen=True)
class _Reversed:
    """A graph's out-edges in the order of its reversed CSR matrix (by target, then source),
    with that matrix's row pointers and column indices when every edge is kept."""

    order: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray


# Computed once per graph (a sort of every edge), not once per goal.
_REVERSED: weakref.WeakKeyDictionary[SensorimotorGraph, _Reversed] = weakref.WeakKeyDictionary()
_GRAPH_CACHE_LOCK = threading.Lock()


def _reversed(graph: SensorimotorGraph) -> _Reversed:
    with _GRAPH_CACHE_LOCK:
        found = _REVERSED.get(graph)
    if found is None:
        order = np.lexsort((graph.sources, graph.indices))
        indptr = np.zeros(graph.n_nodes + 1, dtype=np.int32)
        np.cumsum(np.bincount(graph.indices, minlength=graph.n_nodes), out=indptr[1:])
        found = _Reversed(order, indptr, graph.sources[order].astype(np.int32))
        with _GRAPH_CACHE_LOCK:
            _REVERSED[graph] = found
    return found


# The L1 norm of each out-edge's motor vector (1 where it is 0), once per graph: a penalised
# direction's share divides by it, and summing the rows of the (nnz, m) motors is slow.
_MOTOR_L1: weakref.WeakKeyDictionary[SensorimotorGraph, np.ndarray] = weakref.WeakKeyDictionary()


def _motor_l1(graph: SensorimotorGraph) -> np.ndarray:
    with _GRAPH_CACHE_LOCK:
        found = _MOTOR_L1.get(graph)
    if found is None:
        l1 = np.abs(graph.motor).sum(axis=1)
        found = np.where(l1 > 0, l1, 1.0)
        found.setflags(write=False)
        with _GRAPH_CACHE_LOCK:
            _MOTOR_L1[graph] = found
    return found


@dataclass(frozen=True)
class _Weights:
    """A graph's propagation factors without constraints, and their Dijkstra weights."""

    factor: np.ndarray  # propagation_factors(graph, gamma=gamma), in edge order
    reversed: np.ndarray  # -log of each, in the order of the reversed graph (_Reversed.order)


# A map with edge confidence has a factor per edge; its weights are the same for every query
# without direction penalties, so they are kept for the last few gammas of each graph.
_WEIGHTS: weakref.WeakKeyDictionary[SensorimotorGraph, dict[float, _Weights]] = (
    weakref.WeakKeyDictionary())
_WEIGHTS_PER_GRAPH = 2


def _reversed_weights(graph: SensorimotorGraph, factor: np.ndarray) -> np.ndarray:
    """``-np.log`` of each out-edge's factor in the order of the reversed graph; inf where the
    factor is 0 (an edge no search may take), as ``_fixed_point`` leaves such edges out."""
    in_order = factor[_reversed(graph).order]
    weight = np.full(len(in_order), math.inf)
    kept = in_order > 0
    weight[kept] = -np.log(in_order[kept])
    return weight


def _unconstrained_weights(graph: SensorimotorGraph, gamma: float) -> _Weights:
    with _GRAPH_CACHE_LOCK:
        kept = _WEIGHTS.get(graph)
        found = kept.pop(gamma, None) if kept is not None else None
        if kept is not None and found is not None:
            kept[gamma] = found  # the most recent last
    if found is None:
        factor = propagation_factors(graph, gamma=gamma)
        found = _Weights(factor, _reversed_weights(graph, factor))
        found.factor.setflags(write=False)
        found.reversed.setflags(write=False)
        with _GRAPH_CACHE_LOCK:
            kept = _WEIGHTS.setdefault(graph, {})
            kept.pop(gamma, None)
            kept[gamma] = found
            while len(kept) > _WEIGHTS_PER_GRAPH:
                del kept[next(iter(kept))]
    return found


def _reversed_structure(graph: SensorimotorGraph,
                        keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row pointers and column indices of the reversed graph of the kept out-edges (j <- i
    for i -> j; rows by target, columns by source), and the kept edges in that order."""
    rev = _reversed(graph)
    if keep.all():
        return rev.indptr, rev.indices, rev.order
    pos = rev.order[keep[rev.order]]
    indptr = np.zeros(graph.n_nodes + 1, dtype=np.int32)
    np.cumsum(np.bincount(graph.indices[pos], minlength=graph.n_nodes), out=indptr[1:])
    return indptr, graph.sources[pos].astype(np.int32), pos


def _reversed_csr(graph: SensorimotorGraph, keep: np.ndarray, weight: np.ndarray) -> csr_matrix:
    """The reversed graph with ``weight`` on each kept out-edge: the same matrix, entry for
    entry, as ``csr_matrix((weight, (graph.indices[keep], graph.sources[keep])))``, from the
    graph's cached order instead of a sort per call."""
    indptr, indices, pos = _reversed_structure(graph, keep)
    # weight holds the kept edges in edge order: edge e is at the count of kept edges before it
    data = weight[pos] if len(pos) == len(keep) else weight[(np.cumsum(keep) - 1)[pos]]
    return csr_matrix((data, indices, indptr), shape=(graph.n_nodes, graph.n_nodes))


def _uniform_distances(indptr: np.ndarray, indices: np.ndarray, goal: int,
                       weight: float) -> np.ndarray:
    """Dijkstra's distances to ``goal`` in a CSR graph whose every edge weighs ``weight``,
    bit for bit.

    With one weight the shortest paths are the fewest hops, and Dijkstra's distance of a
    node h hops away is the sum ``((w + w) + w) + ...`` of h weights, left to right: a
    breadth-first search and a table of those sums give every distance exactly.
    """
    hops = np.full(len(indptr) - 1, -1, dtype=np.int64)
    _breadth_first_hops(indptr, indices, goal, hops)
    sums = np.zeros(int(hops.max()) + 1)
    for h in range(1, len(sums)):
        sums[h] = sums[h - 1] + weight
    dist: np.ndarray = np.full(len(hops), np.inf)
    reached = hops >= 0
    dist[reached] = sums[hops[reached]]
    return dist


@numba.njit(cache=True)
def _first_best_edges(indptr, score, out):  # type: ignore[no-untyped-def]
    """``out[i]``: the first of node i's out-edges with the highest ``score`` (-1 if it has
    none): what a stable sort by source, then by score descending, puts first."""
    for i in range(indptr.shape[0] - 1):
        best_e = -1
        best = 0.0
        for e in range(indptr[i], indptr[i + 1]):
            if best_e < 0 or score[e] > best:
                best = score[e]
                best_e = e
        out[i] = best_e


@numba.njit(cache=True)
def _breadth_first_hops(indptr, indices, source, hops):  # type: ignore[no-untyped-def]
    """``hops[v]``: the fewest edges from ``source`` to v in a CSR graph (left -1 where
    unreachable; ``hops`` comes filled with -1)."""
    n = hops.shape[0]
    # a search until a node that is none (-1): every node reached
    _hops_until(indptr, indices, source, -1, np.zeros(n, dtype=np.bool_), hops,
                np.empty(n, dtype=np.int64))


def _activation_with_effort(graph: SensorimotorGraph, goal: int, factor: np.ndarray,
                            cost: np.ndarray) -> np.ndarray:
    r"""Label-setting search for the fixed point of eq. 3 with effort.

    Traversing edge :math:`ij` maps :math:`a_j` to
    :math:`f_{ij}(a_j) = \gamma_{ij} a_j - e \|mv_{ij}\|`. Every :math:`f_{ij}` is
    monotone (a higher :math:`a_j` never gives a lower :math:`a_i`) and never
    increases activity (:math:`f_{ij}(a) \le \gamma_{ij} a < a` for :math:`a > 0`,
    since :math:`\gamma_{ij} < 1` and the cost is :math:`\ge 0`), so the node of
    highest tentative activation can gain nothing from a node still below it:
    popping nodes highest first, each node's first pop is final, as in Dijkstra's
    algorithm. An edge with :math:`\|mv_{ij}\| = 0` costs no effort and is still
    fine: it keeps only :math:`\gamma_{ij} < 1` of the activity, so activity
    strictly decreases along it as well (label setting needs only
    :math:`f_{ij}(a) \le a`; the strict decrease is what keeps :func:`plan`'s walk
    from looping).
    """
    # Incoming edges of each node (CSR of the reversed graph).
    order = np.argsort(graph.indices, kind="stable")
    rev_src = graph.sources[order]
    rev_ptr = np.zeros(graph.n_nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(graph.indices, minlength=graph.n_nodes), out=rev_ptr[1:])
    act = np.zeros(graph.n_nodes)
    act[goal] = 1.0
    done = np.zeros(graph.n_nodes, dtype=bool)
    tie = count()
    heap = [(-1.0, next(tie), goal)]
    # Invariant: a node popped for the first time holds its final activation (every
    # f_ij is monotone and f_ij(a) < a, see above).
    while heap:
        neg, _, j = heapq.heappop(heap)
        if done[j]:
            continue
        done[j] = True
        for k in range(rev_ptr[j], rev_ptr[j + 1]):
            i = rev_src[k]
            # eq. 3 with effort: a_i = max_j (gamma_ij a_j - e ||mv_ij||); kept only if it
            # beats act[i] >= 0, which clips activity at 0
            a = factor[order[k]] * -neg - cost[order[k]]
            if a > act[i] and a >= MIN_ACTIVATION and not done[i]:
                act[i] = a
                heapq.heappush(heap, (-a, next(tie), i))
    return act


def propagate_activity(graph: SensorimotorGraph, goal: int, constraints: Constraints | None = None,
                       *, gamma: float = GAMMA, beta_a: float = 1.0, tol: float = 1e-12,
                       max_iter: int = 100_000) -> np.ndarray:
    r"""Iterate eq. 3 from zero activity until it saturates, shape (N,).

    Parameters
    ----------
    beta_a : float in (0, 1]
        :math:`\beta_a`, the propagation rate.
    tol : float
        Stop when no activation changes by more than ``tol`` in a sweep.
    max_iter : int
        Upper bound on sweeps (synchronous updates of all nodes).

    Raises
    ------
    NodeNotFound, ValueError
    """
    goal = _check_node(graph, goal, "goal")
    if not 0.0 < beta_a <= 1.0:
        raise ValueError(f"beta_a must be in (0, 1], got {beta_a!r}")
    factor = propagation_factors(graph, constraints, gamma=gamma)
    effort = _effort_costs(graph, constraints)
    cost: np.ndarray | float = 0.0 if effort is None else effort
    significance = np.zeros(graph.n_nodes)
    significance[goal] = 1.0
    if constraints and constraints.avoid_nodes:
        significance[[n for n in constraints.avoid_nodes if 0 <= n < graph.n_nodes]] = 0.0
    a = np.zeros(graph.n_nodes)
    src = graph.sources
    for _ in range(max_iter):
        best = np.zeros(graph.n_nodes)
        # max over j with exp_ij > 0 of gamma_ij a_j - e ||mv_ij|| (clipped at 0: no
        # negative activity)
        np.maximum.at(best, src, np.maximum(factor * a[graph.indices] - cost, 0.0))
        # eq. 3: a_i <- a_i + beta_a (max{a_i(g), max_j gamma_ij a_j - e ||mv_ij||} - a_i)
        new = a + beta_a * (np.maximum(significance, best) - a)
        if np.max(np.abs(new - a)) <= tol:
            return new
        a = new
    return a


def reachable_from(graph: SensorimotorGraph, start: int) -> np.ndarray:
    """Boolean mask of nodes reachable from ``start`` along traversable edges."""
    if 0 <= start < graph.n_nodes:  # a compiled breadth-first search (no Python per edge)
        hops = np.full(graph.n_nodes, -1, dtype=np.int64)
        _breadth_first_hops(graph.indptr, graph.indices, int(start), hops)
        reached: np.ndarray = hops >= 0
        return reached
    seen = np.zeros(graph.n_nodes, dtype=bool)
    seen[start] = True
    stack = [start]
    while stack:
        i = stack.pop()
        for j in graph.indices[graph.out_edges(i)]:
            if not seen[j]:
                seen[j] = True
                stack.append(int(j))
    return seen


def no_path(graph: SensorimotorGraph, start: int, goal: int,
            constraints: Constraints | None = None, *, gamma: float = GAMMA) -> NoPath:
    """The :class:`NoPath` for a start that has no activation toward ``goal``.

    Its ``reason`` is ``"constraints"`` if the start is avoided, or the map has a path and
    there are constraints; else ``"map"``: the map has no path, or (with no constraints) its
    every path is so dear that the start's activation falls below ``MIN_ACTIVATION`` (more
    than 708 nats at ``gamma``). With constraints on a map whose paths are all that dear, the
    reason is ``"constraints"`` too: telling the two apart would take a search of the whole
    map without them, on a path the service answers at once (an /act that fails).
    """
    if constraints and start in constraints.avoid_nodes:
        return NoPath(f"start node {start} is one of the avoided nodes", "constraints")
    if not reachable_from(graph, start)[goal]:
        return NoPath(f"the map has no path from node {start} to node {goal}", "map")
    if _unconstrained(constraints):  # a path exists, and nothing but its cost cuts it
        return NoPath(f"node {goal} is more than {-math.log(MIN_ACTIVATION):.0f} nats from "
                      f"node {start} at gamma {gamma:g} (the activation underflows)", "map")
    return NoPath(f"the constraints cut node {goal} off from node {start}", "constraints")


def _unconstrained(constraints: Constraints | None) -> bool:
    """Whether ``constraints`` change no plan: none, or no penalty, avoided node or effort."""
    return constraints is None or (not any(constraints.direction_penalties.values())
                                   and not constraints.avoid_nodes and constraints.effort == 0)


@dataclass(frozen=True, eq=False)
class GoalField:
    r"""Everything a plan toward one goal needs, computed once per goal and constraints.

    Attributes
    ----------
    goal : int
    activation : ndarray, shape (N,)
        The fixed point of eq. 3 (:func:`goal_activation`).
    next_edge : ndarray of int64, shape (N,)
        For each node, the out-edge (position in ``graph.indices``) maximising
        :math:`\gamma_{ij} a_j - e \|mv_{ij}\|`, the term that set :math:`a_i` in
        eq. 3 (the first such edge on a tie); -1 at the goal and where the
        activation is 0.
    next_node : ndarray of int64, shape (N,)
        The target of ``next_edge`` (-1 where it is -1).
    """

    goal: int
    activation: np.ndarray
    next_edge: np.ndarray
    next_node: np.ndarray

    def __post_init__(self) -> None:
        self.activation.setflags(write=False)
        self.next_edge.setflags(write=False)
        self.next_node.setflags(write=False)

    @cached_property
    def walk(self) -> tuple[list[int], list[int]]:
        """``next_edge`` and ``next_node`` as lists: a plan walks them hop by hop, and
        indexing a list is several times faster than indexing an array element."""
        return self.next_edge.tolist(), self.next_node.tolist()


def goal_field(graph: SensorimotorGraph, goal: int, constraints: Constraints | None = None,
               *, gamma: float = GAMMA) -> GoalField:
    """The goal activation and every node's best out-edge toward ``goal``.

    Raises
    ------
    NodeNotFound
        If ``goal`` is not a node.
    """
    goal = _check_node(graph, goal, "goal")
    factor = propagation_factors(graph, constraints, gamma=gamma)
    a = _fixed_point(graph, goal, constraints, factor)
    return _field_from(graph, goal, a, factor, _effort_costs(graph, constraints))


def plan(graph: SensorimotorGraph, start: int, goal: int, constraints: Constraints | None = None,
         *, gamma: float = GAMMA, field: GoalField | None = None) -> Plan:
    r"""Plan from ``start`` to ``goal``: follow the edge of highest propagated activity.

    From each node the plan takes the out-edge maximising
    :math:`\gamma_{ij} a_j - e \|mv_{ij}\|` (the term that set :math:`a_i` in
    eq. 3), so the path realises the start's activation exactly.

    Parameters
    ----------
    field : GoalField, optional
        A precomputed :func:`goal_field` for this goal, constraints and gamma
        (planning many starts toward one goal then costs a walk per plan).

    Notes
    -----
    Without a ``field`` the search from the goal stops once the start's activation is
    final, and the walk reads only the nodes settled by then (every other out-neighbour
    provably offers less than the best edge, a check made at every hop); where that check
    cannot vouch for a hop, the whole :func:`goal_field` is computed. The plan is the same,
    float for float, as with the goal field.

    Raises
    ------
    NodeNotFound
        If start or goal is not a node.
    NoPath
        If the goal has no activation at the start; ``reason`` says whether the
        map or the constraints cut it off.
    """
    start = _check_node(graph, start, "start")
    goal = _check_node(graph, goal, "goal")
    constraints = constraints or Constraints()
    if start in constraints.avoid_nodes:
        raise no_path(graph, start, goal, constraints, gamma=gamma)
    if field is None:
        found = _plan_by_search(graph, start, goal, constraints, gamma)
        if found is not None:
            return found
        field = goal_field(graph, goal, constraints, gamma=gamma)
    elif field.goal != goal:
        raise ValueError(f"the field is toward node {field.goal}, not {goal}")
    a = field.activation
    if not a[start] > 0:
        raise no_path(graph, start, goal, constraints, gamma=gamma)
    next_edge, next_node = field.walk
    nodes, edges = [start], []
    i = start
    # Invariant: a strictly increases along the path (a_i = gamma_ij a_j - e ||mv_ij|| < a_j),
    # so the walk visits no node twice and ends at the goal within N hops.
    while i != goal:
        k = next_edge[i]
        i = next_node[i]
        nodes.append(i)
        edges.append(k)
        if len(nodes) > graph.n_nodes:  # pragma: no cover - guarded by the invariant
            raise RuntimeError("plan did not converge; activation is not a fixed point")
    act = float(a[start])
    return Plan(nodes=nodes, motors=graph.motor[edges], activation=act, cost=-math.log(act),
                length=float(graph.motor_norm[edges].sum()))


# ---------------------------------------------------------------- one plan, a partial search
# A plan reads the activation of the nodes on its path and of their out-neighbours only. The
# search from the goal settles nodes best first (highest activation, i.e. shortest distance
# first), so it can stop once the start is settled: every node on the walk is then settled
# (activation rises along the walk, so each is settled before the start), with the very value
# the whole field gives it. A neighbour j not settled yet has a final activation at most the
# search's frontier value a_f <= a_start <= a_i, so its edge offers gamma_ij a_j (- effort) at
# most gamma_ij a_f < a_i, while the edge that set a_i offers a_i itself (up to rounding):
# it cannot be the best edge. The walk checks this bound on every such edge, in floats
# (`_walk_settled`); where it does not hold (only if gamma_ij rounds to 1, or activations
# underflow), the plan is made from the whole field instead.

# The compiled searches and walk release the GIL (nogil), so that a plan computed in a
# service's threadpool does not hold up its event loop or the other threads.

#: Relative margin on the frontier activation exp(-d_f) of a search without effort: the exp
#: of a larger distance is at most exp(-d_f) (1 + a few units in the last place).
_FRONTIER_MARGIN = 1e-9


@numba.njit(cache=True, nogil=True)
def _hops_until(indptr, indices, goal, start, blocked, hops, queue):  # type: ignore[no-untyped-def]
    """Breadth-first search from ``goal`` in a CSR graph, expanding no ``blocked`` node, until
    every node as few hops from the goal as ``start`` is found (all of them, if the start is
    never found). ``hops`` comes filled with -1; returns how many nodes were found
    (``queue[:found]``, fewest hops first)."""
    hops[goal] = 0
    queue[0] = goal
    head, tail = 0, 1
    # the level whose expansion ends the search: one below the start's (-1: the goal is it)
    last = -1 if start == goal else hops.shape[0]
    while head < tail:
        u = queue[head]
        if hops[u] > last:
            break
        head += 1
        if blocked[u]:
            continue
        for k in range(indptr[u], indptr[u + 1]):
            v = indices[k]
            if hops[v] < 0:
                hops[v] = hops[u] + 1
                queue[tail] = v
                tail += 1
                if v == start:
                    last = hops[u]
    return tail


# The searches below keep their frontier in an indexed binary min-heap: ``keys[:size]`` and
# ``nodes[:size]`` in heap order, ``where[v]`` the position of node v in it (-1 before it is
# pushed, -2 once popped), so that a node whose key falls moves up instead of being pushed again.


@numba.njit(cache=True, nogil=True)
def _heap_put(keys, nodes, where, i, key, node):  # type: ignore[no-untyped-def]
    """Place ``node`` with ``key`` at position ``i`` of the heap."""
    keys[i] = key
    nodes[i] = node
    where[node] = i


@numba.njit(cache=True, nogil=True)
def _heap_set(keys, nodes, where, size, key, node):  # type: ignore[no-untyped-def]
    """Push ``node`` with ``key``, or lower its key to ``key``; returns the new size."""
    i = where[node]
    if i < 0:
        i = size
        size += 1
    while i > 0:  # up while the parent's key is larger
        parent = (i - 1) // 2
        if keys[parent] <= key:
            break
        _heap_put(keys, nodes, where, i, keys[parent], nodes[parent])
        i = parent
    _heap_put(keys, nodes, where, i, key, node)
    return size


@numba.njit(cache=True, nogil=True)
def _heap_pop(keys, nodes, where, size):  # type: ignore[no-untyped-def]
    """Remove the node of least key; returns the key, the node and the new size."""
    key, node = keys[0], nodes[0]
    where[node] = -2
    size -= 1
    if size == 0:
        return key, node, size
    last_key, last_node = keys[size], nodes[size]
    i = 0
    while 2 * i + 1 < size:  # the last node down from the root while a child's key is less
        child = 2 * i + 1
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= last_key:
            break
        _heap_put(keys, nodes, where, i, keys[child], nodes[child])
        i = child
    _heap_put(keys, nodes, where, i, last_key, last_node)
    return key, node, size


@numba.njit(cache=True, nogil=True)
def _distances_until(indptr, indices, weight, blocked, goal, start, dist, settled, found,  # type: ignore[no-untyped-def]
                     keys, nodes, where):
    """Dijkstra's search from ``goal`` in the reversed graph (row j: the sources i of the
    out-edges i -> j), on ``weight`` per position of it (inf: an edge not kept), expanding no
    ``blocked`` node, until ``start`` is settled. ``dist`` comes filled with inf; each node
    is relaxed as scipy relaxes it (``d_u + w < d_v``), so a settled distance is scipy's
    float. Returns how many nodes were settled (``found[:count]``) and the least key left (a
    lower bound on every other node's distance; inf if none is left)."""
    dist[goal] = 0.0
    size = _heap_set(keys, nodes, where, 0, 0.0, goal)
    count = 0
    while size > 0:
        # Invariant: a popped node's distance is final (weights >= 0, and d + w >= d in
        # floats too), so it is never pushed again.
        d, u, size = _heap_pop(keys, nodes, where, size)
        settled[u] = True
        found[count] = u
        count += 1
        if u == start:
            break
        if blocked[u]:
            continue
        for k in range(indptr[u], indptr[u + 1]):
            w = weight[k]
            if w == math.inf:
                continue
            v = indices[k]
            nd = d + w
            if nd < dist[v]:
                dist[v] = nd
                size = _heap_set(keys, nodes, where, size, nd, v)
    return count, keys[0] if size > 0 else math.inf


@numba.njit(cache=True, nogil=True)
def _effort_until(indptr, indices, order, factor, effort, norm, goal, start, act, settled,  # type: ignore[no-untyped-def]
                  keys, nodes, where):
    """:func:`_activation_with_effort`'s label-setting search, compiled, until ``start`` is
    settled (the same floats: :math:`a_i = \\gamma_{ij} a_j - e \\|mv_{ij}\\|` at each
    relaxation; the heap's keys are -a). Returns the highest tentative activation left (an
    upper bound on every node not settled; 0 if none is left)."""
    act[goal] = 1.0
    size = _heap_set(keys, nodes, where, 0, -1.0, goal)
    while size > 0:
        neg, j, size = _heap_pop(keys, nodes, where, size)
        settled[j] = True
        if j == start:
            break
        for k in range(indptr[j], indptr[j + 1]):
            i = indices[k]
            e = order[k]
            a = factor[e] * -neg - effort * norm[e]
            if a > act[i] and not settled[i]:
                act[i] = a
                size = _heap_set(keys, nodes, where, size, -a, i)
    return -keys[0] if size > 0 else 0.0


@numba.njit(cache=True, nogil=True)
def _walk_settled(indptr, indices, factor, gamma, blocked, effort, norm, act, settled,  # type: ignore[no-untyped-def]
                  bound, start, goal, edges):
    """:func:`plan`'s walk from ``start`` on the settled part of a field: at each node the
    first out-edge of highest :math:`\\gamma_{ij} a_j - e \\|mv_{ij}\\|` (``factor[e]``, or
    ``gamma`` when ``factor`` is empty; 0 into a ``blocked`` node). An edge into a node
    not settled offers at most the same term with ``bound`` for :math:`a_j`; the walk vouches
    for a hop only if every such edge offers less than the best settled one. Fills
    ``edges[:hops]``; returns the hops, or -1 where it cannot vouch for one."""
    uniform = factor.shape[0] == 0
    i = start
    h = 0
    while i != goal:
        best_e = -1
        best = 0.0
        reach = -math.inf  # the most an edge into a node not settled may offer
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            f = 0.0 if blocked[j] else (gamma if uniform else factor[e])
            if settled[j]:
                score = f * act[j] - effort * norm[e]
                if best_e < 0 or score > best:
                    best = score
                    best_e = e
            else:
                reach = max(reach, f * bound - effort * norm[e])
        if best_e < 0 or not reach < best or h >= edges.shape[0]:
            return -1
        edges[h] = best_e
        h += 1
        i = indices[best_e]
    return h


def _heap(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An empty indexed heap of at most ``n`` nodes: keys, nodes, where."""
    return np.empty(n), np.empty(n, dtype=np.int64), np.full(n, -1, dtype=np.int64)


def _plan_by_search(graph: SensorimotorGraph, start: int, goal: int, constraints: Constraints,
                    gamma: float) -> Plan | None:
    """:func:`plan` without a field, from a search from the goal that stops once the start is
    settled (see above); None where the walk cannot vouch for a hop.

    Raises
    ------
    ValueError
        As :func:`propagation_factors`.
    NoPath
        As :func:`plan` (the start is not avoided: the caller checked).
    """
    n = graph.n_nodes
    effort = constraints.effort
    blocked = np.zeros(n, dtype=np.bool_)
    weights = None
    uniform = False
    if constraints.direction_penalties or effort > 0:
        factor = propagation_factors(graph, constraints, gamma=gamma)
    else:
        # The factors are gamma (breadth-first) or the graph's own, kept per gamma; an avoided
        # node only cuts the edges into it: the search expands none, and the walk gives the
        # edges into one the factor 0, as propagation_factors does.
        _check_gamma(gamma)
        blocked[[v for v in constraints.avoid_nodes if 0 <= v < n]] = True
        uniform = graph.confidence is None
        if uniform:
            factor = np.empty(0)
        else:
            weights = _unconstrained_weights(graph, float(gamma))
            factor = weights.factor
    if goal in constraints.avoid_nodes:  # _fixed_point's activation is then 0 everywhere
        raise no_path(graph, start, goal, constraints, gamma=gamma)
    rev = _reversed(graph)
    settled = np.zeros(n, dtype=np.bool_)
    act = np.zeros(n)
    if uniform:
        # as _uniform_distances: the distance of a node h hops away is the sum of h weights
        # -log gamma, left to right, the weight as -np.log gives it on the factors' array
        hops = np.full(n, -1, dtype=np.int64)
        queue = np.empty(n, dtype=np.int64)
        found = queue[:_hops_until(rev.indptr, rev.indices, goal, start, blocked, hops, queue)]
        if hops[start] < 0:
            raise no_path(graph, start, goal, constraints, gamma=gamma)
        step = float(-np.log(np.full(1, float(gamma)))[0])
        sums = np.zeros(int(hops[start]) + 2)
        for h in range(1, len(sums)):
            sums[h] = sums[h - 1] + step
        settled[found] = True
        act[found] = np.exp(-sums[hops[found]])
        # every node not found is more than the start's hops away: at least sums[-1]
        frontier = sums[-1]
    elif effort == 0.0:
        weight = weights.reversed if weights is not None else _reversed_weights(graph, factor)
        dist = np.full(n, math.inf)
        order_found = np.empty(n, dtype=np.int64)
        count, frontier = _distances_until(rev.indptr, rev.indices, weight, blocked, goal,
                                           start, dist, settled, order_found, *_heap(n))
        found = order_found[:count]
        act[found] = np.exp(-dist[found])
    else:
        bound = _effort_until(rev.indptr, rev.indices, rev.order, factor, effort,
                              graph.motor_norm, goal, start, act, settled, *_heap(n))
    if effort == 0.0:
        # a_j = exp(-d_j) <= exp(-frontier) for every node not settled (exp is accurate to
        # an ulp or two, well within the margin)
        bound = float(np.exp(-np.full(1, frontier))[0]) * (1.0 + _FRONTIER_MARGIN)
    a_start = float(act[start])
    if not a_start >= MIN_ACTIVATION:  # as the whole field, where it is 0
        raise no_path(graph, start, goal, constraints, gamma=gamma)
    edges = np.empty(n, dtype=np.int64)
    h = _walk_settled(graph.indptr, graph.indices, factor, float(gamma), blocked, effort,
                      graph.motor_norm, act, settled, bound, start, goal, edges)
    if h < 0:
        return None
    edges = edges[:h]
    nodes = [start, *graph.indices[edges].tolist()]
    return Plan(nodes=nodes, motors=graph.motor[edges], activation=a_start,
                cost=-math.log(a_start), length=float(graph.motor_norm[edges].sum()))


# ---------------------------------------------------------------- many plans at once
# A table of plans (every source toward every target) needs one goal field per target, and
# a plan from every source is then a walk along that field: the functions below compute the
# fields in one batch and summarise the walks, giving exactly what plan() would (the same
# activation, the same path, the same floating-point sums).


def _field_from(graph: SensorimotorGraph, goal: int, a: np.ndarray, factor: np.ndarray,
                cost: np.ndarray | None) -> GoalField:
    """The :class:`GoalField` of activation ``a``, as :func:`goal_field` makes it."""
    # the term of eq. 3 each out-edge offers its source: gamma_ij a_j - e ||mv_ij||
    score = factor * a[graph.indices] - (0.0 if cost is None else cost)
    # Each node's best out-edge: the first of its CSR segment with the segment's highest
    # score (what a stable sort by source, then by score descending, puts first).
    next_edge = np.empty(graph.n_nodes, dtype=np.int64)
    _first_best_edges(graph.indptr, score, next_edge)
    next_edge[~(a > 0)] = -1
    next_edge[goal] = -1
    next_node = np.full(graph.n_nodes, -1, dtype=np.int64)
    has_next = next_edge >= 0
    next_node[has_next] = graph.indices[next_edge[has_next]]
    return GoalField(goal=goal, activation=a, next_edge=next_edge, next_node=next_node)


def goal_fields(graph: SensorimotorGraph, goals: list[int] | np.ndarray,
                constraints: Constraints | None = None, *,
                gamma: float = GAMMA) -> list[GoalField]:
    """:func:`goal_field` toward each of ``goals``, computed together.

    Equal to ``[goal_field(graph, g, constraints, gamma=gamma) for g in goals]``, array
    for array and bit for bit, with the propagation factors computed once and one field per
    distinct goal (a goal listed twice gets the same field).

    Raises
    ------
    NodeNotFound
        If a goal is not a node.
    """
    goals = [_check_node(graph, g, "goal") for g in goals]
    factor = propagation_factors(graph, constraints, gamma=gamma)
    cost = _effort_costs(graph, constraints)
    fields: dict[int, GoalField] = {}
    for g in goals:
        if g not in fields:
            fields[g] = _field_from(graph, g, _fixed_point(graph, g, constraints, factor),
                                    factor, cost)
    return [fields[g] for g in goals]


@numba.njit(cache=True)
def _block_sum(a, lo, n):  # type: ignore[no-untyped-def]
    """numpy's sum of a block of at most 128 values: in order below 8, else in eight
    interleaved partial sums, added pairwise, then the rest in order."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True)
def _pairwise_sum(a, lo, n):  # type: ignore[no-untyped-def]
    """``a[lo:lo + n].sum()`` as numpy adds a contiguous float64 array, so that a walk's
    length is the very float :func:`plan` gets from ``ndarray.sum``: blocks of at most 128
    (:func:`_block_sum`), a longer run split in two at a multiple of 8 below its half and the
    halves' sums added. The recursion runs on an explicit stack (numba's cache cannot hold a
    recursive function)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    # frames: start, count, phase (0: left half next, 1: right half next, 2: add), left sum
    starts = np.empty(64, dtype=np.int64)
    counts = np.empty(64, dtype=np.int64)
    phases = np.empty(64, dtype=np.int64)
    lefts = np.empty(64)
    starts[0], counts[0], phases[0] = lo, n, 0
    top = 1
    ret = 0.0
    while top > 0:
        f = top - 1
        m = counts[f]
        if m <= 128:
            ret = _block_sum(a, starts[f], m)
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        if phases[f] == 0:
            phases[f] = 1
            starts[top], counts[top], phases[top] = starts[f], half, 0
            top += 1
        elif phases[f] == 1:
            lefts[f] = ret
            phases[f] = 2
            starts[top], counts[top], phases[top] = starts[f] + half, m - half, 0
            top += 1
        else:
            ret = lefts[f] + ret
            top -= 1
    return ret


@numba.njit(cache=True)
def _walk_field(next_edge, next_node, norm, activation, goal, sources, blocked,  # type: ignore[no-untyped-def]
                cost, length, hops, buf):
    """Walk the field's best edges from each source to the goal, as :func:`plan` does:
    -log of the start's activation, the pairwise sum of the hops' motor norms, the hops
    (inf, inf, -1 where plan() finds no path; hops -2 if a walk breaks off, a bug)."""
    for k in range(sources.shape[0]):
        s = sources[k]
        a = activation[s]
        cost[k] = math.inf
        length[k] = math.inf
        hops[k] = -1
        if blocked[s] or not a > 0:
            continue
        i = s
        h = 0
        while i != goal:
            e = next_edge[i]
            if e < 0 or h >= buf.shape[0]:
                h = -2
                break
            buf[h] = norm[e]
            h += 1
            i = next_node[i]
        if h == -2:
            hops[k] = -2
            continue
        cost[k] = -math.log(a)
        length[k] = _pairwise_sum(buf, 0, h)
        hops[k] = h


@dataclass(frozen=True, eq=False)
class FieldPaths:
    """The plans from many starts toward one goal, summarised.

    Attributes
    ----------
    sources : ndarray of int64, shape (S,)
    cost, length : ndarray, shape (S,)
        :attr:`Plan.cost` and :attr:`Plan.length` of each source's plan; inf where
        :func:`plan` raises :class:`NoPath`.
    hops : ndarray of int64, shape (S,)
        :attr:`Plan.hops`; -1 where there is no plan.
    """

    sources: np.ndarray
    cost: np.ndarray
    length: np.ndarray
    hops: np.ndarray


def field_paths(graph: SensorimotorGraph, field: GoalField,
                sources: list[int] | np.ndarray | None = None,
                constraints: Constraints | None = None) -> FieldPaths:
    r"""Cost, length and hops of :func:`plan`'s plan from each source, from one goal field.

    For every source :math:`s` the plan follows the field's best edges from :math:`s` to the
    goal; its cost is :math:`-\log a_s` and its length the sum of the traversed motor
    vectors' norms :math:`\sum \|mv_{ij}\|` (added in numpy's order, so both equal
    ``plan(graph, s, field.goal, constraints, field=field)``'s to the last bit). A start
    in ``constraints.avoid_nodes``, or one without activation, has no plan (inf, inf, -1).

    Parameters
    ----------
    field : GoalField
        :func:`goal_field` (or :func:`goal_fields`) toward the goal, under ``constraints``.
    sources : sequence of int, optional
        The starts; every node by default.

    Raises
    ------
    NodeNotFound
        If a source is not a node.
    """
    if sources is None:
        src = np.arange(graph.n_nodes, dtype=np.int64)
    else:
        src = np.asarray(sources, dtype=np.int64).reshape(-1)
        outside = (src < 0) | (src >= graph.n_nodes)
        if outside.any():
            _check_node(graph, int(src[outside][0]), "start")
    blocked = np.zeros(graph.n_nodes, dtype=np.bool_)
    if constraints and constraints.avoid_nodes:
        blocked[[n for n in constraints.avoid_nodes if 0 <= n < graph.n_nodes]] = True
    cost = np.empty(len(src))
    length = np.empty(len(src))
    hops = np.empty(len(src), dtype=np.int64)
    # a plan visits no node twice (see plan), so it has fewer hops than the map has nodes
    buf = np.empty(max(graph.n_nodes, 1))
    _walk_field(field.next_edge, field.next_node, graph.motor_norm, field.activation,
                field.goal, src, blocked, cost, length, hops, buf)
    if (hops == -2).any():  # pragma: no cover - guarded by plan's invariant
        raise RuntimeError("a walk did not reach the goal; the field is not a fixed point")
    return FieldPaths(sources=src, cost=cost, length=length, hops=hops)


# ---------------------------------------------------------------- reachable sets
# The nodes within a cost (or a length) of a start: every node v whose plan from the start,
# plan(graph, start, v), costs at most that. Each such plan needs v's own goal field; a cheap
# forward search from the start first bounds which nodes can be in the set.

#: Relative slack of a lower bound against the exact value it bounds: the two add the same
#: terms in different orders (a few units in the last place apart, far below 1e-9).
#: Public so that a caller counting the candidates of :func:`reachable_within` filters alike.
SLACK = 1e-9


def plan_lower_bounds(graph: SensorimotorGraph, start: int,
                      constraints: Constraints | None = None, *,
                      gamma: float = GAMMA) -> tuple[np.ndarray, np.ndarray]:
    r"""Lower bounds on the cost and the length of :func:`plan`'s plan from ``start`` to
    every node, shapes (N,) and (N,).

    The cost bound is the shortest path from ``start`` on weights
    :math:`-\log \gamma_{ij}` (Dijkstra forward from the start): the plan's cost itself when
    there is no effort (up to the order in which the floating-point sum is added), and below
    it with effort, which only lowers activation. The length bound is the shortest path on
    weights :math:`\|mv_{ij}\|`: the plan's path is one of the paths it minimises over. Both
    use only edges the constraints leave traversable; inf where there is none (everywhere but
    at the start if the start is avoided, and there too).

    Raises
    ------
    NodeNotFound
        If ``start`` is not a node.
    """
    start = _check_node(graph, start, "start")
    n = graph.n_nodes
    if constraints and start in constraints.avoid_nodes:
        return np.full(n, math.inf), np.full(n, math.inf)
    factor = propagation_factors(graph, constraints, gamma=gamma)
    keep = factor > 0
    src, dst = graph.sources[keep], graph.indices[keep]
    fwd = csr_matrix((-np.log(factor[keep]), (src, dst)), shape=(n, n))
    cost = dijkstra(fwd, directed=True, indices=[start])[0]
    # scipy reads an explicit 0 as no edge: a motionless edge weighs the least positive float
    norm = np.maximum(graph.motor_norm[keep], np.finfo(np.float64).smallest_subnormal)
    length = dijkstra(csr_matrix((norm, (src, dst)), shape=(n, n)), directed=True,
                      indices=[start])[0]
    return cost, length


@numba.njit(cache=True)
def _walk_scores(indptr, indices, factor, effort, norm, activation, start, goal,  # type: ignore[no-untyped-def]
                 buf):
    """:func:`plan`'s walk from ``start`` on an activation alone: at each node the first
    out-edge of highest :math:`\\gamma_{ij} a_j - e \\|mv_{ij}\\|` (:func:`goal_field`'s best
    edge); returns the hops (-1 if the walk breaks off) and the pairwise sum of the norms."""
    i = start
    h = 0
    while i != goal:
        best_e = -1
        best = 0.0
        for e in range(indptr[i], indptr[i + 1]):
            score = factor[e] * activation[indices[e]] - effort[e]
            if best_e < 0 or score > best:
                best = score
                best_e = e
        if best_e < 0 or h >= buf.shape[0]:
            return -1, math.inf
        buf[h] = norm[best_e]
        h += 1
        i = indices[best_e]
    return h, _pairwise_sum(buf, 0, h)


@dataclass(frozen=True, eq=False)
class Reachable:
    """The nodes within a bound of a start, cheapest first (then by node id).

    Attributes
    ----------
    start : int
    nodes : ndarray of int64, shape (K,)
    cost, length : ndarray, shape (K,)
        ``plan(graph, start, node).cost`` and ``.length`` for each node.
    hops : ndarray of int64, shape (K,)
    """

    start: int
    nodes: np.ndarray
    cost: np.ndarray
    length: np.ndarray
    hops: np.ndarray


def reachable_within(graph: SensorimotorGraph, start: int,
                     constraints: Constraints | None = None, *, gamma: float = GAMMA,
                     max_cost: float | None = None, max_length: float | None = None,
                     bounds: tuple[np.ndarray, np.ndarray] | None = None) -> Reachable:
    r"""Every node whose plan from ``start`` costs at most ``max_cost`` (or is at most
    ``max_length`` long), with that plan's cost, length and hops.

    Node :math:`v` is in the set if ``plan(graph, start, v, constraints, gamma=gamma)``
    exists and its ``cost`` :math:`= -\log a_{start}` toward :math:`v` is
    :math:`\le` ``max_cost`` (or its ``length``, the sum of the norms of the motor vectors
    along the planned path, :math:`\le` ``max_length``; the planned path is the cheapest
    one, not the shortest, so this is the length the plan walks). The start is in it at
    cost 0. The values equal plan()'s to the last bit: for each candidate (a node whose
    :func:`plan_lower_bounds` are within the bound) the fixed point of eq. 3 toward it is
    computed as :func:`goal_field` computes it (without effort, only out to the start's
    distance, which holds every node the plan's walk reads) and walked as plan() walks it.

    Parameters
    ----------
    max_cost, max_length : float
        Exactly one, >= 0.
    bounds : pair of ndarray, optional
        :func:`plan_lower_bounds` for this start, constraints and gamma, if computed already.

    Raises
    ------
    NodeNotFound
        If ``start`` is not a node.
    ValueError
        Unless exactly one bound is given, and it is a number >= 0 (inf is fine).
    """
    if (max_cost is None) == (max_length is None):
        raise ValueError("give exactly one of max_cost and max_length")
    bound = float(max_cost if max_cost is not None else max_length)  # type: ignore[arg-type]
    if not bound >= 0:
        raise ValueError(f"the bound must be a number >= 0, got {bound!r}")
    start = _check_node(graph, start, "start")
    constraints = constraints or Constraints()
    lower_cost, lower_length = bounds or plan_lower_bounds(graph, start, constraints,
                                                           gamma=gamma)
    lower = lower_cost if max_cost is not None else lower_length
    candidates = np.flatnonzero(np.isfinite(lower_cost) & (lower <= bound * (1 + SLACK)))
    if start in constraints.avoid_nodes:
        candidates = candidates[:0]
    factor = propagation_factors(graph, constraints, gamma=gamma)
    effort = _effort_costs(graph, constraints)
    keep = factor > 0
    rev = _reversed_csr(graph, keep, -np.log(factor[keep])) if effort is None else None
    no_effort = np.zeros(len(factor))
    buf = np.empty(max(graph.n_nodes, 1))
    cost = np.full(len(candidates), math.inf)
    length = np.full(len(candidates), math.inf)
    hops = np.full(len(candidates), -1, dtype=np.int64)
    for k, v in enumerate(candidates.tolist()):
        if rev is not None:
            # the walk from the start reads only nodes nearer to v than the start is
            reach = lower_cost[v] * (1 + SLACK) + 1e-12
            a = _activation(dijkstra(rev, directed=True, indices=[v], limit=reach)[0])
        else:
            assert effort is not None
            a = _activation_with_effort(graph, v, factor, effort)
        if not a[start] > 0:
            continue
        h, walked = _walk_scores(graph.indptr, graph.indices, factor,
                                 no_effort if effort is None else effort, graph.motor_norm,
                                 a, start, v, buf)
        if h < 0:  # pragma: no cover - guarded by plan's invariant
            raise RuntimeError("a walk did not reach its goal; the field is not a fixed point")
        cost[k], length[k], hops[k] = -math.log(float(a[start])), walked, h
    within = np.isfinite(cost) & ((cost if max_cost is not None else length) <= bound)
    order = np.lexsort((candidates[within], cost[within]))
    return Reachable(start=start, nodes=candidates[within][order], cost=cost[within][order],
                     length=length[within][order], hops=hops[within][order])
