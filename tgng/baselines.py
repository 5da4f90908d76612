r"""Baselines for TGNG: maps whose edges do not come from temporal succession (issue 8, item 8).

Three learners, each with the interface of :class:`tgng.learner.TGNG` (parameters stored by
``__init__``, :meth:`partial_fit` on the stream ``(sensors, motors, resets)``, learned state
ending in ``_``, :meth:`graph` giving a :class:`tgng.graph.SensorimotorGraph`), so that
:func:`tgng.evaluation.run_seed` (``model=``) learns them from the same exploration and scores
them with the same planner (eq. 3), the same closed-loop controller and the same 72 pairs:

* :class:`GNG`: Fritzke's growing neural gas (the paper's Fig. 1), edges from *sensory*
  proximity (competitive Hebbian learning: winner and second-nearest node).
* :class:`SensoryTGNG`: TGNG's node growth (eq. 1 and the threshold
  :math:`\theta_\epsilon`, nodes at the input, never moved) with GNG's sensory edges in place
  of the edge between successive winners: TGNG without temporal linking.
* :class:`GridMap`: a tabular map, the sensor space cut into cubes of side
  :math:`\theta_\epsilon`; the cells visited are the nodes, and successive cells are linked.

Motor vectors. The planner needs a motor vector :math:`mv_{ij}` and an experience
:math:`exp_{ij}` per direction of an edge. In all three, whenever the first winner changes from
node :math:`i` (the previous step's) to node :math:`j`, the motor :math:`mv` that led there is
averaged into :math:`mv_{ij}` by eq. 2 (moyenne adaptive modifiée, ``frac`` = 1, rate
:math:`\beta_m`) and :math:`exp_{ij}` grows by one, **if the map has an edge between i and j**.
A sensory map (GNG, SensoryTGNG) only has the edges its sensory rule made, so a change of winner
between two nodes it did not link (a jump past a node, a teleporter) is not recorded, and an edge
never traversed in a direction has :math:`exp_{ij}` = 0 and is not traversable that way: the
planner sees only the edges the sensory rule made *and* the robot walked. The experience and
motor vector live on the edge: when GNG's ageing removes an edge, they go with it. The grid map
makes the edge at the transition (it is temporal by construction), as TGNG does.
"""

from __future__ import annotations

import inspect
import math
from typing import Any, Self

import numba
import numpy as np
from numpy.typing import ArrayLike

from tgng._tgng_kernel import mam_update
from tgng.exceptions import InvalidInput, InvalidParameter, NotFittedError
from tgng.graph import SensorimotorGraph

__all__ = ["GNG", "SensoryTGNG", "GridMap", "BASELINES"]

# Why a kernel call stopped early (besides the rows it consumed).
_FULL_NODES = 1
_FULL_EDGES = 2
_FULL_DEGREE = 3


# ----------------------------------------------------------------------------- kernels
@numba.njit(cache=True)
def _two_nearest(W: np.ndarray, alive: np.ndarray, n: int,
                 x: np.ndarray) -> tuple[int, float, int, float]:
    """The nearest and second-nearest live node to ``x`` and their squared distances
    (the lowest index on a tie; -1 and inf where there is no such node)."""
    s1, s2 = -1, -1
    d1, d2 = math.inf, math.inf
    for i in range(n):
        if not alive[i]:
            continue
        d = 0.0
        for k in range(x.shape[0]):
            u = W[i, k] - x[k]
            d += u * u
            if d >= d2:  # farther than the second nearest already: not a candidate
                break
        if d < d1:
            s2, d2 = s1, d1
            s1, d1 = i, d
        elif d < d2:
            s2, d2 = i, d
    return s1, d1, s2, d2


@numba.njit(cache=True)
def _find(adj: np.ndarray, adj_edge: np.ndarray, degree: np.ndarray, i: int, j: int) -> int:
    """The edge between nodes i and j, or -1."""
    for k in range(degree[i]):
        if adj[i, k] == j:
            return int(adj_edge[i, k])
    return -1


@numba.njit(cache=True)
def _add(ends: np.ndarray, age: np.ndarray, adj: np.ndarray, adj_edge: np.ndarray,
         degree: np.ndarray, counts: np.ndarray, i: int, j: int) -> int:
    """A new edge [i, j] of age 0 and no experience (the slot ``counts[1]``); counts[2] keeps
    the largest degree seen."""
    e = counts[1]
    ends[e, 0] = i
    ends[e, 1] = j
    age[e] = 0.0
    for a, b in ((i, j), (j, i)):
        adj[a, degree[a]] = b
        adj_edge[a, degree[a]] = e
        degree[a] += 1
        counts[2] = max(counts[2], degree[a])
    counts[1] = e + 1
    return int(e)


@numba.njit(cache=True)
def _remove(ends: np.ndarray, exp: np.ndarray, mv: np.ndarray, adj: np.ndarray,
            adj_edge: np.ndarray, degree: np.ndarray, e: int) -> None:
    """Remove edge e (its ends become -1; experience and motors are dropped with it)."""
    for side in range(2):
        i = ends[e, side]
        k = 0
        while adj_edge[i, k] != e:
            k += 1
        for q in range(k, degree[i] - 1):  # shift: the neighbours stay in creation order
            adj[i, q] = adj[i, q + 1]
            adj_edge[i, q] = adj_edge[i, q + 1]
        degree[i] -= 1
        adj[i, degree[i]] = -1
        adj_edge[i, degree[i]] = -1
    ends[e, 0] = -1
    ends[e, 1] = -1
    exp[e, 0] = 0.0
    exp[e, 1] = 0.0
    mv[e] = 0.0


@numba.njit(cache=True)
def _associate(ends: np.ndarray, exp: np.ndarray, mv: np.ndarray, adj: np.ndarray,
               adj_edge: np.ndarray, degree: np.ndarray, p: int, s1: int, motor: np.ndarray,
               beta_m: float, changes: np.ndarray) -> None:
    """eq. 2 with frac = 1 on the direction p -> s1 of the edge between them, if there is one;
    ``changes`` counts [winner changes, changes recorded on an edge]."""
    changes[0] += 1
    e = _find(adj, adj_edge, degree, p, s1)
    if e >= 0:
        mam_update(exp, mv, e, 0 if ends[e, 0] == p else 1, motor, 1.0, beta_m)
        changes[1] += 1


@numba.njit(cache=True)
def _gng_learn(X: np.ndarray, M: np.ndarray, R: np.ndarray, start: int, eps_b: float,
               eps_n: float, lam: int, alpha: float, decay: float, max_age: float,
               max_nodes: int, beta_m: float, W: np.ndarray, err: np.ndarray,
               alive: np.ndarray, adj: np.ndarray, adj_edge: np.ndarray, degree: np.ndarray,
               ends: np.ndarray, exp: np.ndarray, mv: np.ndarray, age: np.ndarray,
               counts: np.ndarray, scale: np.ndarray, prev: np.ndarray,
               changes: np.ndarray) -> tuple[int, int]:
    """GNG (Fritzke 1995) on rows ``start..``; returns (rows consumed, stop code).

    counts = [node slots used, edge slots used, largest degree, live nodes];
    scale[0] = g, the product of the decays so far: node i's error is err[i] * g (step 10
    multiplies every error by d; keeping g instead costs O(1) a step);
    prev = [previous first winner (-1: none), steps learned]; changes = [winner changes,
    changes recorded on an edge].
    """
    t = start
    while t < X.shape[0]:
        x = X[t]
        # Room for the row's changes: one node, three edges, two more edges at a node.
        if counts[0] + 1 > W.shape[0]:
            return t - start, _FULL_NODES
        if counts[1] + 3 > ends.shape[0]:
            return t - start, _FULL_EDGES
        if counts[2] + 2 > adj.shape[1]:
            return t - start, _FULL_DEGREE
        if counts[3] < 2:
            # Step 1 (changed): the first two distinct readings are the first two nodes
            # (random locations would lie in walls).
            n = counts[0]
            same = n == 1
            if same:
                for k in range(x.shape[0]):
                    same = same and W[0, k] == x[k]
            if same:
                prev[0] = 0
            else:
                W[n] = x
                alive[n] = 1
                err[n] = 0.0
                counts[0] += 1
                counts[3] += 1
                prev[0] = n
            prev[1] += 1
            t += 1
            continue
        # Step 3: winner s1 and second winner s2, the two nodes nearest to the input.
        s1, d1, s2, _ = _two_nearest(W, alive, counts[0], x)
        # Step 4: the edges of s1 age.
        for k in range(degree[s1]):
            age[adj_edge[s1, k]] += 1.0
        # Step 5: E_s1 <- E_s1 + ||x - w_s1||^2 (stored divided by g).
        err[s1] += d1 / scale[0]
        # Step 6: w_s1 <- w_s1 + eps_b (x - w_s1); w_n <- w_n + eps_n (x - w_n), n ~ s1.
        for k in range(x.shape[0]):
            W[s1, k] += eps_b * (x[k] - W[s1, k])
        for q in range(degree[s1]):
            j = adj[s1, q]
            for k in range(x.shape[0]):
                W[j, k] += eps_n * (x[k] - W[j, k])
        # Step 7: the edge s1 - s2 is made, or its age set to 0.
        e = _find(adj, adj_edge, degree, s1, s2)
        if e < 0:
            e = _add(ends, age, adj, adj_edge, degree, counts, s1, s2)
        age[e] = 0.0
        # Step 8: edges older than a_max go (only s1's aged), and nodes left without edges.
        q = 0
        while q < degree[s1]:
            e = adj_edge[s1, q]
            if age[e] > max_age:
                j = adj[s1, q]
                _remove(ends, exp, mv, adj, adj_edge, degree, e)
                if degree[j] == 0:
                    alive[j] = 0
                    counts[3] -= 1
            else:
                q += 1
        # The motor: eq. 2 on the edge previous winner -> s1, if the edges above include it.
        p = prev[0]
        if not R[t] and p >= 0 and p != s1 and alive[p]:
            _associate(ends, exp, mv, adj, adj_edge, degree, p, s1, M[t], beta_m, changes)
        prev[0] = s1
        prev[1] += 1
        # Step 9: every lam steps, a node r between the node q of largest error and its
        # neighbour f of largest error (while the map has fewer than max_nodes).
        if lam > 0 and prev[1] % lam == 0 and counts[3] < max_nodes:
            qn = -1
            for i in range(counts[0]):
                if alive[i] and (qn < 0 or err[i] > err[qn]):
                    qn = i
            f = -1
            for k in range(degree[qn]):
                j = adj[qn, k]
                if f < 0 or err[j] > err[f]:
                    f = j
            if f >= 0:
                r = counts[0]
                for k in range(x.shape[0]):
                    W[r, k] = 0.5 * (W[qn, k] + W[f, k])  # 9b: halfway between q and f
                alive[r] = 1
                counts[0] += 1
                counts[3] += 1
                _remove(ends, exp, mv, adj, adj_edge, degree,
                        _find(adj, adj_edge, degree, qn, f))  # 9c: q - f goes,
                _add(ends, age, adj, adj_edge, degree, counts, r, qn)  # r - q and r - f come
                _add(ends, age, adj, adj_edge, degree, counts, r, f)
                err[qn] *= alpha  # 9d: E_q <- alpha E_q, E_f <- alpha E_f
                err[f] *= alpha
                err[r] = err[qn]  # 9e: E_r <- E_q
        # Step 10: E_i <- d E_i for every node (in g).
        scale[0] *= decay
        if scale[0] < 1e-100:
            for i in range(counts[0]):
                err[i] *= scale[0]
            scale[0] = 1.0
        t += 1
    return t - start, 0


@numba.njit(cache=True)
def _sensory_tgng_learn(X: np.ndarray, M: np.ndarray, R: np.ndarray, start: int, theta: float,
                        delta: float, max_age: float, beta_m: float, W: np.ndarray,
                        alive: np.ndarray, adj: np.ndarray, adj_edge: np.ndarray,
                        degree: np.ndarray, ends: np.ndarray, exp: np.ndarray, mv: np.ndarray,
                        age: np.ndarray, counts: np.ndarray, scalars: np.ndarray,
                        prev: np.ndarray, changes: np.ndarray) -> tuple[int, int]:
    """TGNG's growth with sensory edges on rows ``start..``; returns (rows consumed, code).

    counts = [nodes, edge slots used, largest degree]; scalars[0] = epsilon (eq. 1);
    prev = [previous first winner (-1: none), steps learned]; changes as :func:`_gng_learn`'s.
    """
    t = start
    while t < X.shape[0]:
        x = X[t]
        if counts[0] + 1 > W.shape[0]:
            return t - start, _FULL_NODES
        if counts[1] + 2 > ends.shape[0]:
            return t - start, _FULL_EDGES
        if counts[2] + 2 > adj.shape[1]:
            return t - start, _FULL_DEGREE
        n = counts[0]
        if n == 0:  # as TGNG: the first reading is the first node
            W[0] = x
            alive[0] = 1
            counts[0] = 1
            prev[0] = 0
            prev[1] += 1
            t += 1
            continue
        # s1 nearest, s2 second nearest (sensory, as GNG; not the previous winner).
        s1, d1, s2, _ = _two_nearest(W, alive, n, x)
        # eq. 1: eps <- eps + delta (d - eps), d = ||x - w_s1||
        scalars[0] += delta * (math.sqrt(d1) - scalars[0])
        if scalars[0] > theta:
            # As TGNG: a node at the input wins; the old winner is now the second nearest.
            W[n] = x
            alive[n] = 1
            counts[0] = n + 1
            s1, s2 = n, s1
            scalars[0] = 0.0
        # GNG step 4: the edges of s1 age; step 7: the edge s1 - s2 is made or made young.
        for k in range(degree[s1]):
            age[adj_edge[s1, k]] += 1.0
        if s2 >= 0:
            e = _find(adj, adj_edge, degree, s1, s2)
            if e < 0:
                e = _add(ends, age, adj, adj_edge, degree, counts, s1, s2)
            age[e] = 0.0
        # GNG step 8: s1's edges older than max_age go (nodes stay, as in TGNG).
        q = 0
        while q < degree[s1]:
            e = adj_edge[s1, q]
            if age[e] > max_age:
                _remove(ends, exp, mv, adj, adj_edge, degree, e)
            else:
                q += 1
        p = prev[0]
        if not R[t] and p >= 0 and p != s1:
            _associate(ends, exp, mv, adj, adj_edge, degree, p, s1, M[t], beta_m, changes)
        prev[0] = s1
        prev[1] += 1
        t += 1
    return t - start, 0


@numba.njit(cache=True)
def _grid_transitions(src: np.ndarray, edge: np.ndarray, motors: np.ndarray, ends: np.ndarray,
                      exp: np.ndarray, mv: np.ndarray, beta_m: float) -> None:
    """eq. 2 with frac = 1 on each transition src[k] -> the other end of edge[k], in order."""
    for k in range(src.shape[0]):
        e = edge[k]
        mam_update(exp, mv, e, 0 if ends[e, 0] == src[k] else 1, motors[k], 1.0, beta_m)


# ----------------------------------------------------------------------------- estimators
def _check_stream(sensors: ArrayLike, motors: ArrayLike | None, resets: ArrayLike | None,
                  dims: tuple[int, int] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stream as float64 ``X (n, d)``, ``M (n, m)`` and bool ``R (n,)``, checked as
    :meth:`tgng.learner.TGNG.partial_fit` checks it; ``dims`` are (d, m) of earlier batches."""
    if motors is None:
        raise InvalidInput("motors are missing: a sensorimotor map needs the motor stream")
    try:
        X = np.ascontiguousarray(sensors, dtype=np.float64)
        M = np.ascontiguousarray(motors, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"sensors and motors must be arrays of numbers: {exc}") from None
    if M.ndim == 1:
        M = M.reshape(-1, 1)
    if X.ndim != 2 or X.shape[1] < 1:
        raise InvalidInput(f"sensors must be a 2-D array (n, d), got shape {X.shape}")
    if M.ndim != 2 or M.shape[0] != X.shape[0] or M.shape[1] < 1:
        raise InvalidInput(f"motors must be a 2-D array with one row per reading "
                           f"({X.shape[0]}), got shape {M.shape}")
    R = (np.zeros(X.shape[0], dtype=np.bool_) if resets is None
         else np.ascontiguousarray(resets, dtype=np.bool_))
    if R.shape != (X.shape[0],):
        raise InvalidInput(f"resets must have shape ({X.shape[0]},), got {R.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(M))):
        raise InvalidInput("sensors or motors contain NaN or infinity")
    if dims is not None and (X.shape[1], M.shape[1]) != dims:
        raise InvalidInput(f"this map has sensor and motor dimensions {dims}, got "
                           f"{(X.shape[1], M.shape[1])}")
    return X, M, R


def _bigger(a: np.ndarray, n: int, axis: int = 0, fill: float = 0) -> np.ndarray:
    """``a`` enlarged to ``n`` along ``axis``, the new part filled with ``fill``."""
    shape = list(a.shape)
    shape[axis] = n
    out = np.full(shape, fill, dtype=a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


class _Estimator:
    """Parameters read from ``__init__``'s keyword-only arguments (scikit-learn's rule)."""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values() if p.kind is p.KEYWORD_ONLY]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor parameters (``deep`` for scikit-learn; there are no sub-estimators)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> Self:
        """Set constructor parameters; an unknown name raises :class:`InvalidParameter`."""
        valid = self._param_names()
        for key, value in params.items():
            if key not in valid:
                raise InvalidParameter(f"unknown {type(self).__name__} parameter {key!r}; "
                                       f"valid: {sorted(valid)}")
            setattr(self, key, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    def fit(self, sensors: ArrayLike, motors: ArrayLike | None,
            resets: ArrayLike | None = None) -> Self:
        """Forget everything learned, then :meth:`partial_fit` one stream."""
        for name in list(vars(self)):
            if name.startswith("_"):
                delattr(self, name)
        return self.partial_fit(sensors, motors, resets)

    def partial_fit(self, sensors: ArrayLike, motors: ArrayLike | None,
                    resets: ArrayLike | None = None) -> Self:  # pragma: no cover - abstract
        raise NotImplementedError

    def _check_fitted(self) -> None:
        if not hasattr(self, "_W") and not hasattr(self, "_cells"):
            raise NotFittedError(f"this {type(self).__name__} has not learned anything yet; "
                                 "call partial_fit first")


class _EdgeMap(_Estimator):
    """The storage GNG and SensoryTGNG share: nodes, and undirected edges with, per direction,
    experience and a mean motor vector (as TGNG's: ``[u, v]``, ``[exp_uv, exp_vu]``)."""

    _W: np.ndarray
    _alive: np.ndarray
    _ends: np.ndarray
    _exp: np.ndarray
    _mv: np.ndarray
    _age: np.ndarray
    _counts: np.ndarray  # [nodes (slots), edge slots used, largest degree, ...]

    def _allocate(self, d: int, m: int, nodes: int = 256, degree: int = 16) -> None:
        self._W = np.zeros((nodes, d))
        self._alive = np.zeros(nodes, dtype=np.uint8)
        self._adj = np.full((nodes, degree), -1, dtype=np.int64)
        self._adj_edge = np.full((nodes, degree), -1, dtype=np.int64)
        self._degree = np.zeros(nodes, dtype=np.int64)
        self._ends = np.full((4 * nodes, 2), -1, dtype=np.int64)
        self._exp = np.zeros((4 * nodes, 2))
        self._mv = np.zeros((4 * nodes, 2, m))
        self._age = np.zeros(4 * nodes)
        self._prev = np.array([-1, 0], dtype=np.int64)
        self._changes = np.zeros(2, dtype=np.int64)

    def _grow(self, code: int) -> None:
        if code == _FULL_NODES:
            n = 2 * self._W.shape[0]
            self._W = _bigger(self._W, n)
            self._alive = _bigger(self._alive, n)
            self._adj = _bigger(self._adj, n, fill=-1)
            self._adj_edge = _bigger(self._adj_edge, n, fill=-1)
            self._degree = _bigger(self._degree, n)
            self._grow_nodes(n)
        elif code == _FULL_EDGES:
            used = int(self._counts[1])
            alive = self._ends[:used, 0] >= 0
            new_id = np.cumsum(alive) - 1
            kept = int(alive.sum())
            for a in (self._ends, self._exp, self._mv, self._age):  # drop removed edges' slots
                a[:kept] = a[:used][alive]
                a[kept:used] = 0  # a slot is clean when _add takes it
            self._ends[kept:used] = -1
            linked = self._adj_edge >= 0
            self._adj_edge[linked] = new_id[self._adj_edge[linked]]
            self._counts[1] = kept
            if kept > self._ends.shape[0] // 2:
                n = 2 * self._ends.shape[0]
                self._ends = _bigger(self._ends, n, fill=-1)
                self._exp = _bigger(self._exp, n)
                self._mv = _bigger(self._mv, n)
                self._age = _bigger(self._age, n)
        elif code == _FULL_DEGREE:
            n = 2 * self._adj.shape[1]
            self._adj = _bigger(self._adj, n, axis=1, fill=-1)
            self._adj_edge = _bigger(self._adj_edge, n, axis=1, fill=-1)

    def _grow_nodes(self, n: int) -> None:
        """Enlarge per-node arrays of a subclass to ``n`` rows."""

    def _stream(self, sensors: ArrayLike, motors: ArrayLike | None,
                resets: ArrayLike | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        dims = (self._W.shape[1], self._mv.shape[2]) if hasattr(self, "_W") else None
        X, M, R = _check_stream(sensors, motors, resets, dims)
        if dims is None:
            self._allocate(X.shape[1], M.shape[1])
        return X, M, R

    # -------------------------------------------------------------- learned state
    def _live_nodes(self) -> np.ndarray:
        self._check_fitted()
        live: np.ndarray = np.flatnonzero(self._alive[: self._counts[0]])
        return live

    def _live_edges(self) -> np.ndarray:
        self._check_fitted()
        live: np.ndarray = np.flatnonzero(self._ends[: int(self._counts[1]), 0] >= 0)
        return live

    @staticmethod
    def _rows(a: np.ndarray, index: np.ndarray) -> np.ndarray:
        rows: np.ndarray = a[index]
        return rows

    @property
    def nodes_(self) -> np.ndarray:
        """Prototypes of the live nodes, shape (n_nodes, d), in insertion order."""
        live = self._live_nodes()  # (checks that the map is fitted)
        return self._rows(self._W, live)

    @property
    def edges_(self) -> np.ndarray:
        """``[u, v]`` of every live edge (indices into :attr:`nodes_`), in creation order."""
        self._check_fitted()
        number = np.full(int(self._counts[0]), -1, dtype=np.int64)
        number[self._live_nodes()] = np.arange(len(self._live_nodes()))
        return self._rows(number, self._rows(self._ends, self._live_edges()))

    @property
    def experience_(self) -> np.ndarray:
        """``[exp_uv, exp_vu]`` per edge: the winner changes recorded in each direction."""
        return self._rows(self._exp, self._live_edges())

    @property
    def motors_(self) -> np.ndarray:
        """``[mv_uv, mv_vu]`` per edge, shape (n_edges, 2, m): the eq. 2 means."""
        return self._rows(self._mv, self._live_edges())

    @property
    def age_(self) -> np.ndarray:
        """GNG edge age: steps an end won since the sensory rule last made the edge young."""
        return self._rows(self._age, self._live_edges())

    @property
    def n_nodes_(self) -> int:
        """Live nodes."""
        return len(self._live_nodes())

    @property
    def n_edges_(self) -> int:
        """Edges with experience in at least one direction (TGNG's count)."""
        return int(np.count_nonzero(self.experience_.sum(axis=1) > 0))

    @property
    def n_sensory_edges_(self) -> int:
        """Every edge the sensory rule keeps, traversed or not."""
        return len(self._live_edges())

    @property
    def n_steps_(self) -> int:
        """Readings learned so far."""
        self._check_fitted()
        return int(self._prev[1])

    @property
    def n_changes_(self) -> int:
        """Steps on which the first winner changed (not into an episode start)."""
        self._check_fitted()
        return int(self._changes[0])

    @property
    def n_recorded_(self) -> int:
        """Of :attr:`n_changes_`, those between two nodes the map had an edge between: the
        only ones that taught a motor vector (the rest is what sensory edges miss)."""
        self._check_fitted()
        return int(self._changes[1])

    @property
    def n_features_in_(self) -> int:
        """:math:`d`, the length of a reading."""
        self._check_fitted()
        return int(self._W.shape[1])

    def graph(self) -> SensorimotorGraph:
        """The learned map: each edge traversable in the directions it has experience in."""
        return SensorimotorGraph.from_edges(self.nodes_, self.edges_, self.experience_,
                                            self.motors_)


def _positive(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _check_rate(name: str, v: Any, low_open: bool = True) -> None:
    ok = (isinstance(v, int | float) and not isinstance(v, bool)
          and (0 < v <= 1 if low_open else 0 <= v <= 1))
    if not ok:
        raise InvalidParameter(f"{name} must be in {'(0' if low_open else '[0'}, 1], got {v!r}")


def _check_age(v: Any) -> None:
    if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise InvalidParameter(f"max_age must be an integer >= 1 or None, got {v!r}")


class GNG(_EdgeMap):
    r"""Growing neural gas (Fritzke 1995; the paper's Fig. 1) with motor vectors on its edges.

    Edges come from sensory proximity (competitive Hebbian learning): each step links the two
    nodes nearest to the input. Nodes move towards the inputs they win, and a node is inserted
    every :math:`\lambda` steps where the accumulated error is largest. The stream is the
    robot's exploration, not random samples (GNG's step 2 draws inputs at random).

    Parameters
    ----------
    eps_b, eps_n : float, default 0.2 and 0.006
        :math:`\epsilon_b` and :math:`\epsilon_n` of step 6: the fractions by which the winner
        and its neighbours move towards the input (Fritzke's values), in [0, 1].
    insert_every : int, default 100
        :math:`\lambda` of step 9: a node is inserted every ``insert_every`` steps.
    alpha : float, default 0.5
        :math:`\alpha` of step 9d: the errors of q and f are multiplied by it.
    decay : float, default 0.995
        :math:`d` of step 10: every error is multiplied by it each step, in (0, 1].
    max_age : int or None, default 50
        :math:`a_{max}` of step 8: edges older than this are removed. None keeps all.
    max_nodes : int or None, default None
        The stopping criterion of insertion: no node is inserted once the map has this many
        (GNG grows by one node every :math:`\lambda` steps for ever: 10,000 after 1,000,000
        steps). None: no limit.
    beta_m : float, default 0.05
        :math:`\beta_m` of eq. 2, the rate of the motor vectors (TGNG's default).

    Attributes
    ----------
    nodes_ : ndarray, shape (n_nodes, d)
        Prototypes :math:`w_i` of the live nodes.
    edges_ : ndarray of int64, shape (n_sensory_edges, 2)
        ``[u, v]`` of every edge, indices into ``nodes_``.
    experience_, motors_ : ndarray, shapes (n_sensory_edges, 2) and (n_sensory_edges, 2, m)
        :math:`exp_{uv}, exp_{vu}` and :math:`mv_{uv}, mv_{vu}` (zero where never traversed).
    age_ : ndarray, shape (n_sensory_edges,)
    error_ : ndarray, shape (n_nodes,)
        The local errors :math:`E_i` (steps 5, 9d, 10).
    n_nodes_, n_edges_, n_sensory_edges_, n_steps_, n_features_in_ : int
    n_changes_, n_recorded_ : int
        Changes of winner, and those that an edge recorded.

    Notes
    -----
    One step on input :math:`x` (Fig. 1):

    3. :math:`s_1, s_2` = the nodes nearest and second nearest to :math:`x`.
    4. The edges of :math:`s_1` age by one.
    5. :math:`E_{s_1} \leftarrow E_{s_1} + \|x - w_{s_1}\|^2`.
    6. :math:`w_{s_1} \leftarrow w_{s_1} + \epsilon_b (x - w_{s_1})`, and
       :math:`w_n \leftarrow w_n + \epsilon_n (x - w_n)` for every neighbour :math:`n`.
    7. The edge :math:`s_1 - s_2` is created, or its age set to 0.
    8. Edges older than :math:`a_{max}` are removed, and nodes left without edges.
    *. (added) If the previous step's winner :math:`p \ne s_1` and an edge :math:`p - s_1`
       exists: eq. 2 on :math:`mv_{p s_1}` with the motor that led to :math:`x`, and
       :math:`exp_{p s_1} \mathrel{+}= 1` (see the module docstring).
    9. Every :math:`\lambda` steps (below ``max_nodes``): node :math:`q` of largest
       :math:`E`, its neighbour :math:`f` of largest :math:`E`; a node :math:`r` at
       :math:`(w_q + w_f)/2`, edges :math:`r-q`, :math:`r-f` (no experience yet), edge
       :math:`q-f` removed; :math:`E_q \leftarrow \alpha E_q`,
       :math:`E_f \leftarrow \alpha E_f`, :math:`E_r \leftarrow E_q`.
    10. :math:`E_i \leftarrow d\, E_i` for all :math:`i`.

    Step 1 is changed as in TGNG: the first two distinct readings are the first two nodes
    (random locations would lie in walls). Step 2 takes the stream as it comes. There is no
    randomness: the same stream gives the same map.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0.0, 0.0], [1.0, 0.0], [0.1, 0.0], [0.9, 0.0]])
    >>> M = np.array([[0.0, 0.0], [1.0, 0.0], [-0.9, 0.0], [0.8, 0.0]])
    >>> model = GNG(insert_every=0).partial_fit(X, M)
    >>> model.edges_.tolist(), model.experience_.tolist()  # 1 -> 0, then 0 -> 1
    ([[0, 1]], [[1.0, 1.0]])
    """

    def __init__(self, *, eps_b: float = 0.2, eps_n: float = 0.006, insert_every: int = 100,
                 alpha: float = 0.5, decay: float = 0.995, max_age: int | None = 50,
                 max_nodes: int | None = None, beta_m: float = 0.05) -> None:
        self.eps_b = eps_b
        self.eps_n = eps_n
        self.insert_every = insert_every
        self.alpha = alpha
        self.decay = decay
        self.max_age = max_age
        self.max_nodes = max_nodes
        self.beta_m = beta_m

    def validate_params(self) -> None:
        """Check the parameters; raises :class:`InvalidParameter` naming the first bad one."""
        for name in ("eps_b", "eps_n", "alpha"):
            _check_rate(name, getattr(self, name), low_open=False)
        for name in ("decay", "beta_m"):
            _check_rate(name, getattr(self, name))
        lam = self.insert_every
        if not (isinstance(lam, int) and not isinstance(lam, bool) and lam >= 0):
            raise InvalidParameter(f"insert_every must be an integer >= 0 (0: never), "
                                   f"got {lam!r}")
        _check_age(self.max_age)
        cap = self.max_nodes
        if cap is not None and not (isinstance(cap, int) and not isinstance(cap, bool)
                                    and cap >= 2):
            raise InvalidParameter(f"max_nodes must be an integer >= 2 or None, got {cap!r}")

    def _allocate(self, d: int, m: int, nodes: int = 256, degree: int = 16) -> None:
        super()._allocate(d, m, nodes, degree)
        self._err = np.zeros(nodes)
        self._counts = np.zeros(4, dtype=np.int64)
        self._scale = np.ones(1)

    def _grow_nodes(self, n: int) -> None:
        self._err = _bigger(self._err, n)

    def partial_fit(self, sensors: ArrayLike, motors: ArrayLike | None,
                    resets: ArrayLike | None = None) -> Self:
        """Learn from a batch of consecutive readings (as :meth:`tgng.learner.TGNG.partial_fit`:
        ``motors[t]`` led to ``sensors[t]``; ``resets[t]`` True where an episode starts).

        Raises
        ------
        InvalidParameter, InvalidInput
        """
        self.validate_params()
        X, M, R = self._stream(sensors, motors, resets)
        max_age = math.inf if self.max_age is None else float(self.max_age)
        cap = np.iinfo(np.int64).max if self.max_nodes is None else int(self.max_nodes)
        start = 0
        while start < X.shape[0]:
            done, code = _gng_learn(
                X, M, R, start, float(self.eps_b), float(self.eps_n), int(self.insert_every),
                float(self.alpha), float(self.decay), max_age, cap, float(self.beta_m),
                self._W, self._err, self._alive, self._adj, self._adj_edge, self._degree,
                self._ends, self._exp, self._mv, self._age, self._counts, self._scale,
                self._prev, self._changes)
            start += done
            if code:
                self._grow(code)
        return self

    @property
    def error_(self) -> np.ndarray:
        """The local errors :math:`E_i` of the live nodes."""
        live = self._live_nodes()
        errors: np.ndarray = self._err[live] * self._scale[0]
        return errors


class SensoryTGNG(_EdgeMap):
    r"""TGNG without temporal linking: TGNG's node growth, GNG's sensory edges.

    Nodes grow as in :class:`tgng.learner.TGNG` (eq. 1: a node at the input when the global
    error :math:`\epsilon` passes :math:`\theta_\epsilon`, linked to the nearest node; nodes
    never move), but the edge of each step links the two nodes nearest to the input (GNG's
    step 7) instead of the previous and the current winner. Edges age as GNG's (step 4: the
    winner's edges, each step; step 8: removed beyond ``max_age``); nodes are never removed,
    as in TGNG. Motor vectors as in the module docstring.

    Parameters
    ----------
    theta : float, default 0.4
        :math:`\theta_\epsilon`, the insertion threshold (.4 for x,y, 5 for distance sensors).
    delta : float, default 0.3
        :math:`\delta`, the leak of eq. 1.
    beta_m : float, default 0.05
        :math:`\beta_m` of eq. 2.
    max_age : int or None, default 50
        :math:`a_{max}` (TGNG's default). None keeps every edge.

    Attributes
    ----------
    nodes_, edges_, experience_, motors_, age_
        As :class:`GNG`'s.
    error_ : float
        :math:`\epsilon` (eq. 1).
    n_nodes_, n_edges_, n_sensory_edges_, n_steps_, n_features_in_ : int
    n_changes_, n_recorded_ : int
        Changes of winner, and those that an edge recorded.

    Notes
    -----
    One step on input :math:`x` with motor :math:`mv`:

    1. :math:`s_1, s_2` = the nodes nearest and second nearest to :math:`x`.
    2. eq. 1: :math:`\epsilon \leftarrow \epsilon + \delta (\|x - w_{s_1}\| - \epsilon)`;
       if :math:`\epsilon > \theta_\epsilon`: a node :math:`r` at :math:`x`,
       :math:`s_2 \leftarrow s_1`, :math:`s_1 \leftarrow r`, :math:`\epsilon \leftarrow 0`.
    3. The edges of :math:`s_1` age by one; the edge :math:`s_1 - s_2` is made, or its age set
       to 0; edges of :math:`s_1` older than :math:`a_{max}` are removed.
    4. If the previous winner :math:`p \ne s_1` and the edge :math:`p - s_1` exists: eq. 2 on
       :math:`mv_{p s_1}`, :math:`exp_{p s_1} \mathrel{+}= 1`.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    >>> M = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    >>> model = SensoryTGNG(theta=0.5, delta=1.0).partial_fit(X, M)
    >>> model.edges_.tolist(), model.experience_.tolist()
    ([[1, 0], [2, 1]], [[0.0, 1.0], [0.0, 1.0]])
    """

    def __init__(self, *, theta: float = 0.4, delta: float = 0.3, beta_m: float = 0.05,
                 max_age: int | None = 50) -> None:
        self.theta = theta
        self.delta = delta
        self.beta_m = beta_m
        self.max_age = max_age

    def validate_params(self) -> None:
        """Check the parameters; raises :class:`InvalidParameter` naming the first bad one."""
        if not _positive(self.theta):
            raise InvalidParameter(f"theta must be a number > 0, got {self.theta!r}")
        for name in ("delta", "beta_m"):
            _check_rate(name, getattr(self, name))
        _check_age(self.max_age)

    def _allocate(self, d: int, m: int, nodes: int = 256, degree: int = 16) -> None:
        super()._allocate(d, m, nodes, degree)
        self._counts = np.zeros(3, dtype=np.int64)
        self._scalars = np.zeros(1)

    def partial_fit(self, sensors: ArrayLike, motors: ArrayLike | None,
                    resets: ArrayLike | None = None) -> Self:
        """Learn from a batch of consecutive readings (as :meth:`tgng.learner.TGNG.partial_fit`).

        Raises
        ------
        InvalidParameter, InvalidInput
        """
        self.validate_params()
        X, M, R = self._stream(sensors, motors, resets)
        max_age = math.inf if self.max_age is None else float(self.max_age)
        start = 0
        while start < X.shape[0]:
            done, code = _sensory_tgng_learn(
                X, M, R, start, float(self.theta), float(self.delta), max_age,
                float(self.beta_m), self._W, self._alive, self._adj, self._adj_edge,
                self._degree, self._ends, self._exp, self._mv, self._age, self._counts,
                self._scalars, self._prev, self._changes)
            start += done
            if code:
                self._grow(code)
        return self

    @property
    def error_(self) -> float:
        """:math:`\\epsilon`, the global error (eq. 1)."""
        self._check_fitted()
        return float(self._scalars[0])


class GridMap(_Estimator):
    r"""A tabular map: occupancy cells of side :math:`\theta_\epsilon`, transition edges.

    The sensor space is cut into cubes of side :math:`\theta_\epsilon` (cell
    :math:`c(x) = \lfloor x / \theta_\epsilon \rfloor`, per coordinate): with x,y sensors a
    position grid, with distance sensors a grid over the eight readings. A node is a cell the
    stream visited, its prototype the cell's centre :math:`(c + \frac12)\theta_\epsilon`, so
    that the planner's nearest node is the cell holding the reading (or the nearest visited one).
    When successive readings fall in different cells :math:`i \to j` (no episode start between
    them), the edge :math:`i - j` is made if new, and eq. 2 averages the motor into
    :math:`mv_{ij}` with :math:`exp_{ij} \mathrel{+}= 1`: :math:`exp_{ij}` counts the
    transitions. Nothing is forgotten (no ageing).

    Parameters
    ----------
    theta : float, default 0.4
        :math:`\theta_\epsilon`, the cell side in sensor units (.4 for x,y, 5 for distance
        sensors: the paper's thresholds, so that a cell is about as wide as a TGNG node).
    beta_m : float, default 0.05
        :math:`\beta_m` of eq. 2.

    Attributes
    ----------
    cells_ : ndarray of int64, shape (n_nodes, d)
        The cell :math:`c` of each node, in order of first visit.
    nodes_ : ndarray, shape (n_nodes, d)
        Cell centres.
    visits_ : ndarray of int64, shape (n_nodes,)
        Readings that fell in each cell.
    edges_, experience_, motors_
        As :class:`tgng.learner.TGNG`'s, in order of first transition.
    n_nodes_, n_edges_, n_steps_, n_features_in_ : int

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0.1, 0.1], [0.5, 0.1], [0.1, 0.1]])
    >>> M = np.array([[0.0, 0.0], [0.4, 0.0], [-0.4, 0.0]])
    >>> model = GridMap(theta=0.4).partial_fit(X, M)
    >>> model.cells_.tolist(), model.edges_.tolist(), model.experience_.tolist()
    ([[0, 0], [1, 0]], [[0, 1]], [[1.0, 1.0]])
    """

    #: Largest |cell coordinate| accepted (keys of the edge table are built from node ids).
    _MAX_CELL = 2**62

    _cells: dict[bytes, int]  # cell (its int64 coordinates as bytes) -> node
    _cell_rows: np.ndarray
    _visits: np.ndarray
    _pairs: dict[int, int]  # lo * 2**31 + hi of an edge's nodes -> edge
    _ends: np.ndarray
    _exp: np.ndarray
    _mv: np.ndarray
    _prev: np.ndarray  # [last cell's node (-1: none), steps learned]

    def __init__(self, *, theta: float = 0.4, beta_m: float = 0.05) -> None:
        self.theta = theta
        self.beta_m = beta_m

    def validate_params(self) -> None:
        """Check the parameters; raises :class:`InvalidParameter` naming the first bad one."""
        if not _positive(self.theta):
            raise InvalidParameter(f"theta must be a number > 0, got {self.theta!r}")
        _check_rate("beta_m", self.beta_m)

    def partial_fit(self, sensors: ArrayLike, motors: ArrayLike | None,
                    resets: ArrayLike | None = None) -> Self:
        """Learn from a batch of consecutive readings (as :meth:`tgng.learner.TGNG.partial_fit`).

        Learning N rows in one call or in any split into several gives the identical map.

        Raises
        ------
        InvalidParameter, InvalidInput
        """
        self.validate_params()
        fitted = hasattr(self, "_cells")
        dims = (self._cell_rows.shape[1], self._mv.shape[2]) if fitted else None
        X, M, R = _check_stream(sensors, motors, resets, dims)
        theta = float(self.theta)
        if X.size and np.abs(X).max() / theta >= self._MAX_CELL:
            raise InvalidInput(f"a reading is beyond {self._MAX_CELL:g} cells from the origin")
        if not fitted:
            self._cells = {}
            self._cell_rows = np.zeros((0, X.shape[1]), dtype=np.int64)
            self._visits = np.zeros(0, dtype=np.int64)
            self._pairs = {}
            self._ends = np.zeros((0, 2), dtype=np.int64)
            self._exp = np.zeros((0, 2))
            self._mv = np.zeros((0, 2, M.shape[1]))
            self._prev = np.array([-1, 0], dtype=np.int64)
        if not X.shape[0]:
            return self
        # The cell of each reading; new cells numbered in order of first visit.
        C = np.floor(X / theta).astype(np.int64)
        rows, first, inverse = np.unique(C, axis=0, return_index=True, return_inverse=True)
        node_of_row = np.empty(len(rows), dtype=np.int64)
        new: list[np.ndarray] = []
        for u in np.argsort(first, kind="stable"):
            key = rows[u].tobytes()
            if key not in self._cells:
                self._cells[key] = len(self._cells)
                new.append(rows[u])
            node_of_row[u] = self._cells[key]
        if new:
            self._cell_rows = np.concatenate([self._cell_rows, np.array(new)])
        node = node_of_row[inverse.ravel()]
        self._visits = _bigger(self._visits, len(self._cells))
        np.add.at(self._visits, node, 1)
        # Transitions i -> j between successive readings in different cells.
        src = np.concatenate([[self._prev[0]], node[:-1]])
        moved = (src >= 0) & (src != node) & ~R
        src, dst, motor = src[moved], node[moved], M[moved]
        # Undirected edge keys, new edges numbered in order of first transition.
        lo, hi = np.minimum(src, dst), np.maximum(src, dst)
        keys = lo * (1 << 31) + hi
        ukeys, kfirst, kinverse = np.unique(keys, return_index=True, return_inverse=True)
        edge_of_key = np.empty(len(ukeys), dtype=np.int64)
        new_ends: list[tuple[int, int]] = []
        for u in np.argsort(kfirst, kind="stable"):
            key = int(ukeys[u])
            if key not in self._pairs:
                self._pairs[key] = len(self._pairs)
                k = int(kfirst[u])
                new_ends.append((int(src[k]), int(dst[k])))  # [u, v] as first travelled
            edge_of_key[u] = self._pairs[key]
        if new_ends:
            n = len(self._pairs)
            self._ends = np.concatenate([self._ends, np.array(new_ends, dtype=np.int64)])
            self._exp = _bigger(self._exp, n)
            self._mv = _bigger(self._mv, n)
        _grid_transitions(src, edge_of_key[kinverse.ravel()], np.ascontiguousarray(motor),
                          self._ends, self._exp, self._mv, float(self.beta_m))
        self._prev[0] = node[-1]
        self._prev[1] += X.shape[0]
        return self

    @property
    def cells_(self) -> np.ndarray:
        self._check_fitted()
        return self._cell_rows

    @property
    def nodes_(self) -> np.ndarray:
        nodes: np.ndarray = (self.cells_ + 0.5) * float(self.theta)
        return nodes

    @property
    def visits_(self) -> np.ndarray:
        self._check_fitted()
        return self._visits

    @property
    def edges_(self) -> np.ndarray:
        self._check_fitted()
        return self._ends

    @property
    def experience_(self) -> np.ndarray:
        self._check_fitted()
        return self._exp

    @property
    def motors_(self) -> np.ndarray:
        self._check_fitted()
        return self._mv

    @property
    def n_nodes_(self) -> int:
        return len(self.cells_)

    @property
    def n_edges_(self) -> int:
        return len(self.edges_)

    @property
    def n_steps_(self) -> int:
        self._check_fitted()
        return int(self._prev[1])

    @property
    def n_features_in_(self) -> int:
        return int(self.cells_.shape[1])

    def graph(self) -> SensorimotorGraph:
        """The learned map: each transition edge traversable in the directions travelled."""
        return SensorimotorGraph.from_edges(self.nodes_, self.edges_, self.experience_,
                                            self.motors_)


#: The baselines by the name ``tgng experiment baselines`` gives them.
BASELINES: dict[str, type[_Estimator]] = {"GNG": GNG, "SensoryTGNG": SensoryTGNG,
                                          "GridMap": GridMap}
