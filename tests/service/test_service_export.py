"""The import's check of a snapshot's node-link edge list against its rule, the parse of a large
body with the garbage collector paused, and the floats of a GraphML export."""

import copy
import dataclasses
import gc
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson
import pytest

from service.domain.ingest import PAUSE_COLLECTOR_BYTES, loads_strict
from service.exceptions import InvalidSnapshot
from service.storage.export import (
    _edges_agree,
    _out_edges,
    _reprs,
    from_node_link,
    iter_node_link,
    to_node_link,
)
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.state import TGNGState
from tgng.world import explore


@pytest.fixture(scope="module")
def snapshot() -> tuple[TGNGState, list[dict[str, Any]]]:
    """A small learned state and its node-link edge list."""
    tr = explore("empty", 400, seed=0)
    state = TGNG(theta=0.4).partial_fit(tr.sensors, tr.motors, resets=tr.resets).get_state()
    return state, to_node_link("m", state)["edges"]


def _by_tuples(given: Any, expected: list[dict[str, Any]]) -> bool:
    """The rule: every item a mapping of exactly the four keys, the rows equal by ``==``."""
    keys = ("source", "target", "motor", "experience")
    try:
        rows = [tuple(e[k] for k in keys) for e in given]
        if any(len(e) != len(keys) for e in given):
            return False
    except (KeyError, TypeError, IndexError):
        return False
    return rows == [tuple(e[k] for k in keys) for e in expected]


def _set(i: int, key: str, value: Any) -> Callable[[list[Any]], None]:
    return lambda edges: edges[i].__setitem__(key, value)


EDITS: dict[str, Callable[[list[Any]], None]] = {
    "none": lambda edges: None,
    "one dropped": lambda edges: edges.pop(),
    "two swapped": lambda edges: edges.insert(0, edges.pop(1)),
    "a list for an item": lambda edges: edges.__setitem__(0, [0, 1, [0.0, 0.0], 1.0]),
    "a string for an item": lambda edges: edges.__setitem__(-1, "edge"),
    "a key missing": lambda edges: edges[0].pop("motor"),
    "a key more": _set(0, "colour", 1),
    "a key replaced": lambda edges: edges[2].update(colour=edges[2].pop("experience")),
    "a short motor": lambda edges: edges[1]["motor"].pop(),
    "a long motor": lambda edges: edges[1]["motor"].append(0.0),
    "a motor not a list": _set(3, "motor", {"x": 0.0}),
    "a motor value changed": lambda edges: edges[4]["motor"].__setitem__(0, 0.125),
    "a source changed": lambda edges: edges[5].update(source=edges[5]["target"]),
    "a float target": lambda edges: edges[0].update(target=float(edges[0]["target"])),
    "an integer experience": _set(0, "experience", 7),
    "a string experience": _set(0, "experience", "1.0"),
    "no list": lambda edges: edges.clear(),
}


EQUAL = {"none", "a float target"}  # 3.0 == 3: the rule compares values, as JSON does


@pytest.mark.parametrize("edit", EDITS)
def test_edges_agree_as_the_row_rule_says(
    snapshot: tuple[TGNGState, list[dict[str, Any]]], edit: str
) -> None:
    state, expected = snapshot
    given = copy.deepcopy(expected)
    EDITS[edit](given)
    assert _edges_agree(given, state) is _by_tuples(given, expected)
    assert _edges_agree(given, state) is (edit in EQUAL)


def test_edges_that_are_not_a_list_disagree(
    snapshot: tuple[TGNGState, list[dict[str, Any]]],
) -> None:
    state, expected = snapshot
    assert not _edges_agree({"0": expected[0]}, state)
    assert not _edges_agree(None, state)


def _learned(steps: int, **params: Any) -> TGNGState:
    tr = explore("empty", steps, seed=1)
    return TGNG(**params).partial_fit(tr.sensors, tr.motors, resets=tr.resets).get_state()


@pytest.mark.parametrize(
    "params",
    [{"theta": 0.4}, {"theta": 0.4, "min_share": 0.9}, {"theta": 0.4, "confidence": 0.0}],
    ids=["defaults", "min_share", "no confidence"],
)
def test_out_edges_are_the_graphs_columns_bit_for_bit(params: dict[str, Any]) -> None:
    """The columns the edge list is compared with are SensorimotorGraph.from_state's (the
    export's), in its order, on learned maps with one-way edges, with and without min_share."""
    learned = _learned(600, **params)
    for state in (learned, TGNGState.empty(2, 2, params)):
        graph = SensorimotorGraph.from_state(state)
        got = _out_edges(state)
        want = (graph.sources, graph.indices, graph.experience, graph.motor)
        for a, b in zip(got, want, strict=True):
            assert (a.dtype, a.shape, a.tobytes()) == (b.dtype, b.shape, b.tobytes())
    directed = 2 * len(learned.edges)
    one_way = np.count_nonzero(learned.experience == 0)
    assert one_way > 0  # some edges were traversed one way only
    kept = len(_out_edges(learned)[0])
    assert kept < directed - one_way if "min_share" in params else kept == directed - one_way


def _nudged(value: Any) -> Any:
    """The nearest different value of the same type."""
    return value + 1 if type(value) is int else float(np.nextafter(value, np.inf))


# Where a value is changed: the first edge, one in the middle, the last.
POSITIONS = (0, 0.5, -1)
COLUMNS = ("source", "target", "experience", "motor 0", "motor 1")


def _edit(edges: list[dict[str, Any]], column: str, at: float, change: Callable[[Any], Any]
          ) -> None:
    i = int(at * len(edges)) if at != -1 else -1
    if column.startswith("motor"):
        k = int(column[-1])
        edges[i]["motor"][k] = change(edges[i]["motor"][k])
    else:
        edges[i][column] = change(edges[i][column])


@pytest.mark.parametrize("at", POSITIONS)
@pytest.mark.parametrize("column", COLUMNS)
def test_one_value_changed_in_any_column_disagrees(
    snapshot: tuple[TGNGState, list[dict[str, Any]]], column: str, at: float
) -> None:
    state, expected = snapshot
    given = copy.deepcopy(expected)
    _edit(given, column, at, _nudged)
    assert not _edges_agree(given, state)
    assert not _by_tuples(given, expected)
    given = copy.deepcopy(expected)
    _edit(given, column, at, lambda v: str(v))  # a string of the same value
    assert not _edges_agree(given, state)
    _edit(given, column, at, lambda v: None)
    assert not _edges_agree(given, state)


def _value(edges: list[dict[str, Any]], column: str, at: float) -> Any:
    seen: list[Any] = []
    _edit(edges, column, at, lambda v: seen.append(v) or v)
    return seen[0]


@pytest.mark.parametrize("at", POSITIONS)
@pytest.mark.parametrize("column", COLUMNS)
def test_a_value_of_another_type_but_equal_agrees(
    snapshot: tuple[TGNGState, list[dict[str, Any]]], column: str, at: float
) -> None:
    """1.0 == 1 and True == 1: an integer node as a float, an integral float as an integer
    (the parser's choice, not the snapshot's meaning), as the rule of tuples says."""
    state, expected = snapshot
    retyped = 0
    for change in (lambda v: float(v) if type(v) is int else v,
                   lambda v: int(v) if type(v) is float and v.is_integer() else v):
        given = copy.deepcopy(expected)
        _edit(given, column, at, change)
        if type(_value(given, column, at)) is type(_value(expected, column, at)):
            continue  # this value has no equal of the other type (a fractional motor value)
        retyped += 1
        assert _edges_agree(given, state)
        assert _by_tuples(given, expected)
    # node ids and experience counts are integral: each has an equal of the other type
    assert retyped == 1 or column.startswith("motor")
    given = copy.deepcopy(expected)
    _edit(given, column, at, lambda v: True)
    assert _edges_agree(given, state) is _by_tuples(given, expected)


def test_integers_beyond_two_to_the_53_compare_exactly(
    snapshot: tuple[TGNGState, list[dict[str, Any]]],
) -> None:
    """An integer where a float belongs equals it only exactly (2**53 + 1 != 2.0**53, though
    it converts to that float): the comparison falls back to Python's ``==`` there."""
    state, _ = snapshot
    experience = state.experience.copy()
    experience[experience > 0] = 2.0**53
    big = dataclasses.replace(state, experience=experience).validate()
    expected = to_node_link("m", big)["edges"]
    assert _edges_agree(copy.deepcopy(expected), big)
    for value, agrees in ((2**53, True), (2**53 + 1, False), (2**53 - 1, False),
                          (2**64, False), (10**400, False)):
        given = copy.deepcopy(expected)
        given[len(given) // 2]["experience"] = value
        assert _edges_agree(given, big) is agrees, value
        assert _by_tuples(given, expected) is agrees
    given = copy.deepcopy(expected)
    given[0]["source"] = 2**64  # beyond int64: refused, not an overflow
    assert not _edges_agree(given, big)


def test_nodes_must_be_objects_with_ids_in_order(
    snapshot: tuple[TGNGState, list[dict[str, Any]]],
) -> None:
    state, _ = snapshot
    data = to_node_link("m", state)
    name, got = from_node_link(copy.deepcopy(data), max_nodes=10**6, max_degree=10**6)
    assert got.same_as(state)
    renumbered = copy.deepcopy(data)
    renumbered["nodes"][1]["id"] = 1.0  # 1.0 == 1
    assert from_node_link(renumbered, max_nodes=10**6, max_degree=10**6)[1].same_as(state)
    for edit in (
        lambda nodes: nodes[1].__setitem__("id", 2),
        lambda nodes: nodes[-1].__setitem__("id", "0"),
        lambda nodes: nodes[0].pop("id"),
        lambda nodes: nodes.__setitem__(2, [2, [0.0, 0.0]]),
        lambda nodes: nodes.insert(0, nodes.pop(1)),
    ):
        bad = copy.deepcopy(data)
        edit(bad["nodes"])
        with pytest.raises(InvalidSnapshot, match="ids 0, 1"):
            from_node_link(bad, max_nodes=10**6, max_degree=10**6)


def test_a_large_body_is_parsed_with_the_collector_paused_and_resumed() -> None:
    large = b"[" + b",".join([b"[0.5,1]"] * (PAUSE_COLLECTOR_BYTES // 7)) + b"]"
    seen: list[bool] = []
    real = orjson.loads

    def loads(text: bytes | str) -> Any:
        seen.append(gc.isenabled())
        return real(text)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(orjson, "loads", loads)
        assert len(loads_strict(large)) == PAUSE_COLLECTOR_BYTES // 7
        assert loads_strict(b"[1]") == [1]
        with pytest.raises(ValueError):
            loads_strict(large[:-1])
    assert seen == [False, True, False]
    assert gc.isenabled()
    gc.disable()  # left off when it was off
    try:
        loads_strict(large)
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_graphml_floats_are_each_values_repr_bit_for_bit() -> None:
    values = [0.0, -0.0, 1.0, 0.1, 1e-05, -1e16, 5e-324, 0.1, -0.0, 1.7976931348623157e308]
    array = np.array(values)
    assert _reprs(array) == list(map(repr, values))
    assert _reprs(np.stack([array, array], axis=1)[:, 1]) == list(map(repr, values))


@pytest.mark.parametrize("field", ["nodes", "motors", "age", "experience"])
def test_the_json_export_refuses_a_number_it_cannot_write(
    snapshot: tuple[TGNGState, list[dict[str, Any]]], field: str
) -> None:
    """orjson writes NaN and infinities as null; the export refuses them (as json.dumps with
    allow_nan=False did) rather than write a snapshot that reads back otherwise."""
    state, _ = snapshot
    bad = getattr(state, field).copy()
    bad.flat[-1] = np.nan if field != "age" else np.inf
    broken = dataclasses.replace(state, **{field: bad})  # not validated: no state holds it
    with pytest.raises(ValueError, match="finite"):
        b"".join(iter_node_link("m", broken))


def test_the_json_export_writes_numbers_that_read_back_bit_for_bit(
    snapshot: tuple[TGNGState, list[dict[str, Any]]],
) -> None:
    """The shortest round-trip form orjson writes (0.00001 where repr says 1e-05) parses back
    to the same float64 bits, in the prototypes, the learner's arrays and the edge list."""
    values = [0.0, -0.0, 1.0, 0.1, 1e-05, 1.234e-05, -1e16, 5e-324, 1e150, -9.999999999999999e149,
              123456789.123456789, 2.0**-1074, 1e22, 9007199254740993.0]
    state, _ = snapshot
    nodes = state.nodes.copy()
    nodes.flat[: len(values)] = values
    motors = state.motors.copy()
    motors.flat[: len(values)] = values
    tweaked = dataclasses.replace(state, nodes=nodes, motors=motors)
    data = orjson.loads(b"".join(iter_node_link("m", tweaked)))
    _, back = from_node_link(data, max_nodes=10**6, max_degree=10**6)
    for name in ("nodes", "motors", "experience", "age"):
        got, want = getattr(back, name), getattr(tweaked, name)
        assert got.view(np.int64).tolist() == want.view(np.int64).tolist(), name
