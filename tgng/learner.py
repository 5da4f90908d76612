"""The time-growing neural gas (TGNG) learner, section II-B of the paper."""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from tgng import _grid
from tgng import _tgng_kernel as _k
from tgng.exceptions import InvalidInput, InvalidParameter, InvalidState, NotFittedError
from tgng.graph import SensorimotorGraph
from tgng.state import MAX_COUNT, MAX_VALUE, StateChanges, TGNGState, is_real

__all__ = ["TGNG", "ASSOCIATIONS", "AGEING"]

#: Association modes: the winner edge only, or all trajectory edges.
ASSOCIATIONS = ("winner", "trajectory")
#: What an edge's age counts: steps its node wins, or changes of winner.
AGEING = ("steps", "transitions")
#: The largest ``confidence`` exponent: a larger one only makes edge confidence a sharper
#: ``min_share`` at ``confidence_share`` (kappa near 0 below it, 1 above it).
MAX_CONFIDENCE = 100.0


def _row_flags(flags: ArrayLike | None, n: int, name: str) -> np.ndarray:
    """A per-row flag array of ``n`` booleans (all False if ``flags`` is None)."""
    out = (np.zeros(n, dtype=np.bool_) if flags is None
           else np.ascontiguousarray(flags, dtype=np.bool_))
    if out.shape != (n,):
        raise InvalidInput(f"{name} must have shape ({n},), got {out.shape}")
    return out


class TGNG:
    r"""Time-growing neural gas: a sensorimotor map learned from a stream.

    Place-cell nodes grow where the sensed input is new; nodes that win one after
    the other are linked, so edges follow sensorimotor rather than sensory
    proximity (even across teleporters), and each edge keeps the average motor
    vector used to traverse it.

    Parameters
    ----------
    theta : float or "auto", default "auto"
        :math:`\theta_\epsilon`, the insertion threshold on the global error, in
        sensor units. The paper uses .4 for (x, y) and 5 for distance sensors.
        ``"auto"`` sets it online to ``auto_factor`` times the running median of the
        change of input between consecutive readings (the paper's first open
        challenge): .35 for (x, y) at the paper's step of .5 block, and nodes about a
        step apart at any other step length or sampling rate; about 9 for the paper's
        eight distance sensors at that step, where the large jumps of a ray passing a
        corner, a minority of steps, leave the median alone (no node is inserted
        before the input has changed once between consecutive readings).
    delta : float, default 0.3
        :math:`\delta`, the leak of the low-pass filter on the error (eq. 1), in
        (0, 1].
    beta_m : float, default 0.05
        :math:`\beta_m`, the learning rate of the motor vectors (eq. 2), in (0, 1]:
        an edge averages its first ``1 / beta_m`` traversals exactly, then keeps a
        moving average with rate ``beta_m``.
    association : {"winner", "trajectory"}, default "winner"
        Which edges learn each step: the edge from the previous winner to the
        winner only (``frac`` = 1; the paper's best setting), or all edges from
        nodes the robot left to nodes it approached, the update fraction shared by
        their change of activity.
    max_age : int or None, default 50
        :math:`a_{max}` of GNG steps 4 and 8: every step, the edges of the first
        winner age by one and an edge that learns is reset to age 0; edges older
        than ``max_age`` are removed. This forgets the long edges laid while the
        map was sparse, which no single motor vector can follow once nodes have
        grown between their ends. None keeps every edge forever.
    auto_factor : float, default 0.7
        With ``theta="auto"``: threshold per unit of the median input change (chosen
        on training layouts for both sensors, docs/robustness.md, section 3).
    ageing : {"steps", "transitions"}, default "steps"
        What ``max_age`` counts: every step the winner's edges age by one
        (``"steps"``, GNG step 4 as written), or only on the steps where the winner
        changes (``"transitions"``), so that an age counts cells crossed, not readings:
        the same whatever the step length or sampling rate.
    min_share : float, default 0.0
        Edge confidence at planning: an out-edge u -> v is traversable only if its
        experience exp_uv is at least ``min_share`` times the largest experience among
        the out-edges of u. An edge laid by a single noisy flip of
        the winner is then ignored while the node's true edges have far more
        experience; 0 trusts every experienced edge (the paper).
    confidence : float, default 3.0
        :math:`c`, edge confidence at planning, a softer ``min_share``: with the share
        :math:`s_{uv} = exp_{uv} / \max_w exp_{uw}` of an out-edge among those of u,
        eq. 3 propagates through it with :math:`\gamma \kappa_{uv}` instead of
        :math:`\gamma`, :math:`\kappa_{uv} = \min(1, s_{uv} / s_0)^c`
        (:math:`s_0` = ``confidence_share``). An edge the node's traffic seldom takes
        costs more hops (at :math:`\gamma = .9`, :math:`c = 3`, :math:`s_0 = .7`: about
        29 hops more at :math:`s = .25`, 75 at :math:`s = .05`), so a plan goes round a
        noisy flip across a wall when the map knows a way round, and still takes a rare
        true edge, a doorway or a teleport, where it is the only way. The controller's
        ``"weighted"`` and ``"best"`` modes are unchanged; its ``"plan"`` mode follows
        the plan's edges (:func:`tgng.controller.control_motor`). 0 trusts every
        experienced edge alike (the paper).
    confidence_share : float, default 0.7
        :math:`s_0`: out-edges with at least this share are fully trusted
        (:math:`\kappa = 1`).
    adapt : float, default 0.05
        The rate of GNG step 6, for the winner only: each step (but an
        insertion) the winner's prototype moves that fraction of the way to the input,
        so with noisy readings it settles at the mean of the readings it wins rather
        than at the reading that made it. 0 keeps prototypes where they were inserted.
    stall : float, default 0.02
        :math:`\rho`, the detection of failed moves, for a world that changes: a step
        whose motor is non-zero but whose input changed by less than ``stall`` times the
        running median change of the input (steps that change it) is a failed move, say
        into a passage that has closed. Such a step teaches no edge and ages none of the
        winner's (the motor did not take the robot on). Against the winner's
        out-edges whose mean motor vector points within 45 degrees of that motor it is
        evidence, not proof (a cell beside a wall may hold readings the motor leads on
        from): their experience in that direction is halved, and a direction left with
        less than one traversal is forgotten (:math:`exp_{uv} \leftarrow 0`), so that
        after a few pushes plans stop crossing where the world no longer lets the robot
        through, and a later traversal relearns the edge from scratch. Where the input
        confirms that the robot stood still (it changed by less than :math:`\rho` times
        the median), the wall is next to the winner's neighbours too, whose cells it may
        have cut down to slivers that seldom win: their edges (but those to the winner)
        age by one step (GNG step 4), so that an edge through the wall between such
        slivers ages out with the failed pushes beside it. A failure only the robot
        reports (its reading moved: a slide along the wall, or noise) does not age them,
        as with noisy readings the winner is only one of the nodes round the robot.
        Noise-free, a failed move changes the input by exactly 0 and a
        real one by a step, so any small :math:`\rho` finds the first and never the
        second; with noise a failed move cannot be told from a step and a real move
        sometimes changes less than :math:`\rho` times the median, so :math:`\rho`
        is kept small: .02 (chosen on training layouts, docs/robustness.md, section 7)
        costs nothing measurable at x,y noise :math:`\sigma` = .3, where .1 loses 3
        pairs of 72. A robot that knows when a move failed (a bumper, a slide along a
        wall) says so with ``failed`` (``partial_fit``, or an observation's field in the
        service), which noise does not hide. 0
        turns this off, reported failures included (the paper's edges only grow, and are
        forgotten only by ageing).
    neighbour_ageing : float, default 0.0
        :math:`\nu`, neighbour ageing, for a world that changes: on each step that ages
        the winner's edges (GNG step 4), the edges of each of the winner's neighbours
        age too, by :math:`\nu` (their edges to the winner excepted, which age by one as
        the winner's; an edge between two of the winner's neighbours ages by
        :math:`\nu` for each). Why: the robot is next to those nodes and took none of
        their edges. With GNG's ageing alone an edge ages only when one of its own ends
        wins, so an edge through a wall that has appeared, between nodes whose cells the
        wall cut down to slivers, outlives the change by more than 20,000 steps (such
        nodes win at most 17 times in 20,000 steps, measured); the nodes next to them, on
        either side of the wall, win all the time. A real edge is traversed again before
        it ages out, and one that is removed is learned afresh at its next traversal; but
        an edge seldom traversed for the traffic around it is lost more often: on the
        training layouts :math:`\nu` = .5 re-routes after a closed corridor (70.0 of 72 pairs after
        20,000 steps against 50.5) but loses 17 pairs of 72 at x,y noise
        :math:`\sigma` = .3 and 22 with distance sensors at :math:`\sigma` = 3 after
        1M steps (already :math:`\nu` = .02 loses 9 at x,y :math:`\sigma` = .3, as
        ``max_age=40`` does: noisy maps need the edges' full memory;
        docs/robustness.md, section 7), hence off by default. 0 turns this off (the
        paper: only the winner's edges age).

    Attributes
    ----------
    nodes_ : ndarray, shape (n_nodes, d)
        Node prototypes (place-cell centres), in insertion order.
    edges_ : ndarray of int64, shape (n_all_edges, 2)
        The two nodes ``[u, v]`` of every edge, in creation order.
    edge_ids_ : ndarray of int64, shape (n_all_edges,)
        Stable id of every edge: given at creation, kept until the edge is removed, never
        reused (see :class:`tgng.state.TGNGState`).
    experience_ : ndarray, shape (n_all_edges, 2)
        :math:`exp_{uv}` and :math:`exp_{vu}`: update fractions received per direction.
        An edge is traversable in a direction only where its experience is > 0.
    motors_ : ndarray, shape (n_all_edges, 2, m)
        Mean motor vector :math:`mv_{uv}` and :math:`mv_{vu}` per direction.
    age_ : ndarray, shape (n_all_edges,)
        Steps since each edge last learned (GNG edge age).
    error_ : float
        :math:`\epsilon`, the global error (eq. 1).
    input_change_ : float
        The running median of the change of input between consecutive readings
        (the steps that change it, failed moves left out), a Robbins-Monro estimate in
        log space (``tgng._tgng_kernel.MEDIAN_RATE``); kept when ``theta="auto"`` or
        ``stall`` > 0, else 0.
    previous_winner_ : int
        The node nearest to the last input (-1 before any input or after a reset
        row has not yet been seen).
    n_steps_ : int
        Readings learned so far.
    n_nodes_, n_edges_ : int
        Node count, and count of edges with experience in at least one direction.
    n_features_in_ : int
        :math:`d`, the length of a reading (set by the first :meth:`partial_fit`).

    Notes
    -----
    One learning step on input :math:`x_t` and the motor vector :math:`mv` that
    led to it:

    1. First winner :math:`s_1` = node nearest to :math:`x_t` (Euclidean); second
       winner :math:`s_2` = the previous step's first winner.
    2. eq. 1: :math:`\epsilon \leftarrow \epsilon + \delta (d - \epsilon)`, with
       :math:`d = \|x_t - w_{s_1}\|`.
    3. If :math:`\epsilon > \theta_\epsilon`: insert a node at :math:`x_t`, connect
       it to :math:`s_1`, make it the first winner, and set :math:`\epsilon = 0`
       (the paper does not say what happens to :math:`\epsilon`; without a reset
       the filter would stay above threshold and insert a chain of nodes one step
       apart).
    4. Unless the step starts an episode: eq. 2 (moyenne adaptive modifiée) on
       edge :math:`s_2 \to s_1` with frac = 1 (``"winner"``), or on every edge
       from a left to an approached node (``"trajectory"``, see
       ``_tgng_kernel._associate_trajectory``).

    eq. 2 as printed divides the second case by :math:`exp_{ij} + \beta_m frac`,
    which would shrink every well-travelled motor vector towards zero; we use
    :math:`1 + \beta_m frac`, the weighted mean that continues the first case
    at :math:`exp_{ij} = 1/\beta_m` (a test checks the continuity).

    Of Fritzke's GNG (Fig. 1) TGNG keeps the winner search (step 3, with the
    temporal second winner), the error-driven insertion (steps 5 and 9, with one
    global low-pass error and insertion at the input instead of a local error
    per node and insertion between nodes), and the Hebbian edge of step 7 (now
    directed, with experience and a motor vector). It drops step 1 (random
    initial nodes would sit in walls: the first input becomes the first node),
    step 6 (moving the winner and its neighbours would drag nodes across
    teleporters along their temporal edges and invalidate stored motor vectors),
    and step 10 (there are no local errors to decay). It keeps edge ageing
    (steps 4 and 8, ``max_age``) but not the removal of nodes left without
    edges: a place cell stays and is linked again when next visited.

    The learner has no randomness of its own: the same stream gives the same map.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.5, 0.0]])
    >>> M = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0]])
    >>> model = TGNG(theta=0.1, delta=1.0).partial_fit(X, M)
    >>> model.n_nodes_, model.n_edges_
    (4, 3)
    """

    def __init__(
        self,
        *,
        theta: float | str = "auto",
        delta: float = 0.3,
        beta_m: float = 0.05,
        association: str = "winner",
        max_age: int | None = 50,
        auto_factor: float = 0.7,
        ageing: str = "steps",
        min_share: float = 0.0,
        confidence: float = 3.0,
        confidence_share: float = 0.7,
        adapt: float = 0.05,
        stall: float = 0.02,
        neighbour_ageing: float = 0.0,
    ) -> None:
        self.theta = theta
        self.delta = delta
        self.beta_m = beta_m
        self.association = association
        self.max_age = max_age
        self.auto_factor = auto_factor
        self.ageing = ageing
        self.min_share = min_share
        self.confidence = confidence
        self.confidence_share = confidence_share
        self.adapt = adapt
        self.stall = stall
        self.neighbour_ageing = neighbour_ageing

    # ---------------------------------------------------------------- params
    @classmethod
    def _param_names(cls) -> list[str]:
        """The keyword-only parameters of ``__init__``, in order (scikit-learn's rule)."""
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values() if p.kind is p.KEYWORD_ONLY]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor parameters as a dict, read from ``__init__``'s signature.

        ``deep`` is accepted for scikit-learn compatibility (there are no sub-estimators).
        """
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> TGNG:
        """Set constructor parameters; an unknown name raises :class:`InvalidParameter`."""
        valid = self._param_names()
        for key, value in params.items():
            if key not in valid:
                raise InvalidParameter(f"unknown TGNG parameter {key!r}; valid: {sorted(valid)}")
            setattr(self, key, value)
        return self

    def validate_params(self) -> None:
        """Check the constructor parameters.

        Raises
        ------
        InvalidParameter
            Naming the first parameter out of its range (a ``ValueError``).
        """
        def bad(message: str) -> InvalidParameter:
            return InvalidParameter(message)

        if isinstance(self.theta, str):
            if self.theta != "auto":
                raise bad(f"theta must be a number > 0 or 'auto', got {self.theta!r}")
        elif not (is_real(self.theta) and math.isfinite(self.theta) and self.theta > 0):
            raise bad(f"theta must be a number > 0 or 'auto', got {self.theta!r}")
        for name in ("delta", "beta_m"):
            v = getattr(self, name)
            if not (is_real(v) and 0 < v <= 1):
                raise bad(f"{name} must be in (0, 1], got {v!r}")
        if self.association not in ASSOCIATIONS:
            raise bad(f"association must be one of {ASSOCIATIONS}, got {self.association!r}")
        age = self.max_age
        valid_age = isinstance(age, int) and not isinstance(age, bool) and age >= 1
        if age is not None and not valid_age:
            raise bad(f"max_age must be an integer >= 1 or None, got {self.max_age!r}")
        if not (is_real(self.auto_factor) and math.isfinite(self.auto_factor)
                and self.auto_factor > 0):
            raise bad(f"auto_factor must be a number > 0, got {self.auto_factor!r}")
        if self.ageing not in AGEING:
            raise bad(f"ageing must be one of {AGEING}, got {self.ageing!r}")
        for name in ("min_share", "adapt", "stall", "neighbour_ageing"):
            v = getattr(self, name)
            if not (is_real(v) and 0 <= v <= 1):
                raise bad(f"{name} must be in [0, 1], got {v!r}")
        if not (is_real(self.confidence) and math.isfinite(self.confidence)
                and 0 <= self.confidence <= MAX_CONFIDENCE):
            raise bad(f"confidence must be in [0, {MAX_CONFIDENCE}], got {self.confidence!r}")
        if not (is_real(self.confidence_share) and 0 < self.confidence_share <= 1):
            raise bad(f"confidence_share must be in (0, 1], got {self.confidence_share!r}")

    # --------------------------------------------------------------- learning
    def fit(self, sensors: ArrayLike, motors: ArrayLike | None,
            resets: ArrayLike | None = None, failed: ArrayLike | None = None) -> TGNG:
        """Forget everything learned, then :meth:`partial_fit` one stream (scikit-learn's
        ``fit``: the same stream always gives the same map)."""
        for name in list(vars(self)):
            if name.startswith("_"):
                delattr(self, name)
        return self.partial_fit(sensors, motors, resets, failed)

    def partial_fit(self, sensors: ArrayLike, motors: ArrayLike | None,
                    resets: ArrayLike | None = None,
                    failed: ArrayLike | None = None) -> TGNG:
        """Learn from a batch of consecutive readings.

        Parameters
        ----------
        sensors : array_like, shape (n, d)
            Readings, in time order.
        motors : array_like, shape (n, m) or (n,)
            ``motors[t]`` is the motor vector executed to arrive at ``sensors[t]``
            (shape (n,): one motor dimension). Rows where an episode starts are not
            used (pass zeros).
        resets : array_like of bool, shape (n,), optional
            True where a new episode starts: no edge is learned from the previous
            reading to this one. Default: no resets (the stream continues the
            previous batch).
        failed : array_like of bool, shape (n,), optional
            True where the robot knows that the motor ``motors[t]`` failed, in full or
            in part (a bumper, a slide along a wall): the step is a failed move whatever
            the input did, with any ``stall`` > 0 (0 turns the rule off, these rows
            included). Where the input did not move, as for one that ``stall`` detects,
            the whole rule applies; where it moved (a slide, noise), the contradicted
            directions are halved but the neighbours' edges do not age (see ``stall``).
            Rows that start an episode or have a zero motor are not failed moves.
            Default: none; noisy readings hide a failed move from ``stall``, not from this.

        Returns
        -------
        self

        Raises
        ------
        InvalidParameter
            On invalid parameters.
        InvalidInput
            On wrong shapes, dimensions that differ from earlier batches, values that are
            not finite or beyond ``tgng.state.MAX_VALUE`` (1e150) in magnitude, or a step
            count that would pass 2**63 - 1.

        Learning N rows in one call or in any split into several calls gives the
        identical map.
        """
        self.validate_params()
        if motors is None:  # worded as scikit-learn's checks expect of a missing target
            raise InvalidInput("motors are missing: TGNG requires y to be passed, but the "
                               "target y is None (y is the motor stream)")
        if hasattr(sensors, "toarray") or hasattr(motors, "toarray"):
            raise InvalidInput("sparse input is not supported: pass dense arrays")
        try:
            X, M = np.asarray(sensors), np.asarray(motors)
            if np.iscomplexobj(X) or np.iscomplexobj(M):
                raise InvalidInput("Complex data not supported: pass real numbers")
            X = np.ascontiguousarray(X, dtype=np.float64)
            M = np.ascontiguousarray(M, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InvalidInput):
                raise
            raise InvalidInput(f"sensors and motors must be arrays of numbers: {exc}") from None
        if M.ndim == 1:  # one motor dimension
            M = M.reshape(-1, 1)
        if X.ndim != 2 or X.shape[1] < 1:
            raise InvalidInput(f"sensors must be a 2-D array (n, d), got shape {X.shape}")
        if M.ndim != 2 or M.shape[0] != X.shape[0] or M.shape[1] < 1:
            raise InvalidInput(
                f"motors must be a 2-D array with one row per reading ({X.shape[0]}), "
                f"got shape {M.shape}"
            )
        R, F = _row_flags(resets, X.shape[0], "resets"), _row_flags(failed, X.shape[0], "failed")
        if not np.all(np.isfinite(X)):
            raise InvalidInput("sensors contain NaN or infinity")
        if not np.all(np.isfinite(M)):
            raise InvalidInput("motors contain NaN or infinity")
        for what, a in (("sensors", X), ("motors", M)):
            if a.size and np.abs(a).max() > MAX_VALUE:
                raise InvalidInput(f"{what} hold a value beyond {MAX_VALUE:g} in magnitude")
        if not hasattr(self, "_W"):
            self._allocate(X.shape[1], M.shape[1])
        elif X.shape[1] != self._W.shape[1] or M.shape[1] != self._mv.shape[2]:
            raise InvalidInput(
                f"this map has sensor dimension {self._W.shape[1]} and motor dimension "
                f"{self._mv.shape[2]}, got {X.shape[1]} and {M.shape[1]}"
            )
        if X.shape[0] > MAX_COUNT - int(self._prev[1]):
            raise InvalidInput(f"the step count would pass {MAX_COUNT}")
        theta = 0.0 if self.theta == "auto" else float(self.theta)
        kappa = float(self.auto_factor) if self.theta == "auto" else 0.0
        max_age = math.inf if self.max_age is None else float(self.max_age)
        start = 0
        while start < X.shape[0]:
            done, code = _k.learn(
                X, M, R, F, start, theta, kappa, float(self.delta), float(self.beta_m),
                self.association == "trajectory", max_age, self.ageing == "transitions",
                float(self.adapt), float(self.stall), float(self.neighbour_ageing),
                self._W, self._adj, self._adj_edge, self._degree, self._ends, self._eid,
                self._exp, self._mv, self._age, self._counts, self._scalars, self._prev,
                self._prev_x, self._node_dirty, self._edge_dirty, self._cand, self._delta_d,
                self._INDEX_MIN_NODES if X.shape[1] >= 2 else 0, self._grid_h, self._gnext,
                self._gcell, self._hkeys, self._hhead, self._gint,
            )
            start += done
            if code:
                self._grow(code)
        return self

    # ------------------------------------------------------------ storage
    def _allocate(self, d: int, m: int, nodes: int = 256, degree: int = 16,
                  edges: int | None = None) -> None:
        edges = 4 * nodes if edges is None else edges
        self._W = np.zeros((nodes, d))
        self._adj = np.full((nodes, degree), -1, dtype=np.int64)
        self._adj_edge = np.full((nodes, degree), -1, dtype=np.int64)
        self._degree = np.zeros(nodes, dtype=np.int64)
        self._node_dirty = np.zeros(nodes, dtype=np.uint8)
        self._ends = np.zeros((edges, 2), dtype=np.int64)
        self._eid = np.zeros(edges, dtype=np.int64)
        self._exp = np.zeros((edges, 2))
        self._mv = np.zeros((edges, 2, m))
        self._age = np.zeros(edges)
        self._edge_dirty = np.zeros(edges, dtype=np.uint8)
        self._counts = np.zeros(3, dtype=np.int64)
        self._scalars = np.zeros(3)
        self._prev = np.array([-1, 0], dtype=np.int64)
        self._prev_x = np.zeros(d)
        self._removed: list[np.ndarray] = []  # ids of removed edges compaction dropped
        # The winner-search grid (tgng._grid), built by the kernel's FULL_INDEX request.
        self._grid_h = 1.0
        self._gnext = np.full(nodes, -1, dtype=np.int64)
        self._gcell = np.zeros((nodes, 2), dtype=np.int64)
        self._hkeys = np.zeros((2, 2), dtype=np.int64)
        self._hhead = np.full(2, -1, dtype=np.int64)
        self._gint = np.zeros(4, dtype=np.int64)
        self._scratch(degree)

    def _scratch(self, degree: int) -> None:
        self._cand = np.zeros(degree + 2, dtype=np.int64)
        self._delta_d = np.zeros(degree + 2)

    def _grow(self, code: int) -> None:
        def bigger(a: np.ndarray, n: int, axis: int = 0, fill: float = 0) -> np.ndarray:
            shape = list(a.shape)
            shape[axis] = n
            out = np.full(shape, fill, dtype=a.dtype)
            out[tuple(slice(0, s) for s in a.shape)] = a
            return out

        if code == _k.FULL_NODES:
            n = 2 * self._W.shape[0]
            self._W = bigger(self._W, n)
            self._adj = bigger(self._adj, n, fill=-1)
            self._adj_edge = bigger(self._adj_edge, n, fill=-1)
            self._degree = bigger(self._degree, n)
            self._node_dirty = bigger(self._node_dirty, n)
            self._gnext = bigger(self._gnext, n, fill=-1)
            self._gcell = bigger(self._gcell, n)
        elif code == _k.FULL_EDGES:
            self._compact_edges()
            if self._counts[1] > self._ends.shape[0] // 2:
                n = 2 * self._ends.shape[0]
                self._ends = bigger(self._ends, n)
                self._eid = bigger(self._eid, n)
                self._exp = bigger(self._exp, n)
                self._mv = bigger(self._mv, n)
                self._age = bigger(self._age, n)
                self._edge_dirty = bigger(self._edge_dirty, n)
        elif code == _k.FULL_INDEX:
            self._build_index()
        elif code == _k.FULL_DEGREE:
            n = 2 * self._adj.shape[1]
            self._adj = bigger(self._adj, n, axis=1, fill=-1)
            self._adj_edge = bigger(self._adj_edge, n, axis=1, fill=-1)
            self._scratch(n)

    #: Nodes from which the winner search uses the grid of tgng._grid rather than a scan (it
    #: finds the scan's winner, ties included). On 1M-step teleporter maps the grid from 256
    #: nodes learns 2.6-3.2 times as fast as from 1,024 (x,y: about 900 nodes, 1.30 -> 0.44 s;
    #: distance sensors: about 950, 4.06 -> 0.97 s), the same state bit for bit.
    _INDEX_MIN_NODES = 256

    def _build_index(self) -> None:
        """(Re)build the winner-search grid for the current nodes: cells of about one node
        each over the first two coordinates, a hash table for twice as many nodes."""
        n = int(self._counts[0])
        w = self._W[:n, :2]
        span = np.ptp(w, axis=0)
        area = float(span[0] * span[1])
        h = math.sqrt(area / n) if area > 0 else float(span.max()) / n
        self._grid_h = h if math.isfinite(h) and h > 0 else 1.0
        size = 1 << int(8 * n).bit_length()
        self._hkeys = np.zeros((size, 2), dtype=np.int64)
        self._hhead = np.full(size, -1, dtype=np.int64)
        ok = _grid.grid_build(self._W, n, self._grid_h, self._gnext, self._gcell, self._hkeys,
                              self._hhead, self._gint)
        self._gint[3] = 0 if ok else 1  # a failed build is tried again when the nodes double

    def _compact_edges(self) -> None:
        """Drop the slots of removed edges, keeping the order (and ids) of the others."""
        used = self._counts[1]
        alive = self._ends[:used, 0] >= 0
        # A removed edge still flagged has not been reported by take_changes(): keep its id.
        self._removed.append(self._eid[:used][~alive & (self._edge_dirty[:used] > 0)].copy())
        new_id = np.cumsum(alive) - 1
        kept = int(alive.sum())
        for a in (self._ends, self._eid, self._exp, self._mv, self._age, self._edge_dirty):
            a[:kept] = a[:used][alive]
            a[kept:used] = 0
        linked = self._adj_edge >= 0
        self._adj_edge[linked] = new_id[self._adj_edge[linked]]
        self._counts[1] = kept

    def _alive(self) -> np.ndarray:
        """Which of the edge slots in use hold an edge not removed (removal marks ends -1)."""
        self._check_fitted()
        alive: np.ndarray = self._ends[: self._counts[1], 0] >= 0
        return alive

    def _live(self, a: np.ndarray) -> np.ndarray:
        """The rows of an edge array that belong to edges not removed, in creation order."""
        alive = self._alive()
        rows: np.ndarray = a[: len(alive)][alive]
        return rows

    def take_changes(self) -> StateChanges:
        """What changed since the learner was restored (or created) or last asked, and forget it.

        This is what a store writes after an ingest: the nodes added or moved, the edges added
        or learned, the edges that only aged (by stable id: most of them, as GNG ages every
        edge of each winner), and the ids of edges removed.

        Raises
        ------
        NotFittedError
            Before anything is learned or restored.
        """
        alive = self._alive()
        n, used = int(self._counts[0]), len(alive)
        nodes = np.flatnonzero(self._node_dirty[:n] & _k.CHANGED).astype(np.int64)
        # An edge is flagged itself where it was added, learned, halved or forgotten by a failed
        # move, or removed: whatever changes its ends, experience or motors; an edge not
        # flagged with an AGED end (one that won a step, or was aged as the winner's or a
        # pushed node's neighbour) changed at most its age.
        aged = (self._node_dirty & _k.AGED) > 0
        ends = np.where(alive[:, None], self._ends[:used], 0)
        dirty = self._edge_dirty[:used] > 0
        only_aged = alive & ~dirty & (aged[ends[:, 0]] | aged[ends[:, 1]])
        removed = np.concatenate([*self._removed, self._eid[:used][dirty & ~alive]])
        changes = StateChanges(nodes=nodes, edges=self._eid[:used][dirty & alive],
                               aged=self._eid[:used][only_aged],
                               removed=np.sort(removed).astype(np.int64))
        self._node_dirty[:] = 0
        self._edge_dirty[:] = 0
        self._removed = []
        return changes

    # ------------------------------------------------------- learned state
    def _check_fitted(self) -> None:
        if not hasattr(self, "_W"):
            raise NotFittedError(
                "this TGNG has not learned anything yet; call partial_fit first"
            )

    @property
    def nodes_(self) -> np.ndarray:
        self._check_fitted()
        return self._W[: self._counts[0]]

    @property
    def edges_(self) -> np.ndarray:
        return self._live(self._ends)

    @property
    def edge_ids_(self) -> np.ndarray:
        return self._live(self._eid)

    @property
    def experience_(self) -> np.ndarray:
        return self._live(self._exp)

    @property
    def motors_(self) -> np.ndarray:
        return self._live(self._mv)

    @property
    def age_(self) -> np.ndarray:
        return self._live(self._age)

    @property
    def error_(self) -> float:
        self._check_fitted()
        return float(self._scalars[0])

    @property
    def input_change_(self) -> float:
        self._check_fitted()
        return float(self._scalars[1])

    @property
    def previous_winner_(self) -> int:
        self._check_fitted()
        return int(self._prev[0])

    @property
    def n_steps_(self) -> int:
        self._check_fitted()
        return int(self._prev[1])

    @property
    def n_nodes_(self) -> int:
        self._check_fitted()
        return int(self._counts[0])

    @property
    def n_edges_(self) -> int:
        return int(np.count_nonzero(self.experience_.sum(axis=1) > 0))

    @property
    def n_features_in_(self) -> int:
        self._check_fitted()
        return int(self._W.shape[1])

    def graph(self) -> SensorimotorGraph:
        """The learned map as an immutable graph of traversable directed edges."""
        self._check_fitted()
        return SensorimotorGraph.from_edges(
            self.nodes_, self.edges_, self.experience_, self.motors_,
            min_share=float(self.min_share), confidence=float(self.confidence),
            confidence_share=float(self.confidence_share))

    # ------------------------------------------------------ export / restore
    def get_state(self) -> TGNGState:
        """Everything needed to continue learning bit-for-bit (arrays are copies).

        Raises
        ------
        NotFittedError
            Before anything is learned or restored.
        """
        alive = self._alive()  # boolean indexing copies: the state adopts the arrays
        n, used = int(self._counts[0]), len(alive)
        return TGNGState.adopt(
            params=self.get_params(),
            sensor_dim=int(self._W.shape[1]),
            motor_dim=int(self._mv.shape[2]),
            nodes=self._W[:n].copy(),
            edge_ids=self._eid[:used][alive],
            edges=self._ends[:used][alive],
            experience=self._exp[:used][alive],
            motors=self._mv[:used][alive],
            age=self._age[:used][alive],
            next_edge_id=int(self._counts[2]),
            error=float(self._scalars[0]),
            previous_winner=int(self._prev[0]),
            previous_input=self._prev_x.copy() if n else None,
            n_steps=int(self._prev[1]),
            input_change=float(self._scalars[1]),
            n_changes=float(self._scalars[2]),
        )

    @classmethod
    def from_state(cls, state: TGNGState) -> TGNG:
        """A learner that continues ``state`` exactly (:meth:`get_state`'s inverse).

        Nothing is marked changed (see :meth:`take_changes`): the state is taken as stored.

        Raises
        ------
        InvalidState
            If the state breaks one of its invariants (:meth:`TGNGState.validate`).
        """
        if not isinstance(state, TGNGState):
            raise InvalidState(f"expected a TGNGState, got {type(state).__name__}")
        state.validate()
        model = cls(**state.learner_params())
        N, d = state.nodes.shape
        E, m = len(state.edge_ids), state.motor_dim
        edges = state.edges
        degree = np.bincount(edges.ravel(), minlength=N) if E else np.zeros(N, dtype=np.int64)
        max_deg = max(16, 1 << int(degree.max(initial=0) + 2).bit_length())
        cap_n = max(256, 2 * N)
        model._allocate(d, m, nodes=cap_n, degree=max_deg, edges=max(4 * cap_n, 2 * E))
        model._W[:N] = state.nodes
        model._ends[:E] = edges
        model._eid[:E] = state.edge_ids
        model._exp[:E] = state.experience
        model._mv[:E] = state.motors
        model._age[:E] = state.age
        _fill_adjacency(edges, degree, model._adj, model._adj_edge)
        model._degree[:N] = degree
        model._counts[:] = (N, E, state.next_edge_id)
        model._scalars[:] = (state.error, state.input_change, state.n_changes)
        model._prev[:] = (state.previous_winner, state.n_steps)
        if state.previous_input is not None:
            model._prev_x[:] = state.previous_input
        return model

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"TGNG({args})"

    def __sklearn_is_fitted__(self) -> bool:
        """Whether anything was learned or restored (scikit-learn's ``check_is_fitted``)."""
        return hasattr(self, "_W")

    def __sklearn_tags__(self) -> Any:
        """scikit-learn's estimator tags (read only by scikit-learn, which is not a dependency):
        an unsupervised estimator whose "target" is the motor stream, dense input only."""
        from sklearn.utils import Tags, TargetTags  # noqa: PLC0415 - only sklearn calls this

        return Tags(estimator_type=None, target_tags=TargetTags(required=True),
                    transformer_tags=None, regressor_tags=None, classifier_tags=None)


def _fill_adjacency(edges: np.ndarray, degree: np.ndarray, adj: np.ndarray,
                    adj_edge: np.ndarray) -> None:
    """Each node's neighbours and edge slots in edge-creation order, as the kernel keeps them.

    Row ``u`` of ``adj`` / ``adj_edge`` gets, for every edge ``e = [u, v]`` or ``[v, u]`` in
    order, ``v`` and ``e``: what adding the edges one after the other gives, by one stable sort
    of the edges' ends instead of a Python loop over the edges.

    Parameters
    ----------
    edges : ndarray of int64, shape (E, 2)
    degree : ndarray of int64, shape (N,)
        Edges per node (``np.bincount(edges.ravel(), minlength=N)``).
    adj, adj_edge : ndarray of int64, shape (>= N, >= degree.max())
        Filled in place (the slots beyond each node's degree are left as they are).
    """
    if not len(edges):
        return
    node = edges.ravel()  # u0, v0, u1, v1, ...: each edge's ends in the loop's order
    other = edges[:, ::-1].ravel()
    order = np.argsort(node, kind="stable")
    first = np.zeros(len(degree), dtype=np.int64)
    np.cumsum(degree[:-1], out=first[1:])
    slot = np.arange(len(node)) - np.repeat(first, degree)
    adj[node[order], slot] = other[order]
    adj_edge[node[order], slot] = order // 2
