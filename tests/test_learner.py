"""The TGNG learner: eqs. 1 and 2 on hand-computed cases, insertion, ageing, streaming."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from tgng import _tgng_kernel as kernel
from tgng.exceptions import InvalidInput, NotFittedError
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.state import MAX_COUNT, TGNGState
from tgng.world import explore


def line(n, step=0.5):
    """n readings along +x, each arrived at by the motor (step, 0)."""
    X = np.column_stack([np.arange(n) * step, np.zeros(n)])
    M = np.tile([step, 0.0], (n, 1))
    M[0] = 0
    return X, M


def test_eq1_error_is_a_low_pass_of_the_winner_distance():
    X = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.4], [0.1, 0.0]])
    M = np.zeros_like(X)
    model = TGNG(theta=10.0, delta=0.25, adapt=0.0).partial_fit(X, M)  # no insertion, no move
    eps = 0.0
    for d in (0.3, 0.4, 0.1):  # distances to the only node, at the origin
        eps = eps + 0.25 * (d - eps)  # eq. 1
    assert model.n_nodes_ == 1
    assert model.error_ == pytest.approx(eps, abs=1e-15)


def test_insertion_when_error_exceeds_theta_resets_error_and_links_nearest():
    # delta = 1: eps equals the current distance, so a node is inserted whenever d > theta.
    X = np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0], [0.65, 0.0]])
    M = np.array([[0, 0], [0.3, 0], [0.3, 0], [0.05, 0]], dtype=float)
    model = TGNG(theta=0.4, delta=1.0, adapt=0.0).partial_fit(X, M)
    # 0.3 from node 0: no node; 0.6 from node 0: new node 1 at 0.6; 0.65: 0.05 from node 1.
    assert np.array_equal(model.nodes_, [[0.0, 0.0], [0.6, 0.0]])
    assert model.error_ == pytest.approx(1.0 * (0.05 - 0.0))
    assert np.array_equal(model.edges_, [[1, 0]])  # new node linked to its nearest node
    # the winner edge 0 -> 1 learned the motor (0.3, 0) in the direction travelled only
    assert np.array_equal(model.experience_, [[0.0, 1.0]])
    assert np.allclose(model.motors_[0, 1], [0.3, 0.0])
    assert model.previous_winner_ == 1 and model.n_steps_ == 4


def test_eq2_first_case_is_the_running_mean():
    exp = np.zeros((1, 2))
    mv = np.zeros((1, 2, 2))
    motors = [np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 1.0])]
    for m in motors:
        kernel.mam_update(exp, mv, 0, 0, m, 1.0, 0.1)
    assert np.allclose(mv[0, 0], np.mean(motors, axis=0))
    assert exp[0, 0] == 3.0
    # fractional updates: (exp mv + m frac) / (exp + frac)
    kernel.mam_update(exp, mv, 0, 0, np.array([4.0, 0.0]), 0.5, 0.1)
    assert np.allclose(mv[0, 0], (3 * np.array([2 / 3, 2 / 3]) + 0.5 * np.array([4.0, 0.0])) / 3.5)
    assert exp[0, 0] == 3.5


def test_eq2_second_case_is_a_moving_average_continuous_at_one_over_beta():
    beta = 0.25
    exp = np.array([[1 / beta, 0.0]])
    mv = np.array([[[2.0, 0.0], [0.0, 0.0]]])
    kernel.mam_update(exp, mv, 0, 0, np.array([0.0, 2.0]), 1.0, beta)
    # (mv + m beta frac) / (1 + beta frac)
    assert np.allclose(mv[0, 0], (np.array([2.0, 0.0]) + 0.25 * np.array([0.0, 2.0])) / 1.25)
    # the same as the first case would give with exp = 1 / beta: no jump between the cases
    first = (4 * np.array([2.0, 0.0]) + np.array([0.0, 2.0])) / 5
    assert np.allclose(mv[0, 0], first)
    assert exp[0, 0] == 5.0


def test_no_edge_across_an_episode_reset():
    X, M = line(3, step=1.0)
    R = np.array([True, False, True])
    model = TGNG(theta=0.4, delta=1.0, max_age=None).partial_fit(X, M, R)
    assert model.n_nodes_ == 3
    # node 1 was linked to node 0 (insertion) and learned 0 -> 1; node 2 only got its
    # insertion edge (to its nearest, node 1) and no experience
    exp = {tuple(e): x.tolist() for e, x in zip(model.edges_, model.experience_, strict=True)}
    assert exp == {(1, 0): [0.0, 1.0], (2, 1): [0.0, 0.0]}
    assert model.n_edges_ == 1


def test_edges_age_and_are_removed_past_max_age():
    # Walk 0 -> 1 once, then stay at node 1: the edge's age grows by one per step.
    X = np.array([[0.0, 0.0], [1.0, 0.0]] + [[1.0, 0.0]] * 4)
    M = np.zeros_like(X)
    model = TGNG(theta=0.4, delta=1.0, max_age=3).partial_fit(X[:5], M[:5])
    assert np.array_equal(model.age_, [3.0])
    model.partial_fit(X[5:], M[5:])
    assert len(model.edges_) == 0 and model.n_nodes_ == 2  # nodes stay


def test_trajectory_mode_shares_one_full_update_per_transition():
    traj = explore("empty", 3_000, seed=0)
    model = TGNG(association="trajectory", max_age=None)
    model.partial_fit(traj.sensors, traj.motors, traj.resets)
    winner = TGNG(max_age=None).partial_fit(traj.sensors, traj.motors, traj.resets)
    # Both modes see the same winners; each transition (s1 != s2) distributes exactly 1.
    assert model.experience_.sum() == pytest.approx(winner.experience_.sum())
    assert model.n_edges_ >= winner.n_edges_


@pytest.mark.parametrize("association", ["winner", "trajectory"])
@pytest.mark.parametrize("theta", [0.4, "auto"])
def test_one_batch_and_many_batches_give_the_identical_map(association, theta):
    traj = explore("teleport", 20_000, seed=4)
    params = {"association": association, "theta": theta, "max_age": 30}
    whole = TGNG(**params).partial_fit(traj.sensors, traj.motors, traj.resets)
    pieces = TGNG(**params)
    cuts = [0, 1, 2, 17, 900, 901, 5_000, 13_333, 20_000]
    for a, b in zip(cuts, cuts[1:], strict=False):
        pieces.partial_fit(traj.sensors[a:b], traj.motors[a:b], traj.resets[a:b])
    assert whole.get_state().differences(pieces.get_state()) == []


def test_state_round_trip_through_json_continues_bit_for_bit():
    traj = explore("teleport", 30_000, sensor="distance", seed=5)
    n = 12_345
    ref = TGNG(theta=5.0).partial_fit(traj.sensors, traj.motors, traj.resets)
    first = TGNG(theta=5.0).partial_fit(traj.sensors[:n], traj.motors[:n], traj.resets[:n])
    state = first.get_state()
    as_json = json.loads(json.dumps(state.to_json()))
    assert TGNGState.from_json(as_json).differences(state) == []
    assert TGNG.from_state(state).get_state().differences(state) == []
    restored = TGNG.from_state(TGNGState.from_json(as_json))
    restored.partial_fit(traj.sensors[n:], traj.motors[n:], traj.resets[n:])
    assert ref.get_state().differences(restored.get_state()) == []


def test_edge_ids_are_stable_and_never_reused():
    traj = explore("maze", 20_000, seed=2)
    model = TGNG(max_age=10).partial_fit(traj.sensors[:10_000], traj.motors[:10_000],
                                          traj.resets[:10_000])
    before = dict(zip(model.edge_ids_.tolist(), map(tuple, model.edges_.tolist()), strict=True))
    model.partial_fit(traj.sensors[10_000:], traj.motors[10_000:])  # ages edges out, compacts
    after = dict(zip(model.edge_ids_.tolist(), map(tuple, model.edges_.tolist()), strict=True))
    assert len(set(before) - set(after)) > 0  # some edges were removed ...
    assert all(after[i] == before[i] for i in set(before) & set(after))  # ... others kept ids
    ids = model.edge_ids_
    assert (np.diff(ids) > 0).all() and ids[-1] < model.get_state().next_edge_id


@pytest.mark.parametrize("params", [{}, {"neighbour_ageing": 0.5}, {"association": "trajectory"}])
def test_take_changes_lists_what_a_store_must_write(params: dict[str, object]):
    traj = explore("teleport", 30_000, seed=6)
    S, M, R = traj.sensors, traj.motors, traj.resets
    model = TGNG(max_age=20, **params).partial_fit(S[:20_000], M[:20_000], R[:20_000])
    model.take_changes()
    old = model.get_state()
    model.partial_fit(S[20_000:20_100], M[20_000:20_100])
    new = model.get_state()
    changes = model.take_changes()
    # Replaying the changes on the old state's rows gives the new state's rows exactly.
    rows = {int(i): k for k, i in enumerate(old.edge_ids)}
    kept = [i for i in old.edge_ids.tolist() if i not in set(changes.removed.tolist())]
    assert sorted(kept + [i for i in changes.edges.tolist() if i not in rows]) == \
        new.edge_ids.tolist()
    untouched = np.setdiff1d(new.edge_ids, np.union1d(changes.edges, changes.aged))
    a, b = old.edge_rows(untouched), new.edge_rows(untouched)
    for name in TGNGState.EDGE_FIELDS:
        assert np.array_equal(getattr(old, name)[a], getattr(new, name)[b]), name
    # the edges listed as aged changed their age and nothing else; most of them did age
    assert np.intersect1d(changes.aged, changes.edges).size == 0
    a, b = old.edge_rows(changes.aged), new.edge_rows(changes.aged)
    for name in set(TGNGState.EDGE_FIELDS) - {"age"}:
        assert np.array_equal(getattr(old, name)[a], getattr(new, name)[b]), name
    assert (old.age[a] != new.age[b]).mean() > 0.5
    # ... and the others listed as changed did change more than their age; with the trajectory
    # association a share can be too small to move experience or motors, but it still learned:
    # its age was reset
    stored = changes.edges[np.isin(changes.edges, old.edge_ids)]
    a, b = old.edge_rows(stored), new.edge_rows(stored)
    assert len(stored) > 0
    learned = ((old.experience[a] != new.experience[b]).any(axis=1)
               | (old.motors[a] != new.motors[b]).any(axis=(1, 2)))
    if params.get("association") == "trajectory":
        assert (new.age[b][~learned] == 0.0).all()
    else:
        assert learned.all()
    # the new nodes, and those the winner adaptation moved (GNG step 6)
    moved = np.flatnonzero((old.nodes != new.nodes[:old.n_nodes]).any(axis=1))
    assert len(moved) > 0
    assert np.array_equal(changes.nodes, np.union1d(moved, np.arange(old.n_nodes, new.n_nodes)))
    assert 0 < len(changes.edges) + len(changes.aged) < len(new.edge_ids) // 4  # a small part
    again = model.take_changes()  # asked again: nothing new
    assert again.nodes.size == again.edges.size == again.aged.size == again.removed.size == 0


def test_map_grows_less_for_larger_theta():
    traj = explore("maze", 50_000, seed=1)
    nodes = [TGNG(theta=t).partial_fit(traj.sensors, traj.motors, traj.resets).n_nodes_
             for t in (0.25, 0.4, 0.7)]
    assert nodes[0] > nodes[1] > nodes[2]


def _running_median(changes: np.ndarray) -> float:
    """The Robbins-Monro recursion the learner runs, written out: log m moves kernel.MEDIAN_RATE / n
    towards log |dx| of the n-th change."""
    m = float(changes[0])
    for n, change in enumerate(changes[1:], start=2):
        if change != m:
            m *= math.exp(math.copysign(kernel.MEDIAN_RATE, change - m) / n)
    return m


def test_auto_theta_follows_the_median_input_change():
    traj = explore("teleport", 20_000, sensor="distance", seed=0)
    model = TGNG(theta="auto").partial_fit(traj.sensors, traj.motors, traj.resets)
    state = model.get_state()
    steps = np.linalg.norm(np.diff(traj.sensors, axis=0), axis=1)
    steps = steps[steps > 0]
    assert state.input_change == pytest.approx(_running_median(steps), rel=1e-9)
    assert state.n_changes == len(steps)
    # it has found the sample median; the jumps of rays passing corners, a minority of the
    # steps, pull the geometric mean and the mean far above it
    assert state.input_change == pytest.approx(np.median(steps), rel=0.05)
    assert state.input_change < 0.8 * np.exp(np.log(steps).mean())


def test_auto_theta_is_the_same_at_any_step_length_in_steps():
    # x,y sensors: every move changes the reading by the step length (up to rounding), so
    # the median is the step length and theta is auto_factor steps whatever the step; the
    # estimate, once it has crossed that value, stays within one gain MEDIAN_RATE / n of it
    for step in (0.5, 0.2):
        traj = explore("maze", 3_000, step_length=step, seed=1)
        model = TGNG(theta="auto").partial_fit(traj.sensors, traj.motors, traj.resets)
        n = model.get_state().n_changes
        assert abs(math.log(model.input_change_ / step)) <= kernel.MEDIAN_RATE / n + 1e-12


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"theta": -1}, "theta must be"),
        ({"theta": "big"}, "theta must be"),
        ({"delta": 0}, "delta must be in"),
        ({"beta_m": 2}, "beta_m must be in"),
        ({"association": "all"}, "association must be one of"),
        ({"max_age": 0}, "max_age must be"),
        ({"stall": -0.1}, "stall must be in"),
        ({"stall": float("nan")}, "stall must be in"),
        ({"neighbour_ageing": -0.5}, "neighbour_ageing must be in"),
        ({"neighbour_ageing": 1.5}, "neighbour_ageing must be in"),
        ({"neighbour_ageing": float("nan")}, "neighbour_ageing must be in"),
        ({"confidence": -1.0}, "confidence must be in"),
        ({"confidence": float("nan")}, "confidence must be in"),
        ({"confidence": 101.0}, "confidence must be in"),
        ({"confidence_share": 0.0}, "confidence_share must be in"),
        ({"confidence_share": 1.5}, "confidence_share must be in"),
    ],
)
def test_invalid_parameters_raise(params, message):
    X, M = line(3)
    with pytest.raises(ValueError, match=message):
        TGNG(**params).partial_fit(X, M)


def test_invalid_batches_raise():
    X, M = line(3)
    model = TGNG()
    with pytest.raises(ValueError, match="2-D"):
        model.partial_fit(X[0], M)
    with pytest.raises(ValueError, match="one row per reading"):
        model.partial_fit(X, M[:2])
    with pytest.raises(ValueError, match="NaN or infinity"):
        model.partial_fit(np.where(X == 0.5, np.nan, X), M)
    with pytest.raises(ValueError, match="resets must have shape"):
        model.partial_fit(X, M, [True])
    model.partial_fit(X, M)
    with pytest.raises(ValueError, match="sensor dimension 2"):
        model.partial_fit(np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(NotFittedError, match="not learned"):
        TGNG().nodes_  # noqa: B018
    assert not hasattr(TGNG(), "n_features_in_")  # NotFittedError is an AttributeError
    with pytest.raises(InvalidInput, match="beyond 1e\\+150"):
        model.partial_fit(np.array([[1e200, 0.0]]), np.zeros((1, 2)))
    with pytest.raises(InvalidInput, match="motors hold a value beyond"):
        model.partial_fit(np.zeros((1, 2)), np.array([[-1e151, 0.0]]))
    with pytest.raises(InvalidInput, match="would pass"):
        TGNG.from_state(replace(model.get_state(), n_steps=MAX_COUNT - 1)).partial_fit(X, M)


def test_sklearn_style_params():
    model = TGNG(theta=0.55)
    assert model.get_params()["theta"] == 0.55
    assert model.set_params(delta=0.2) is model and model.delta == 0.2
    with pytest.raises(ValueError, match="unknown TGNG parameter"):
        model.set_params(alpha=1)
    assert repr(TGNG()).startswith("TGNG(theta='auto'")


def test_transition_ageing_counts_changes_of_winner_not_readings():
    # Walk 0 -> 1 once, then stay at node 1: per step the edge ages, per transition it does not.
    X = np.array([[0.0, 0.0], [1.0, 0.0]] + [[1.0, 0.0]] * 10)
    M = np.zeros_like(X)
    steps = TGNG(theta=0.4, delta=1.0, max_age=3).partial_fit(X, M)
    transitions = TGNG(theta=0.4, delta=1.0, max_age=3, ageing="transitions").partial_fit(X, M)
    assert len(steps.edges_) == 0
    assert transitions.age_.tolist() == [0.0] and transitions.n_edges_ == 1
    # Back and forth between nodes 0 and 1 and a third node 2: every transition into node 1
    # ages node 1's other edges.
    walk = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]] + [[1.0, 0.0], [2.0, 0.0]] * 3)
    model = TGNG(theta=0.4, delta=1.0, max_age=100, ageing="transitions")
    model.partial_fit(walk, np.zeros_like(walk))
    ages = dict(zip(map(tuple, model.edges_.tolist()), model.age_.tolist(), strict=True))
    # edge 1-0 learned at step 1; since then node 1 was entered 3 times (steps 3, 5, 7), each
    # time aging it by one; edge 2-1 learns on every transition
    assert ages[(1, 0)] == 3.0 and ages[(2, 1)] == 0.0


def test_adapt_moves_the_winner_toward_the_input():
    X = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.0]])
    model = TGNG(theta=1.0, delta=1.0, adapt=0.5).partial_fit(X, np.zeros_like(X))
    # GNG step 6: w <- w + adapt (x - w), twice: 0 -> 0.1 -> 0.15
    assert np.allclose(model.nodes_, [[0.15, 0.0]], rtol=0, atol=1e-15)
    still = TGNG(theta=1.0, delta=1.0, adapt=0.0).partial_fit(X, np.zeros_like(X))
    assert still.nodes_.tolist() == [[0.0, 0.0]]


def test_min_share_hides_edges_with_little_experience_from_planning():
    model = TGNG(min_share=0.2)
    state = TGNGState(
        params=model.get_params(), sensor_dim=2, motor_dim=2,
        nodes=np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [5.0, 5.0]]),
        edge_ids=np.arange(3), edges=np.array([[0, 1], [0, 2], [0, 3]]),
        experience=np.array([[10.0, 4.0], [2.0, 0.0], [1.0, 1.0]]),
        motors=np.ones((3, 2, 2)), age=np.zeros(3), next_edge_id=3,
        previous_winner=0, previous_input=np.zeros(2), n_steps=20,
    ).validate()
    g = TGNG.from_state(state).graph()
    # out of node 0: 10 (kept), 2 = 0.2 * 10 (kept), 1 < 0.2 * 10 (dropped); 3 -> 0 is node
    # 3's only out-edge, so its share is 1 (kept)
    pairs = sorted(zip(g.sources.tolist(), g.indices.tolist(), strict=True))
    assert pairs == [(0, 1), (0, 2), (1, 0), (3, 0)]
    assert g.to_networkx().number_of_edges() == 4
    assert SensorimotorGraph.from_state(state).indices.tolist() == g.indices.tolist()


def test_the_learners_graph_carries_its_edge_confidence():
    traj = explore("teleport", 5_000, seed=2)
    model = TGNG(confidence=3.0, confidence_share=0.7).partial_fit(traj.sensors, traj.motors,
                                                                    traj.resets)
    g = model.graph()
    want = SensorimotorGraph.from_edges(model.nodes_, model.edges_, model.experience_,
                                        model.motors_, confidence=3.0, confidence_share=0.7)
    assert np.array_equal(g.confidence, want.confidence)
    assert np.array_equal(SensorimotorGraph.from_state(model.get_state()).confidence,
                          want.confidence)
    # kappa = min(1, s / .7)^3 from each out-edge's share of its node's largest experience
    best = np.zeros(g.n_nodes)
    np.maximum.at(best, g.sources, g.experience)
    share = g.experience / best[g.sources]
    assert g.confidence == pytest.approx(np.minimum(1.0, share / 0.7) ** 3, rel=1e-12)
    assert 0 < g.confidence.min() < 1 and g.confidence.max() == 1.0


def test_trajectory_association_shares_by_change_of_activity():
    # Nodes 0 and 1 one block apart, node 2 far away but linked to both (a teleport edge).
    # Moving from beside node 0 to beside node 1 leaves 0 and approaches 1; node 2's distance
    # shrinks too, but its activity stays near 0, so the teleport edge 0 -> 2 gets no share.
    params = TGNG(association="trajectory", theta=0.4, delta=1.0, max_age=None).get_params()
    state = TGNGState(
        params=params, sensor_dim=2, motor_dim=2,
        nodes=np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0]]),
        edge_ids=np.arange(3), edges=np.array([[0, 1], [0, 2], [1, 2]]),
        experience=np.zeros((3, 2)), motors=np.zeros((3, 2, 2)), age=np.zeros(3),
        next_edge_id=3, previous_winner=0, previous_input=np.array([0.1, 0.0]), n_steps=1,
    )
    model = TGNG.from_state(state).partial_fit(np.array([[0.9, 0.0]]), np.array([[0.8, 0.0]]))
    exp = model.experience_
    assert exp[1, 0] < 1e-6  # 0 -> 2: nothing, where raw distances gave it half the update
    assert exp[0, 0] == pytest.approx(1.0, abs=1e-6)  # 0 -> 1 takes the whole update


def test_trajectory_association_survives_activity_changes_that_underflow():
    # Nodes far from both readings change activity by ~1e-200; a product of two such changes
    # underflows to 0, which must not become an update of fraction 0 (0 / 0 in eq. 2).
    params = TGNG(association="trajectory", theta=0.4, delta=1.0, max_age=None).get_params()
    state = TGNGState(
        params=params, sensor_dim=2, motor_dim=2,
        # node 2 far behind (left, by ~1e-190) and node 3 far ahead (approached, by ~1e-167),
        # both neighbours of the winner 1 and joined by an edge
        nodes=np.array([[0.0, 0.0], [1.0, 0.0], [-12.0, 0.0], [12.0, 0.0]]),
        edge_ids=np.arange(4), edges=np.array([[0, 1], [1, 2], [1, 3], [2, 3]]),
        experience=np.zeros((4, 2)), motors=np.zeros((4, 2, 2)), age=np.zeros(4),
        next_edge_id=4, previous_winner=0, previous_input=np.array([0.1, 0.0]), n_steps=1,
    )
    model = TGNG.from_state(state).partial_fit(np.array([[0.9, 0.0]]), np.array([[0.8, 0.0]]))
    assert np.isfinite(model.motors_).all() and model.experience_[0, 0] == pytest.approx(1.0)


def test_stall_forgets_the_out_edges_a_failed_move_contradicts():
    # Nodes 0, 1, 2 along +x, walked 0 -> 1 -> 2 -> 1 -> 0 -> 1 (steps of 1), then at node 1
    # the motor (+1, 0.1) is executed twice and the input hardly changes: the move failed.
    X = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0],
                  [1.0, 0.01], [1.0, 0.01]])
    M = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0], [1.0, 0.0],
                  [1.0, 0.1], [1.0, 0.1]])
    params = {"theta": 0.4, "delta": 1.0, "max_age": None}
    before = TGNG(**params).partial_fit(X[:6], M[:6])
    model = TGNG(**params, stall=0.1).partial_fit(X, M)
    edges = {tuple(e): i for i, e in enumerate(model.edges_.tolist())}
    e01, e12 = edges[(1, 0)], edges[(2, 1)]  # inserted nodes link [new, nearest]
    # 1 -> 2 (traversed once) points along +x, within 45 degrees of (1, 0.1): halved below
    # one traversal, so forgotten (exp and motor 0);
    # 1 -> 0 points the other way and 2 -> 1 is the other direction: kept as they were.
    assert model.experience_[e12].tolist() == [before.experience_[e12][0], 0.0]
    assert model.motors_[e12][1].tolist() == [0.0, 0.0]
    assert model.motors_[e12][0].tolist() == before.motors_[e12][0].tolist()
    assert model.experience_[e01].tolist() == before.experience_[e01].tolist()
    # the stalled steps (changes 0.01 and 0) are left out of the mean input change, which
    # stays the median of the five moves of 1
    assert model.get_state().input_change == 1.0
    # without stall the same stream keeps every edge
    plain = TGNG(**params, stall=0.0).partial_fit(X, M)
    assert plain.experience_.tolist() == before.experience_.tolist()
    # the planner no longer goes 1 -> 2
    g = model.graph()
    assert (1, 2) not in set(zip(g.sources.tolist(), g.indices.tolist(), strict=True))


def _pushed(pushes: int) -> TGNG:
    """Nodes 0..3 at 0, 1, 2, 3 (1-D), walked 0 1 2 3 2 1 2 1, then ``pushes`` failed moves
    (+1, the input unchanged) at node 1, whose edge 1 -> 2 has been traversed twice."""
    X = np.array([[0.0], [1.0], [2.0], [3.0], [2.0], [1.0], [2.0], [1.0], *[[1.0]] * pushes])
    M = np.array([[0.0], [1.0], [1.0], [1.0], [-1.0], [-1.0], [1.0], [-1.0],
                  *[[1.0]] * pushes])
    params = {"theta": 0.5, "delta": 1.0, "adapt": 0.0, "max_age": None, "stall": 0.1}
    return TGNG(**params).partial_fit(X, M)


def test_a_failed_move_halves_the_experience_it_contradicts_and_ages_the_neighbours():
    before, once, twice = _pushed(0), _pushed(1), _pushed(2)
    edges = {tuple(sorted(e)): i for i, e in enumerate(before.edges_.tolist())}
    e01, e12, e23 = edges[(0, 1)], edges[(1, 2)], edges[(2, 3)]
    side = 1 if before.edges_[e12][0] == 2 else 0  # the direction 1 -> 2
    assert before.experience_[e12][side] == 2.0
    # one push is evidence, not proof: two traversals become one; the motor average is kept
    assert once.experience_[e12][side] == 1.0
    assert once.motors_[e12][side].tolist() == before.motors_[e12][side].tolist()
    # the second leaves less than one traversal: the direction is forgotten
    assert twice.experience_[e12][side] == 0.0
    assert twice.motors_[e12][side].tolist() == [0.0]
    # the other direction, and 1 -> 0 (pointing away from the push), are kept
    assert twice.experience_[e12][1 - side] == before.experience_[e12][1 - side]
    assert twice.experience_[e01].tolist() == before.experience_[e01].tolist()
    # the robot stood still: node 1's own edges do not age; its neighbour 2's edge to 3
    # ages by one a push (GNG step 4, as if 2 had won without taking it)
    assert [m.age_[e01] for m in (once, twice)] == [before.age_[e01]] * 2
    assert [m.age_[e12] for m in (once, twice)] == [before.age_[e12]] * 2
    assert [m.age_[e23] - before.age_[e23] for m in (once, twice)] == [1.0, 2.0]
    # a store is told of every edge that changed: 1 -> 2 (halved) and 2-3 (aged only)
    model = _pushed(0)
    model.take_changes()
    model.partial_fit(np.array([[1.0]]), np.array([[1.0]]))
    changes = model.take_changes()
    assert int(model.edge_ids_[e12]) in changes.edges.tolist()
    assert int(model.edge_ids_[e23]) in changes.aged.tolist()
    # ageing the neighbours never removes the winner's own edges, even those older than a
    # max_age lowered since they aged
    model.set_params(max_age=1)
    model.partial_fit(np.array([[1.0]]), np.array([[1.0]]))
    pairs = {tuple(sorted(e)) for e in model.edges_.tolist()}
    assert (0, 1) in pairs and (1, 2) in pairs and (2, 3) not in pairs
    # without the rule a step that changes nothing is an ordinary step: 1's edges age
    plain = TGNG(theta=0.5, delta=1.0, adapt=0.0, max_age=None, stall=0.0).partial_fit(
        np.array([[0.0], [1.0], [2.0], [3.0], [2.0], [1.0], [2.0], [1.0], [1.0]]),
        np.array([[0.0], [1.0], [1.0], [1.0], [-1.0], [-1.0], [1.0], [-1.0], [1.0]]))
    assert plain.experience_[e12][side] == 2.0 and plain.age_[e12] == before.age_[e12] + 1


def test_a_move_the_robot_reports_failed_is_a_failed_move_whatever_the_input_did():
    # the stream of _pushed(1), but the push's reading moved by 0.4 (a slide), more than
    # stall (0.1) times the median change (1): stall alone does not see it, the flag does
    X = np.array([[0.0], [1.0], [2.0], [3.0], [2.0], [1.0], [2.0], [1.0], [1.4]])
    M = np.array([[0.0], [1.0], [1.0], [1.0], [-1.0], [-1.0], [1.0], [-1.0], [1.0]])
    params = {"theta": 0.5, "delta": 1.0, "adapt": 0.0, "max_age": None, "stall": 0.1}
    flag = np.zeros(len(X), dtype=bool)
    flag[-1] = True
    seen = TGNG(**params).partial_fit(X, M, failed=flag)
    unseen = TGNG(**params).partial_fit(X, M)
    pushed = _pushed(1)
    assert seen.experience_.tolist() == pushed.experience_.tolist()
    assert unseen.experience_.tolist() != pushed.experience_.tolist()
    # the reading moved, so the robot may not stand at node 1's cell: the neighbours' edges
    # do not age (the push that left the input as it was aged node 2's edge to 3 by one)
    edges = {tuple(sorted(e)): i for i, e in enumerate(seen.edges_.tolist())}
    e23 = edges[(2, 3)]
    assert seen.age_.tolist() == _pushed(0).age_.tolist()
    assert pushed.age_[e23] == seen.age_[e23] + 1
    # reported where the input stood still, it is the whole rule, as stall alone finds it
    still = np.array([*X[:-1], X[-2]])
    told = TGNG(**params).partial_fit(still, M, failed=flag)
    assert told.age_.tolist() == pushed.age_.tolist()
    assert told.experience_.tolist() == pushed.experience_.tolist()
    # with any stall (but 0, the rule off), and in fit as in partial_fit
    small = TGNG(**{**params, "stall": 1e-9}).fit(X, M, None, flag)
    assert small.experience_.tolist() == pushed.experience_.tolist()
    off = TGNG(**{**params, "stall": 0.0}).fit(X, M, None, flag)
    assert off.experience_.tolist() == TGNG(**{**params, "stall": 0.0}).fit(
        X, M).experience_.tolist()
    # not where an episode starts, nor without a motor
    for where in ({"resets": flag}, {"motors": np.where(flag[:, None], 0.0, M)}):
        args = {"sensors": X, "motors": M, "resets": None, **where}
        a = TGNG(**params).partial_fit(**args, failed=flag)
        b = TGNG(**params).partial_fit(**args)
        assert a.experience_.tolist() == b.experience_.tolist()
    with pytest.raises(InvalidInput, match="failed must have shape"):
        TGNG(**params).partial_fit(X, M, failed=flag[:-1])


def test_reported_failures_learn_the_same_in_one_call_or_in_pieces():
    # a stream long enough for the arrays to grow several times, failed moves reported
    traj = explore("maze", 6_000, seed=3, failed_moves=True)
    whole = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets, traj.failed)
    part = TGNG()
    for lo in range(0, 6_000, 97):
        hi = min(lo + 97, 6_000)
        part.partial_fit(traj.sensors[lo:hi], traj.motors[lo:hi], traj.resets[lo:hi],
                         traj.failed[lo:hi])
    assert whole.n_nodes_ > 256 and traj.failed.sum() > 500
    assert part.experience_.tolist() == whole.experience_.tolist()
    assert part.age_.tolist() == whole.age_.tolist()


def _chain(nu: float, max_age: int | None, rows: list[float]) -> TGNG:
    """Nodes A, B, C at 0, 1, 2 (1-D, inserted in that order: edges A-B and B-C), then the
    readings ``rows`` from a fresh episode (the first of them a reset)."""
    X = np.array([[0.0], [1.0], [2.0], *[[r] for r in rows]])
    M = np.ones((len(X), 1))
    R = np.zeros(len(X), dtype=bool)
    R[3] = True
    params = {"theta": 0.5, "delta": 1.0, "adapt": 0.0, "max_age": max_age, "stall": 0.0}
    return TGNG(**params, neighbour_ageing=nu).partial_fit(X, M, R)


def _age_of(model: TGNG, u: int, v: int) -> float | None:
    for (a, b), age in zip(model.edges_.tolist(), model.age_.tolist(), strict=True):
        if {a, b} == {u, v}:
            return age
    return None


@pytest.mark.parametrize("nu", [0.0, 0.25, 1.0])
def test_neighbour_ageing_ages_the_edges_of_the_winners_neighbours(nu):
    # The robot stays at A for five steps after the reset row: A wins each, so A-B ages by
    # one a step (GNG step 4); B is A's neighbour, so B's other edge, B-C, ages by nu a step.
    # (A-B starts at nu: C won the step it was inserted, and B, its neighbour, has A-B.)
    model = _chain(nu, None, [0.0] * 6)
    assert model.n_nodes_ == 3
    assert _age_of(model, 0, 1) == 5.0 + nu
    assert _age_of(model, 1, 2) == 5 * nu


@pytest.mark.parametrize(("nu", "alive", "gone"), [(1.0, 5, 6), (0.0, 10, 11)])
def test_neighbour_ageing_removes_an_edge_the_traffic_next_to_it_never_takes(nu, alive, gone):
    # After the reset row at A the robot goes B, A, B, A, ...: A-B is learned every step, B-C
    # never. B's wins age B-C by one; with nu, A's wins age it by nu as well (B is A's
    # neighbour). max_age 5: B-C is gone after 6 steps with nu = 1, after 11 with nu = 0
    # (six wins of B), and A-B stays.
    for steps, present in ((alive, True), (gone, False)):
        model = _chain(nu, 5, ([0.0] + [1.0, 0.0] * 6)[:steps + 1])
        assert (_age_of(model, 1, 2) is not None) == present
        assert _age_of(model, 0, 1) == 0.0


def test_neighbour_ageing_continues_exactly_from_a_stored_state():
    # no new learned state: the parameter is stored with the state, and a state stored
    # before it existed learned without it (ABSENT_PARAMS)
    traj = explore("teleport", 4_000, seed=3)
    whole = TGNG(neighbour_ageing=0.5).partial_fit(traj.sensors, traj.motors, traj.resets)
    part = TGNG(neighbour_ageing=0.5).partial_fit(traj.sensors[:2_000], traj.motors[:2_000],
                                                  traj.resets[:2_000])
    state = part.get_state()
    assert state.learner_params()["neighbour_ageing"] == 0.5
    again = TGNG.from_state(state).partial_fit(traj.sensors[2_000:], traj.motors[2_000:],
                                               traj.resets[2_000:])
    assert again.age_.tolist() == whole.age_.tolist()
    assert again.edges_.tolist() == whole.edges_.tolist()
    params = {k: v for k, v in state.params.items() if k != "neighbour_ageing"}
    assert replace(state, params=params).learner_params()["neighbour_ageing"] == 0.0


def test_neighbour_ageing_off_is_the_paper_learner():
    traj = explore("teleport", 3_000, seed=2)
    a = TGNG().partial_fit(traj.sensors, traj.motors, traj.resets)
    b = TGNG(neighbour_ageing=0.0).partial_fit(traj.sensors, traj.motors, traj.resets)
    c = TGNG(neighbour_ageing=0.5).partial_fit(traj.sensors, traj.motors, traj.resets)
    assert a.age_.tolist() == b.age_.tolist() and a.edges_.tolist() == b.edges_.tolist()
    assert c.n_nodes_ == a.n_nodes_  # ageing moves no node and inserts none
    assert c.age_.sum() > a.age_.sum()


def test_stall_needs_a_motor_and_a_known_change():
    # No motor (a robot standing still) is no failed move; nor is the first step, before
    # any change of input was seen.
    X = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    M = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    params = {"theta": 0.4, "delta": 1.0, "max_age": None}
    assert (TGNG(**params, stall=0.5).partial_fit(X, M).experience_.tolist()
            == TGNG(**params).partial_fit(X, M).experience_.tolist())
    first = np.array([[0.0, 0.0], [0.0, 0.0]])
    model = TGNG(**params, stall=0.5).partial_fit(first, np.array([[0.0, 0.0], [1.0, 0.0]]))
    assert model.n_nodes_ == 1 and model.get_state().n_changes == 0.0


def test_a_state_without_a_newer_parameter_keeps_the_value_it_was_learned_with():
    traj = explore("teleport", 3_000, seed=4)
    old = TGNG(theta=0.4, confidence=0.0, adapt=0.0).partial_fit(traj.sensors, traj.motors,
                                                                 traj.resets)
    # a state stored before confidence and adapt existed (or changed their defaults)
    params = {k: v for k, v in old.get_params().items() if k not in ("confidence", "adapt")}
    state = replace(old.get_state(), params=params)
    restored = TGNG.from_state(state)
    assert (restored.confidence, restored.adapt) == (0.0, 0.0)  # not today's defaults
    assert SensorimotorGraph.from_state(state).confidence is None
    restored.partial_fit(traj.sensors[:500], traj.motors[:500])
    old.partial_fit(traj.sensors[:500], traj.motors[:500])
    assert restored.get_state().differences(old.get_state()) == []
    assert TGNG().confidence == 3.0 and TGNG().adapt == 0.05


def test_a_state_without_auto_factor_keeps_the_factor_it_was_learned_with():
    traj = explore("teleport", 3_000, seed=4)
    old = TGNG(theta="auto", auto_factor=0.8).partial_fit(traj.sensors, traj.motors, traj.resets)
    params = {k: v for k, v in old.get_params().items() if k != "auto_factor"}
    restored = TGNG.from_state(replace(old.get_state(), params=params))
    assert restored.auto_factor == 0.8 != TGNG().auto_factor  # stored before it changed
    restored.partial_fit(traj.sensors[:500], traj.motors[:500])
    old.partial_fit(traj.sensors[:500], traj.motors[:500])
    assert restored.get_state().differences(old.get_state()) == []
