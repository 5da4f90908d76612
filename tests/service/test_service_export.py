"""The import's check of a snapshot's node-link edge list against its rule, the parse of a large
body with the garbage collector paused, and the floats of a GraphML export."""

import copy
import gc
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson
import pytest

from service.domain.ingest import PAUSE_COLLECTOR_BYTES, loads_strict
from service.storage.export import _edges_agree, _reprs, to_node_link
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
