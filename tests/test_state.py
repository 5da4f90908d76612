"""TGNGState: the invariants validate() checks, and the strict JSON reader."""

import json
from dataclasses import replace

import numpy as np
import pytest

from tgng.exceptions import InvalidState
from tgng.learner import TGNG
from tgng.state import MAX_COUNT, STATE_VERSION, TGNGState
from tgng.world import explore


@pytest.fixture(scope="module")
def state() -> TGNGState:
    traj = explore("teleport", 3_000, seed=0)
    return TGNG().partial_fit(traj.sensors, traj.motors, traj.resets).get_state().validate()


def test_empty_state_is_valid_and_learns_like_a_fresh_learner():
    empty = TGNGState.empty(2, 2, TGNG().get_params()).validate()
    assert empty.n_nodes == 0 and empty.n_edges == 0 and empty.next_edge_id == 0
    traj = explore("empty", 500, seed=1)
    a = TGNG.from_state(empty).partial_fit(traj.sensors, traj.motors, traj.resets)
    b = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets)
    assert a.get_state().differences(b.get_state()) == []


def test_arrays_are_read_only_copies(state):
    assert not state.nodes.flags.writeable and not state.motors.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        state.age[0] = 1.0
    nodes = np.zeros((0, 2))
    mine = TGNGState.empty(2, 2, TGNG().get_params())
    copied = replace(mine, nodes=nodes)
    adopted = TGNGState.adopt(**{f: getattr(copied, f) for f in ("params", "sensor_dim",
                                 "motor_dim", "edge_ids", "edges", "experience", "motors",
                                 "age")}, nodes=nodes)
    assert copied.nodes is not nodes and adopted.nodes is nodes  # adopt takes them as they are
    assert adopted.differences(copied) == [] and not nodes.flags.writeable


def _swap(a: np.ndarray, k: int, value) -> np.ndarray:
    a = a.copy()
    a.flat[k] = value
    return a


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: {"edges": _swap(s.edges, 0, -1)}, "missing nodes"),
        (lambda s: {"edges": _swap(s.edges, 0, s.n_nodes)}, "missing nodes"),
        (lambda s: {"edges": _swap(s.edges, 1, s.edges[0, 0])}, "loops"),
        (lambda s: {"edges": np.vstack([s.edges[:-1], s.edges[:1]])}, "same pair"),
        (lambda s: {"nodes": _swap(s.nodes, 0, np.nan)}, "not finite"),
        (lambda s: {"motors": _swap(s.motors, 3, np.inf)}, "not finite"),
        (lambda s: {"nodes": _swap(s.nodes, 2, 1e200)}, "beyond 1e\\+150"),
        (lambda s: {"experience": _swap(s.experience, 0, -1.0)}, ">= 0"),
        (lambda s: {"edge_ids": s.edge_ids[::-1].copy()}, "strictly increasing"),
        (lambda s: {"next_edge_id": int(s.edge_ids[-1])}, "below next_edge_id"),
        (lambda s: {"next_edge_id": MAX_COUNT + 1}, "next_edge_id"),
        (lambda s: {"n_steps": -1}, "n_steps"),
        (lambda s: {"n_steps": MAX_COUNT + 1}, "n_steps"),
        (lambda s: {"previous_winner": s.n_nodes}, "previous_winner"),
        (lambda s: {"error": float("nan")}, "error"),
        (lambda s: {"previous_input": None}, "previous_input"),
        (lambda s: {"previous_input": np.array([1e200, 0.0])}, "previous_input"),
        (lambda s: {"params": {"theta": -1}}, "params: theta"),
        (lambda s: {"params": {"alpha": 1}}, "params"),
        (lambda s: {"age": s.age[:-1].copy()}, "age must be"),
        (lambda s: {"edges": s.edges.astype(np.float64)}, "edges must be int64"),
    ],
)
def test_validate_names_the_broken_invariant(state, change, message):
    with pytest.raises(InvalidState, match=message):
        replace(state, **change(state)).validate()


def test_json_round_trip_is_exact(state):
    again = TGNGState.from_json(json.loads(json.dumps(state.to_json())))
    assert again.differences(state) == []


def test_version_1_json_gets_ids_in_creation_order(state):
    old = state.to_json()
    for key in ("edge_ids", "next_edge_id"):
        del old[key]
    old["version"] = 1
    again = TGNGState.from_json(old)
    assert again.version == STATE_VERSION
    assert again.edge_ids.tolist() == list(range(len(state.edges)))
    assert again.next_edge_id == len(state.edges)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("nodes", [["1", 2.0]], "nodes must be numbers"),
        ("nodes", [[True, 2.0]], "nodes must be numbers"),
        ("edges", [[0, 1.5]], "edges must be integers"),
        ("edges", [[0, 1, 2]], "edges must be integers of shape"),
        ("edges", [[0, 2**63]], "too large"),
        ("n_steps", 2**63, "64 bits"),
        ("n_steps", 1.0, "integer"),
        ("error", "0", "number"),
        ("error", 1e400, "finite"),
        ("params", [], "params must be an object"),
        ("version", 7, "unsupported state version"),
    ],
)
def test_from_json_is_strict(state, key, value, message):
    obj = state.to_json()
    obj[key] = value
    with pytest.raises(InvalidState, match=message):
        TGNGState.from_json(obj)


@pytest.mark.parametrize(
    ("key", "change", "message"),
    [
        ("motors", lambda v: v.__setitem__(-1, [v[-1][0], v[-1][1] + [0.0]]), "shape"),
        ("motors", lambda v: v.__setitem__(0, tuple(v[0])), "motors must be numbers"),
        ("motors", lambda v: v[0].__setitem__(1, tuple(v[0][1])), "motors must be numbers"),
        ("motors", lambda v: v[0].__setitem__(1, "ab"), "motors must be numbers"),
        ("motors", lambda v: v[1][0].__setitem__(0, True), "motors must be numbers"),
        ("motors", lambda v: v[2][1].__setitem__(1, None), "motors must be numbers"),
        ("motors", lambda v: v[2][1].__setitem__(1, 10**400), "too large"),
        ("motors", lambda v: v.__setitem__(slice(None), v[:-1]), "shape"),
        ("experience", lambda v: v[-1].__setitem__(0, [1.0]), "experience must be numbers"),
        ("edges", lambda v: v.__setitem__(len(v) // 2, "01"), "edges must be integers"),
        ("nodes", lambda v: v.__setitem__(-1, v[-1][:1]), "nodes must be numbers of shape"),
    ],
)
def test_from_json_checks_every_level_of_a_nested_array(state, key, change, message):
    """A list of another length, a tuple or a string at any level (which a concatenation of
    the level would take apart), a bool, None or an overflowing number among the leaves."""
    obj = state.to_json()
    assert len(obj[key]) >= 3
    change(obj[key])
    with pytest.raises(InvalidState, match=message):
        TGNGState.from_json(obj)


def test_from_json_reads_integers_where_floats_belong_as_float_does(state):
    """Rounded to the nearest float64, as float(i) and np.array do (2**53 + 1 is not a float)."""
    obj = state.to_json()
    values = [2**53 + 1, -(2**70) - 1, 3, 2**63 + 2**11, -0.0, 5e-324]
    obj["nodes"][0] = values[:2]
    obj["age"][: len(values) - 2] = [abs(v) for v in values[2:]]
    got = TGNGState.from_json(obj)
    assert got.nodes[0].tolist() == [float(v) for v in values[:2]]
    assert got.nodes[0].tobytes() == np.array(values[:2], dtype=np.float64).tobytes()
    assert got.age[: len(values) - 2].tolist() == [float(abs(v)) for v in values[2:]]


def test_from_json_needs_every_field(state):
    obj = state.to_json()
    del obj["age"]
    with pytest.raises(InvalidState, match="age is missing"):
        TGNGState.from_json(obj)
    with pytest.raises(InvalidState, match="JSON object"):
        TGNGState.from_json([1, 2])


def test_edge_rows_finds_ids(state):
    ids = state.edge_ids[[3, 0, 7]]
    assert state.edge_rows(ids).tolist() == [3, 0, 7]
    with pytest.raises(KeyError):
        state.edge_rows([state.next_edge_id])
