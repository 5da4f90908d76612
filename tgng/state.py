r"""The learner's state, owned by the library: everything needed to continue learning exactly.

:class:`TGNGState` is what :meth:`tgng.learner.TGNG.get_state` returns and
:meth:`tgng.learner.TGNG.from_state` reads, what the service persists (nodes and edges as rows,
the rest as one JSON object) and what a map snapshot carries. Every other representation maps to
and from it, and nothing else restates its fields.

Edges carry *stable ids*: an edge keeps the id it was created with until it is removed, and ids
are never reused, so a store can key its rows by id and an edge removed by ageing moves no other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from functools import reduce
from numbers import Real
from operator import iconcat
from typing import Any, ClassVar

import numpy as np

from tgng.exceptions import InvalidState

__all__ = ["STATE_VERSION", "MAX_COUNT", "MAX_NODES", "MAX_VALUE", "ABSENT_PARAMS", "TGNGState",
           "StateChanges", "learned_params"]

#: Version of the state layout (1: edges without ids; 2: stable edge ids).
STATE_VERSION = 2
#: Largest step count and edge id a state may hold: counts are stored in signed 64-bit columns.
MAX_COUNT = 2**63 - 1
#: Largest node count: node indices are stored in signed 32-bit columns.
MAX_NODES = 2**31 - 1
#: Largest magnitude of a reading or motor value. Squared Euclidean distances between readings
#: of up to 4096 values this large stay below float64's maximum (4096 * (2e150)**2 < 1.8e308),
#: so the winner search can never overflow to infinity (and find no winner).
MAX_VALUE = 1e150
#: The learner parameters a stored state may lack, with the value it was learned with: each
#: was added after states were first stored, or its default changed since, and a state that
#: does not name it was learned with the value of its time (for a mechanism added later:
#: without it, the paper's learner), whatever the learner's default is today.
#: :meth:`TGNGState.learner_params` fills them in.
ABSENT_PARAMS: Mapping[str, Any] = {"theta": 0.4, "min_share": 0.0, "confidence": 0.0,
                                    "confidence_share": 0.7, "adapt": 0.0, "stall": 0.0,
                                    "auto_factor": 0.8, "neighbour_ageing": 0.0}


def learned_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters a map stored with ``params`` was learned with: ``params``, and for each
    parameter of :data:`ABSENT_PARAMS` it does not name, the value given there."""
    return {**ABSENT_PARAMS, **params}


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class TGNGState:
    r"""A TGNG learner's complete state (read-only arrays).

    Attributes
    ----------
    params : dict
        The constructor parameters of :class:`tgng.learner.TGNG`.
    sensor_dim, motor_dim : int
        :math:`d`, the length of a reading, and :math:`m`, of a motor vector.
    nodes : ndarray of float64, shape (N, d)
        Node prototypes, in insertion order (node ``i`` is row ``i``).
    edge_ids : ndarray of int64, shape (E,)
        Stable id of each edge, strictly increasing (creation order).
    edges : ndarray of int64, shape (E, 2)
        The two nodes ``[u, v]`` of each edge.
    experience : ndarray of float64, shape (E, 2)
        :math:`exp_{uv}` and :math:`exp_{vu}`, the update fractions received per direction.
    motors : ndarray of float64, shape (E, 2, m)
        Mean motor vectors :math:`mv_{uv}` and :math:`mv_{vu}` (eq. 2).
    age : ndarray of float64, shape (E,)
        GNG edge age (steps 4 and 8).
    next_edge_id : int
        The id the next new edge gets (greater than every id ever given).
    error : float
        :math:`\epsilon`, the global error (eq. 1).
    previous_winner : int
        The last winner, or -1 (no reading yet, or an episode starts next).
    previous_input : ndarray of float64, shape (d,), or None
        The last reading (None while there are no nodes).
    n_steps : int
        Readings learned so far.
    input_change, n_changes : float
        The running median of the input change per step behind ``theta="auto"`` (and
        ``stall``), and how many changes it has seen.
    """

    params: Mapping[str, Any]
    sensor_dim: int
    motor_dim: int
    nodes: np.ndarray
    edge_ids: np.ndarray
    edges: np.ndarray
    experience: np.ndarray
    motors: np.ndarray
    age: np.ndarray
    next_edge_id: int = 0
    error: float = 0.0
    previous_winner: int = -1
    previous_input: np.ndarray | None = None
    n_steps: int = 0
    input_change: float = 0.0
    n_changes: float = 0.0
    version: int = field(default=STATE_VERSION)

    #: Per-node and per-edge arrays; every other field is a scalar (or the previous input).
    NODE_FIELDS: ClassVar[tuple[str, ...]] = ("nodes",)
    EDGE_FIELDS: ClassVar[tuple[str, ...]] = ("edge_ids", "edges", "experience", "motors", "age")

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "params", dict(self.params))
        # Copies, unless the arrays were made for this state alone (:meth:`adopt`).
        own = np.asarray if getattr(self, "_adopting", False) else np.array
        for name in (*self.NODE_FIELDS, *self.EDGE_FIELDS):
            set_(self, name, _frozen(own(getattr(self, name))))
        if self.previous_input is not None:
            set_(self, "previous_input", _frozen(own(self.previous_input)))

    @classmethod
    def adopt(cls, **fields: Any) -> TGNGState:
        """A state that takes its arrays as they are, without copying them: for a caller that
        made them for this state and keeps no reference (the learner's ``get_state``)."""
        state = cls.__new__(cls)
        object.__setattr__(state, "_adopting", True)
        try:
            cls.__init__(state, **fields)
        finally:
            object.__delattr__(state, "_adopting")
        return state

    # ------------------------------------------------------------ construction
    @classmethod
    def empty(cls, sensor_dim: int, motor_dim: int, params: Mapping[str, Any]) -> TGNGState:
        """The state of a learner that has seen nothing (no nodes, no edges)."""
        return cls(
            params=params,
            sensor_dim=int(sensor_dim),
            motor_dim=int(motor_dim),
            nodes=np.zeros((0, int(sensor_dim))),
            edge_ids=np.zeros(0, dtype=np.int64),
            edges=np.zeros((0, 2), dtype=np.int64),
            experience=np.zeros((0, 2)),
            motors=np.zeros((0, 2, int(motor_dim))),
            age=np.zeros(0),
        )

    # ------------------------------------------------------------ properties
    @property
    def n_nodes(self) -> int:
        """How many nodes there are."""
        return int(self.nodes.shape[0])

    @property
    def n_edges(self) -> int:
        """How many edges have experience in at least one direction."""
        return int(np.count_nonzero(np.any(self.experience > 0, axis=1)))

    def edge_rows(self, ids: np.ndarray) -> np.ndarray:
        """Positions of the edges with these ids (each must be an id of this state).

        Raises
        ------
        KeyError
            If an id is not one of this state's.
        """
        ids = np.asarray(ids, dtype=np.int64)
        pos = np.searchsorted(self.edge_ids, ids)
        ok = pos < len(self.edge_ids)
        ok[ok] = self.edge_ids[pos[ok]] == ids[ok]
        if not ok.all():
            raise KeyError(f"edge ids not in the state: {ids[~ok][:5].tolist()}")
        return pos

    def learner_params(self) -> dict[str, Any]:
        """The parameters the state was learned with (:func:`learned_params` of ``params``)."""
        return learned_params(self.params)

    # ------------------------------------------------------------ invariants
    def validate(self) -> TGNGState:
        """Check every invariant; return ``self``.

        The parameters are the learner's valid ones; arrays have their shapes and dtypes; every
        number is finite (experience, ages and the error non-negative); edges join two distinct
        existing nodes, at most one edge per pair; edge ids are strictly increasing and below
        ``next_edge_id``; the previous winner is a node or -1; counts fit their 64-bit (steps,
        edge ids) and 32-bit (nodes) columns; a state without nodes has no edges, steps or
        previous reading.

        Raises
        ------
        InvalidState
            Naming the first invariant broken.
        """
        from tgng.learner import TGNG  # the learner validates its own parameters

        try:
            TGNG(**self.learner_params()).validate_params()
        except (TypeError, ValueError) as exc:
            raise InvalidState(f"params: {exc}") from None
        d, m = self.sensor_dim, self.motor_dim
        for name, value in (("sensor_dim", d), ("motor_dim", m)):
            if not (_is_int(value) and value >= 1):
                raise InvalidState(f"{name} must be an integer >= 1, got {value!r}")
        N, E = self.n_nodes, len(self.edge_ids)
        if N > MAX_NODES:
            raise InvalidState(f"at most {MAX_NODES} nodes, got {N}")
        shapes = {
            "nodes": (N, d),
            "edge_ids": (E,),
            "edges": (E, 2),
            "experience": (E, 2),
            "motors": (E, 2, m),
            "age": (E,),
        }
        for name, shape in shapes.items():
            a = getattr(self, name)
            kind = "i" if name in ("edge_ids", "edges") else "f"
            if a.shape != shape or a.dtype.kind != kind or a.dtype.itemsize != 8:
                raise InvalidState(
                    f"{name} must be {'int64' if kind == 'i' else 'float64'} of shape "
                    f"{list(shape)}, got {a.dtype} {list(a.shape)}"
                )
            if kind == "f" and not np.isfinite(a).all():
                raise InvalidState(f"{name} holds a number that is not finite")
            if name in ("nodes", "motors") and a.size and np.abs(a).max() > MAX_VALUE:
                raise InvalidState(f"{name} holds a value beyond {MAX_VALUE:g} in magnitude")
        if (self.experience < 0).any() or (self.age < 0).any():
            raise InvalidState("experience and age must be >= 0")
        if E:
            if self.edges.min() < 0 or self.edges.max() >= N:
                raise InvalidState("edges refer to missing nodes")
            if (self.edges[:, 0] == self.edges[:, 1]).any():
                raise InvalidState("an edge loops on one node")
            # One int64 key per unordered pair (node ids < 2**31): sorting 1-D keys is several
            # times faster than np.unique over rows.
            lo, hi = self.edges.min(axis=1), self.edges.max(axis=1)
            keys = np.sort(lo * np.int64(N) + hi)
            if (keys[1:] == keys[:-1]).any():
                raise InvalidState("two edges join the same pair of nodes")
            if self.edge_ids[0] < 0 or (E > 1 and (np.diff(self.edge_ids) <= 0).any()):
                raise InvalidState("edge_ids must be >= 0 and strictly increasing")
        if not (_is_int(self.next_edge_id) and 0 <= self.next_edge_id <= MAX_COUNT):
            raise InvalidState(f"next_edge_id must be an integer in [0, {MAX_COUNT}]")
        if E and self.edge_ids[-1] >= self.next_edge_id:
            raise InvalidState("edge ids must be below next_edge_id")
        if not (_is_int(self.n_steps) and 0 <= self.n_steps <= MAX_COUNT):
            raise InvalidState(f"n_steps must be an integer in [0, {MAX_COUNT}]")
        if not (_is_int(self.previous_winner) and -1 <= self.previous_winner < N):
            raise InvalidState("previous_winner must be -1 or a node")
        for name in ("error", "input_change", "n_changes"):
            v = getattr(self, name)
            if not (is_real(v) and math.isfinite(v) and v >= 0):
                raise InvalidState(f"{name} must be a finite number >= 0, got {v!r}")
        prev = self.previous_input
        if N == 0:
            if E or self.n_steps or self.previous_winner != -1 or prev is not None:
                raise InvalidState(
                    "a state without nodes has no edges, steps, previous winner or input"
                )
        elif (prev is None or prev.shape != (d,) or not np.isfinite(prev).all()
              or np.abs(prev).max() > MAX_VALUE):
            raise InvalidState(f"previous_input must be {d} finite numbers within "
                               f"{MAX_VALUE:g} in magnitude")
        if self.version != STATE_VERSION:
            raise InvalidState(f"unsupported state version {self.version!r}")
        return self

    # ------------------------------------------------------------ comparison
    def same_as(self, other: TGNGState) -> bool:
        """Whether both states are equal bit for bit (arrays by value and dtype)."""
        return not self.differences(other)

    def differences(self, other: TGNGState) -> list[str]:
        """Names of the fields in which two states differ (empty: bit-identical)."""
        out = []
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                same = (
                    isinstance(a, np.ndarray)
                    and isinstance(b, np.ndarray)
                    and a.dtype == b.dtype
                    and a.shape == b.shape
                    and a.tobytes() == b.tobytes()
                )
            else:
                same = a == b and type(a) is type(b)
            if not same:
                out.append(f.name)
        return out

    # ------------------------------------------------------------ JSON
    def scalars(self) -> dict[str, Any]:
        """Every field but the node and edge arrays, as JSON values (floats exact by repr)."""
        prev = self.previous_input
        return {
            "version": self.version,
            "params": dict(self.params),
            "sensor_dim": self.sensor_dim,
            "motor_dim": self.motor_dim,
            "next_edge_id": self.next_edge_id,
            "error": self.error,
            "previous_winner": self.previous_winner,
            "previous_input": None if prev is None else prev.tolist(),
            "n_steps": self.n_steps,
            "input_change": self.input_change,
            "n_changes": self.n_changes,
        }

    def to_json(self) -> dict[str, Any]:
        """The whole state as JSON values; :meth:`from_json` reads it back bit for bit."""
        return self.scalars() | {name: getattr(self, name).tolist() for name in
                                 (*self.NODE_FIELDS, *self.EDGE_FIELDS)}

    @classmethod
    def from_json(cls, obj: Any) -> TGNGState:
        """A validated state from :meth:`to_json` output (version 1, without edge ids, too).

        Only JSON numbers are accepted where numbers belong (no strings, no booleans), integers
        where integers belong.

        Raises
        ------
        InvalidState
            If a field is missing, of the wrong type or shape, or an invariant is broken.
        """
        if not isinstance(obj, dict):
            raise InvalidState("a state is a JSON object")
        version = obj.get("version", 1)
        if version not in (1, STATE_VERSION):
            raise InvalidState(f"unsupported state version {version!r}")
        get = _Getter(obj)
        d, m = get.integer("sensor_dim"), get.integer("motor_dim")
        if d < 1 or m < 1:
            raise InvalidState("sensor_dim and motor_dim must be >= 1")
        edges = get.array("edges", (-1, 2), int)
        E = len(edges)
        if version == 1:  # ids were positions in creation order
            edge_ids, next_id = np.arange(E, dtype=np.int64), E
        else:
            edge_ids, next_id = get.array("edge_ids", (E,), int), get.integer("next_edge_id")
        params = obj.get("params")
        if not isinstance(params, dict):
            raise InvalidState("params must be an object")
        prev = obj.get("previous_input")
        # Every array was made here (see _Getter.array), so the state takes them uncopied.
        state = cls.adopt(
            params=params,
            sensor_dim=d,
            motor_dim=m,
            nodes=get.array("nodes", (-1, d), float),
            edge_ids=edge_ids,
            edges=edges,
            experience=get.array("experience", (E, 2), float),
            motors=get.array("motors", (E, 2, m), float),
            age=get.array("age", (E,), float),
            next_edge_id=next_id,
            error=get.number("error"),
            previous_winner=get.integer("previous_winner"),
            previous_input=None if prev is None else get.array("previous_input", (d,), float),
            n_steps=get.integer("n_steps"),
            input_change=get.number("input_change", 0.0),
            n_changes=get.number("n_changes", 0.0),
        )
        return state.validate()


@dataclass(frozen=True)
class StateChanges:
    """What a learner changed since it was restored or last asked (see ``TGNG.take_changes``).

    Attributes
    ----------
    nodes : ndarray of int64
        Indices of nodes added or changed, ascending.
    edges : ndarray of int64
        Ids of live edges added, learned (age reset; experience and motors changed too, but
        for a trajectory share too small to move them), or halved or forgotten by a failed
        move, ascending: a store writes them whole.
    removed : ndarray of int64
        Ids of edges removed (possibly some added and removed since, never stored).
    aged : ndarray of int64
        Ids of live edges of which at most the age changed (ends, experience and motors as
        before: an end won a step or was aged as a neighbour), ascending; none of them in
        ``edges``. Empty by default, which leaves every changed edge to ``edges``.
    """

    nodes: np.ndarray
    edges: np.ndarray
    removed: np.ndarray
    aged: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def _is_int(v: Any) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def is_real(v: object) -> bool:
    """A real number (``numbers.Real``: int, float, numpy scalars, Fraction) but not a bool.

    A function rather than an inline ``isinstance``: for mypy a ``float`` attribute is never
    a ``Real`` (typeshed does not register float), which would make the checks after it
    look unreachable, and ``0 < v`` does not type-check for a ``Real``.
    """
    return isinstance(v, Real) and not isinstance(v, bool)


class _Getter:
    """Strict readers of one JSON object's fields, raising InvalidState naming the field."""

    def __init__(self, obj: dict[str, Any]) -> None:
        self.obj = obj

    def _get(self, key: str, default: Any = ...) -> Any:
        if key not in self.obj:
            if default is ...:
                raise InvalidState(f"{key} is missing")
            return default
        return self.obj[key]

    def integer(self, key: str) -> int:
        v = self._get(key)
        if type(v) is not int or not -MAX_COUNT - 1 <= v <= MAX_COUNT:
            raise InvalidState(f"{key} must be an integer that fits in 64 bits, got {v!r}")
        return v

    def number(self, key: str, default: Any = ...) -> float:
        v = self._get(key, default)
        if type(v) not in (int, float):
            raise InvalidState(f"{key} must be a number, got {v!r}")
        try:
            f = float(v)
        except OverflowError:
            f = math.inf
        if not math.isfinite(f):
            raise InvalidState(f"{key} must be finite")
        return f

    def array(self, key: str, shape: tuple[int, ...], kind: type) -> np.ndarray:
        """A nested list of numbers of ``shape`` (-1: any length) as float64 or int64."""
        value = self._get(key)
        flat = _flatten(value, len(shape))
        message = f"{key} must be {'integers' if kind is int else 'numbers'} of shape {shape}"
        if flat is None:
            raise InvalidState(message)
        items, dims = flat
        if 0 in dims:  # an empty array: the lengths below an empty level are unknowable
            dims = [0 if s == -1 else s for s in shape]
            if 0 not in dims or items:
                raise InvalidState(message)
            return np.zeros(dims, dtype=np.int64 if kind is int else np.float64)
        if len(dims) != len(shape) or any(s not in (-1, n) for s, n in zip(shape, dims,
                                                                           strict=True)):
            raise InvalidState(message + f", got shape {tuple(dims)}")
        allowed = {int} if kind is int else {int, float}
        if not set(map(type, items)) <= allowed:
            raise InvalidState(message)
        try:  # the values are Python ints and floats only (checked above), so fromiter
            # converts each exactly as np.array would, in two thirds of its time
            out = np.fromiter(items, dtype=np.int64 if kind is int else np.float64,
                              count=len(items))
        except OverflowError:
            raise InvalidState(f"{key} holds a number too large") from None
        if kind is float and not np.isfinite(out).all():
            raise InvalidState(f"{key} holds a number that is not finite")
        return out.reshape(dims)


def _flatten(value: Any, depth: int) -> tuple[list[Any], list[int]] | None:
    """The leaves of a rectangular nested list of ``depth`` levels and its shape, or None."""
    level = [value]
    dims = []
    for _ in range(depth):
        # C-level passes (no Python code per item): the leaves' parents are millions of lists.
        if not set(map(type, level)) <= {list}:
            return None
        lengths = set(map(len, level))
        if len(lengths) > 1:
            return None
        dims.append(lengths.pop() if lengths else 0)
        level = concatenated(level)
    return level, dims


def concatenated(lists: list[list[Any]]) -> list[Any]:
    """The items of a list of lists, in order, in one new list: ``list.extend`` by each in
    turn, called from C (``operator.iconcat``), which copies each short list at once where
    ``list(chain.from_iterable(lists))`` takes its items one by one (40% of the time less for
    the hundreds of thousands of pairs of a large map's state)."""
    return reduce(iconcat, lists, [])
