"""Property-based tests (hypothesis) of the learner: any valid stream leaves a valid state.

For any parameters, any batch shapes and any finite values (subnormals, zeros of both signs,
values at ``MAX_VALUE`` = 1e150 and mixes of them), every :meth:`TGNG.partial_fit` leaves a
state that :meth:`TGNGState.validate` accepts, whose edges join existing nodes and whose numbers
are all finite (the invariants the service checks before it writes a map), that round-trips
through JSON text and through :meth:`TGNG.from_state` bit for bit, and that does not depend on
how the stream was split into batches. Every input it cannot learn (a value that is not finite,
or finite but beyond 1e150 in magnitude, a wrong shape, a step count past 2**63 - 1) raises
:class:`tgng.exceptions.InvalidInput` and changes nothing.

The default run tries ``SHORT_EXAMPLES`` examples per property; ``TGNG_LONG_TESTS=1`` selects
the profile of the long run (docs/reliability.md).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tgng.exceptions import InvalidInput
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.planner import propagation_factors
from tgng.state import MAX_COUNT, MAX_VALUE, TGNGState

LONG = os.environ.get("TGNG_LONG_TESTS", "") not in ("", "0")
SHORT_EXAMPLES, LONG_EXAMPLES = 40, 2_000
# No example database: the runs leave no .hypothesis/ folder behind, and a failure prints the
# example that reproduces it.
for _name, _examples in (("tgng-short", SHORT_EXAMPLES), ("tgng-long", LONG_EXAMPLES)):
    settings.register_profile(
        _name,
        max_examples=_examples,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
PROFILE = settings.get_profile("tgng-long" if LONG else "tgng-short")

# Values of every magnitude a reading or motor may take: any float within the bound (hypothesis
# favours its ends, zeros and subnormals), the extremes by name, and a small lattice, on which
# readings repeat so that the learner links nodes and ages edges rather than only inserting.
SPECIAL = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-300, 1.0, MAX_VALUE,
           -MAX_VALUE, 1e150 * (1 - 2**-52), 1e100, -1e100]
VALUES = st.one_of(
    st.floats(min_value=-MAX_VALUE, max_value=MAX_VALUE, allow_nan=False),
    st.sampled_from(SPECIAL),
    st.integers(-4, 4).map(lambda k: 0.5 * k),
)
# Finite, but beyond what a reading or a motor may hold.
TOO_LARGE = st.floats(min_value=MAX_VALUE, max_value=1.7976931348623157e308,
                      exclude_min=True).flatmap(lambda v: st.sampled_from([v, -v]))
NOT_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])

PARAMS = st.fixed_dictionaries({
    "theta": st.one_of(st.sampled_from([0.4, "auto"]),
                       st.floats(min_value=5e-324, max_value=1e300)),
    "delta": st.floats(min_value=5e-324, max_value=1.0),
    "beta_m": st.floats(min_value=5e-324, max_value=1.0),
    "association": st.sampled_from(["winner", "trajectory"]),
    "max_age": st.one_of(st.none(), st.integers(1, 60)),
    "auto_factor": st.floats(min_value=1e-3, max_value=1e3),
    "ageing": st.sampled_from(["steps", "transitions"]),
    "min_share": st.floats(min_value=0.0, max_value=1.0),
    "confidence": st.floats(min_value=0.0, max_value=100.0),
    "confidence_share": st.floats(min_value=5e-324, max_value=1.0),
    "adapt": st.floats(min_value=0.0, max_value=1.0),
})


@st.composite
def streams(
    draw: st.DrawFn, max_batches: int = 4, max_rows: int = 25, min_rows: int = 0
) -> dict[str, Any]:
    """Parameters, dimensions, and batches of (sensors, motors, resets) valid for them."""
    d, m = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    batches = []
    for _ in range(draw(st.integers(1, max_batches))):
        n = draw(st.integers(min_rows, max_rows))
        sensors = draw(hnp.arrays(np.float64, (n, d), elements=VALUES))
        motors = draw(hnp.arrays(np.float64, (n, m), elements=VALUES))
        if m == 1 and draw(st.booleans()):
            motors = motors.reshape(n)  # one motor dimension may come as a vector
        resets = draw(st.one_of(st.none(), hnp.arrays(np.bool_, (n,))))
        batches.append((sensors, motors, resets))
    return {"params": draw(PARAMS), "d": d, "m": m, "batches": batches}


def check_state(state: TGNGState) -> None:
    """The state is valid, meets the service's invariants, and round-trips exactly."""
    state.validate()
    n = state.n_nodes
    # What the service checks before it writes a map: edges join two existing nodes, every
    # number is finite (and readings and motors within the bound every later search needs).
    if len(state.edges):
        assert state.edges.min() >= 0 and state.edges.max() < n
        assert (state.edges[:, 0] != state.edges[:, 1]).all()
    for a in (state.nodes, state.experience, state.motors, state.age):
        assert np.isfinite(a).all()
    for a in (state.nodes, state.motors):
        assert a.size == 0 or np.abs(a).max() <= MAX_VALUE
    assert -1 <= state.previous_winner < n
    assert all(math.isfinite(v) for v in (state.error, state.input_change, state.n_changes))
    # Every experienced edge stays traversable at planning, whatever its confidence.
    factors = propagation_factors(SensorimotorGraph.from_state(state))
    assert ((factors > 0) & (factors < 1)).all()
    # JSON text (no NaN or Infinity allowed in it) and back, bit for bit.
    text = json.dumps(state.to_json(), allow_nan=False)
    back = TGNGState.from_json(json.loads(text))
    assert back.differences(state) == []
    # And through a learner restored from it.
    assert TGNG.from_state(state).get_state().differences(state) == []


def _concat(batches: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]], m: int) -> tuple:
    """One stream of the batches (a batch without resets continues the one before it)."""
    sensors = np.concatenate([b[0] for b in batches])
    motors = np.concatenate([b[1].reshape(-1, m) for b in batches])
    resets = np.concatenate(
        [np.zeros(len(b[0]), bool) if b[2] is None else b[2] for b in batches]
    )
    return sensors, motors, resets


@pytest.mark.long
@PROFILE
@given(streams())
def test_any_valid_stream_leaves_a_valid_state(stream: dict[str, Any]) -> None:
    model = TGNG(**stream["params"])
    steps = 0
    for sensors, motors, resets in stream["batches"]:
        model.partial_fit(sensors, motors, resets)
        steps += len(sensors)
        state = model.get_state()
        assert state.n_steps == steps
        assert state.sensor_dim == stream["d"] and state.motor_dim == stream["m"]
        check_state(state)
    # However the stream is split, the learner ends in the identical state.
    whole = TGNG(**stream["params"]).partial_fit(*_concat(stream["batches"], stream["m"]))
    assert whole.get_state().differences(model.get_state()) == []


@pytest.mark.parametrize("theta", [1e-200, 1e-160, 5e-324])
def test_trajectory_mode_with_a_theta_whose_square_underflows(theta: float) -> None:
    # Found by the property above: 2 theta^2 underflowed to 0 (or its inverse to infinity) in
    # the activities of the trajectory association, a ZeroDivisionError out of the kernel.
    sensors = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.5, 0.0], [0.5, 0.0]])
    motors = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]])
    model = TGNG(theta=theta, association="trajectory").partial_fit(sensors, motors)
    state = model.get_state()
    check_state(state)
    # Every distinct reading is a node, and each move taught the edge it made (no NaN
    # activity swallowed an update): 0 -> 1, 1 -> 2 and back 2 -> 1.
    assert state.n_nodes == 3
    learned = {pair for (u, v), exp in zip(state.edges.tolist(), state.experience, strict=True)
               for pair, e in (((u, v), exp[0]), ((v, u), exp[1])) if e > 0}
    assert learned == {(0, 1), (1, 2), (2, 1)}
    assert state.experience.sum() == 3.0


def _corrupt(draw: st.DrawFn, a: np.ndarray, values: st.SearchStrategy[float]) -> np.ndarray:
    """``a`` with one to three of its entries replaced by ``values``."""
    a = a.copy()
    for _ in range(draw(st.integers(1, 3))):
        a.flat[draw(st.integers(0, a.size - 1))] = draw(values)
    return a


@st.composite
def invalid_batches(draw: st.DrawFn) -> dict[str, Any]:
    """A valid stream to learn first (or none), then one batch the learner must refuse."""
    stream = draw(streams(max_batches=2, max_rows=12))
    d, m = stream["d"], stream["m"]
    fitted = draw(st.booleans())
    n = draw(st.integers(1, 10))
    sensors = draw(hnp.arrays(np.float64, (n, d), elements=VALUES))
    motors = draw(hnp.arrays(np.float64, (n, m), elements=VALUES))
    resets: np.ndarray | None = None
    kinds = ["sensor value", "motor value", "sensors 1-D", "sensors 3-D", "no sensor columns",
             "motor rows", "no motor columns", "reset rows"]
    if fitted:
        kinds += ["sensor dimension", "motor dimension"]
    kind = draw(st.sampled_from(kinds))
    bad = st.one_of(NOT_FINITE, TOO_LARGE)
    if kind == "sensor value":
        sensors = _corrupt(draw, sensors, bad)
    elif kind == "motor value":
        motors = _corrupt(draw, motors, bad)
    elif kind == "sensors 1-D":
        sensors = sensors[:, 0]
    elif kind == "sensors 3-D":
        sensors = sensors.reshape(n, d, 1)
    elif kind == "no sensor columns":
        sensors = np.zeros((n, 0))
    elif kind == "motor rows":
        motors = draw(hnp.arrays(np.float64, (draw(st.sampled_from([n - 1, n + 1])), m),
                                 elements=VALUES))
    elif kind == "no motor columns":
        motors = np.zeros((n, 0))
    elif kind == "reset rows":
        resets = np.zeros(n + draw(st.sampled_from([-1, 1])), dtype=bool)
    elif kind == "sensor dimension":
        sensors = np.zeros((n, d + 1))
    else:
        motors = np.zeros((n, m + 1))
    return stream | {"fitted": fitted, "kind": kind, "bad": (sensors, motors, resets)}


@pytest.mark.long
@PROFILE
@given(invalid_batches())
def test_invalid_input_raises_and_changes_nothing(case: dict[str, Any]) -> None:
    model, twin = TGNG(**case["params"]), TGNG(**case["params"])
    if case["fitted"]:
        for batch in case["batches"]:
            model.partial_fit(*batch)
            twin.partial_fit(*batch)
        before = model.get_state()
    with pytest.raises(InvalidInput):
        model.partial_fit(*case["bad"])
    if not case["fitted"]:
        assert not model.__sklearn_is_fitted__()  # nothing was even allocated
        return
    assert model.get_state().differences(before) == []
    # Nor did anything hidden change: the next batch is learned as by a learner that never
    # saw the refused one.
    nxt = case["batches"][0]
    model.partial_fit(*nxt)
    twin.partial_fit(*nxt)
    assert model.get_state().differences(twin.get_state()) == []
    assert model.take_changes().nodes.tolist() == twin.take_changes().nodes.tolist()


@pytest.mark.long
@PROFILE
@given(streams(max_batches=1, max_rows=8, min_rows=1), st.integers(1, 5))
def test_a_step_count_past_64_bits_is_refused(stream: dict[str, Any], extra: int) -> None:
    sensors, motors, resets = stream["batches"][0]
    model = TGNG(**stream["params"]).partial_fit(sensors, motors, resets)
    # A map whose step count is just below the 64-bit bound, then one row too many.
    more = np.repeat(sensors[:1], len(sensors) + extra, axis=0)
    moves = np.zeros((len(more), stream["m"]))
    near = replace(model.get_state(), n_steps=MAX_COUNT - len(more) + 1)
    restored = TGNG.from_state(near)
    with pytest.raises(InvalidInput, match="step count"):
        restored.partial_fit(more, moves)
    assert restored.get_state().differences(near) == []
    restored.partial_fit(more[:-1], moves[:-1])
    assert restored.get_state().n_steps == MAX_COUNT
    check_state(restored.get_state())


def test_a_mean_of_motors_at_the_bound_stays_within_it() -> None:
    # Found by the long run of the property above: 74 motors of 1e150 on one edge averaged
    # (eq. 2, first case) to 1.0000000000000002e150, beyond MAX_VALUE, so validate() refused the
    # state a valid stream had made (an ingest of valid observations answered 422).
    sensors = np.array([[0.0], [1.0]] * 100)
    motors = np.full((200, 1), MAX_VALUE)
    model = TGNG(theta=0.4, delta=1.0, beta_m=0.01).partial_fit(sensors, motors)
    state = model.get_state()
    check_state(state)
    assert state.experience.min() >= 74  # past the 74th update of each direction
