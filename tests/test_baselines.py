"""The baselines of tgng.baselines: GNG, TGNG with sensory edges, the grid map, on hand-made
streams, and plugged into the evaluation (issue 8, item 8)."""

import json

import numpy as np
import pytest

from tgng.baselines import GNG, GridMap, SensoryTGNG
from tgng.evaluation import run_seed
from tgng.exceptions import InvalidInput, InvalidParameter, NotFittedError
from tgng.learner import TGNG
from tgng.planner import NoPath, plan
from tgng.world import explore


def _stream(points, motors=None):
    X = np.asarray(points, dtype=float)
    M = np.zeros_like(X) if motors is None else np.asarray(motors, dtype=float)
    return X, M


# ------------------------------------------------------------------------------------ GNG
def test_gng_links_winner_and_second_winner_and_moves_them_by_eps():
    X, M = _stream([[0, 0], [1, 0], [0.3, 0], [0.8, 0]],
                   [[0, 0], [1, 0], [-0.7, 0], [0.5, 0]])
    model = GNG(eps_b=0.5, eps_n=0.1, insert_every=0, decay=1.0).partial_fit(X, M)
    # Row 2: s1 = 0, s2 = 1; w0 <- 0 + .5 (.3 - 0) = .15 (no neighbours yet); edge 0 - 1.
    # Row 3: s1 = 1, s2 = 0; w1 <- 1 + .5 (.8 - 1) = .9; neighbour w0 <- .15 + .1 (.8 - .15).
    w0 = 0.15 + 0.1 * (0.8 - 0.15)
    assert np.allclose(model.nodes_, [[w0, 0], [0.9, 0]], rtol=0, atol=1e-15)
    assert model.edges_.tolist() == [[0, 1]]
    # The winner went 1 -> 0 (row 2), then 0 -> 1 (row 3): one traversal each way.
    assert model.experience_.tolist() == [[1.0, 1.0]]
    assert np.allclose(model.motors_[0], [[0.5, 0], [-0.7, 0]])
    # Step 5: the squared distance to the winner accumulates (decay 1: nothing fades).
    assert np.allclose(model.error_, [0.3**2, 0.2**2])
    assert model.n_nodes_ == 2 and model.n_edges_ == 1 and model.n_steps_ == 4
    assert (model.n_changes_, model.n_recorded_) == (2, 2)


def test_gng_inserts_between_the_largest_errors_and_ages_out_edges_and_nodes():
    X, M = _stream([[0, 0], [1, 0], [0.3, 0], [0.8, 0], [0.4, 0], [0.4, 0], [0.4, 0]])
    model = GNG(eps_b=0.5, eps_n=0.1, insert_every=4, decay=1.0, alpha=0.5,
                max_age=2).partial_fit(X[:4], M[:4])
    w0, w1 = 0.15 + 0.1 * (0.8 - 0.15), 0.9
    # Step 9 after row 4: q = 0 (error .09), f = 1 (.04); r halfway; q - f replaced by
    # r - q and r - f, which no traversal has taught yet.
    assert np.allclose(model.nodes_[:, 0], [w0, w1, (w0 + w1) / 2])
    assert model.edges_.tolist() == [[2, 0], [2, 1]]
    assert not model.experience_.any() and model.n_edges_ == 0
    assert np.allclose(model.error_, [0.5 * 0.09, 0.5 * 0.04, 0.5 * 0.09])
    # Rows 5-7 at .4: node 2 wins, node 0 is second. Edge 2 - 1 ages 1, 2, 3 > max_age:
    # removed, and node 1, left without edges, with it. The nodes are renumbered.
    model.partial_fit(X[4:], M[4:])
    assert model.n_nodes_ == 2
    assert model.edges_.tolist() == [[1, 0]]
    assert model.age_.tolist() == [0.0]


def test_gng_stops_inserting_at_max_nodes():
    traj = explore("empty", 3_000, seed=0)
    model = GNG(insert_every=10, max_nodes=50).partial_fit(traj.sensors, traj.motors,
                                                          traj.resets)
    assert model.n_nodes_ <= 50
    unlimited = GNG(insert_every=10).partial_fit(traj.sensors, traj.motors, traj.resets)
    assert unlimited.n_nodes_ > 50


# ---------------------------------------------------------------------------- SensoryTGNG
def test_sensory_tgng_grows_the_nodes_tgng_grows():
    traj = explore("teleport", 5_000, seed=3)
    sensory = SensoryTGNG(theta=0.4).partial_fit(traj.sensors, traj.motors, traj.resets)
    tgng = TGNG(theta=0.4, delta=0.3, adapt=0.0).partial_fit(traj.sensors, traj.motors,
                                                             traj.resets)
    assert np.array_equal(sensory.nodes_, tgng.nodes_)  # eq. 1, the same nodes bit for bit
    assert not np.array_equal(sensory.edges_, tgng.edges_)


def test_sensory_tgng_does_not_link_a_jump_that_tgng_links():
    # Nodes at 0, 1, 2 along x; then the reading jumps from 2 back to 0 (a teleporter).
    X, M = _stream([[0, 0], [1, 0], [2, 0], [0, 0]], [[0, 0], [1, 0], [1, 0], [3, 3]])
    sensory = SensoryTGNG(theta=0.5, delta=1.0).partial_fit(X, M)
    # Each new node is linked to the nearest old one (its second nearest); at the jump the
    # nearest two are 0 and 1, already linked; 2 -> 0 has no edge, so it is not recorded.
    assert sensory.edges_.tolist() == [[1, 0], [2, 1]]
    assert sensory.experience_.tolist() == [[0.0, 1.0], [0.0, 1.0]]
    tgng = TGNG(theta=0.5, delta=1.0).partial_fit(X, M)
    assert [2, 0] in tgng.edges_.tolist()  # temporal linking: the jump is an edge
    assert sensory.n_sensory_edges_ == 2 and sensory.n_edges_ == 2
    assert (sensory.n_changes_, sensory.n_recorded_) == (3, 2)  # the jump is the lost one


# -------------------------------------------------------------------------------- GridMap
def test_grid_map_cells_and_transitions_of_a_five_step_stream():
    X, M = _stream([[0.5, 0.5], [1.5, 0.5], [1.6, 0.4], [0.5, 0.5], [1.5, 0.5]],
                   [[0, 0], [1, 0], [0.1, -0.1], [-1.1, 0.1], [1, 0]])
    model = GridMap(theta=1.0).partial_fit(X, M)
    assert model.cells_.tolist() == [[0, 0], [1, 0]]
    assert model.nodes_.tolist() == [[0.5, 0.5], [1.5, 0.5]]  # the cell centres
    assert model.visits_.tolist() == [2, 3]
    # Transitions 0 -> 1, (1 -> 1 is none), 1 -> 0, 0 -> 1.
    assert model.edges_.tolist() == [[0, 1]]
    assert model.experience_.tolist() == [[2.0, 1.0]]
    assert np.allclose(model.motors_[0], [[1, 0], [-1.1, 0.1]])
    # An episode start cuts the transition into it.
    cut = GridMap(theta=1.0).partial_fit(X, M, resets=[True, False, False, True, False])
    assert cut.experience_.tolist() == [[2.0, 0.0]]


def test_grid_map_learns_the_same_map_in_one_batch_or_many():
    traj = explore("teleport", 4_000, sensor="distance", seed=1)
    whole = GridMap(theta=5.0).partial_fit(traj.sensors, traj.motors, traj.resets)
    parts = GridMap(theta=5.0)
    for a, b in ((0, 7), (7, 1_500), (1_500, 4_000)):
        parts.partial_fit(traj.sensors[a:b], traj.motors[a:b], traj.resets[a:b])
    for name in ("cells_", "visits_", "edges_", "experience_", "motors_"):
        assert np.array_equal(getattr(whole, name), getattr(parts, name)), name
    assert whole.n_features_in_ == 8


# ----------------------------------------------------------------------------- all three
BASELINES = [(GNG, {"insert_every": 20}), (SensoryTGNG, {"theta": 0.4}),
             (GridMap, {"theta": 0.4})]


@pytest.fixture(params=BASELINES, ids=lambda p: p[0].__name__)
def model(request):
    """A new, unfitted baseline."""
    cls, params = request.param
    return cls(**params)


def test_graph_holds_exactly_the_traversed_directions_and_plans(model):
    traj = explore("teleport", 3_000, seed=0)
    model.fit(traj.sensors, traj.motors, traj.resets)
    g = model.graph()
    assert g.n_nodes == model.n_nodes_ and g.nodes.shape == (model.n_nodes_, 2)
    directed = set()  # (u, v) wherever exp_uv > 0
    for (u, v), (a, b) in zip(model.edges_.tolist(), model.experience_.tolist(), strict=True):
        if a > 0:
            directed.add((u, v))
        if b > 0:
            directed.add((v, u))
    assert set(zip(g.sources.tolist(), g.indices.tolist(), strict=True)) == directed
    assert (g.experience > 0).all() and g.motor.shape == (len(g.indices), 2)
    start, goal = g.nearest(traj.sensors[100]), g.nearest(traj.sensors[2_000])
    try:
        p = plan(g, start, goal)
    except NoPath:
        return
    assert p.nodes[0] == start and p.nodes[-1] == goal


def test_same_exploration_seed_same_map(model):
    def learn(seed):
        traj = explore("maze", 2_000, seed=seed)
        return type(model)(**model.get_params()).partial_fit(traj.sensors, traj.motors,
                                                             traj.resets)

    a, b, c = learn(5), learn(5), learn(6)
    for name in ("nodes_", "edges_", "experience_", "motors_"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.nodes_, c.nodes_)


def test_run_seed_learns_a_fresh_copy_of_the_model(model):
    result = run_seed("empty", steps=2_000, seed=2, model=model)[0]
    traj = explore("empty", 2_000, seed=2)
    alone = type(model)(**model.get_params()).fit(traj.sensors, traj.motors, traj.resets)
    assert result.score.nodes == alone.n_nodes_ and result.score.edges == alone.n_edges_
    assert result.score.pairs == 72
    with pytest.raises(NotFittedError):  # the instance passed is a template, left unfitted
        model.graph()


@pytest.mark.parametrize("bad", [GNG(eps_b=2.0), GNG(max_nodes=1), GNG(insert_every=-1),
                                 SensoryTGNG(theta=0), SensoryTGNG(max_age=0),
                                 GridMap(theta=-1.0), GridMap(beta_m=0)])
def test_invalid_parameters_are_named(bad):
    X, M = _stream([[0, 0], [1, 0]])
    with pytest.raises(InvalidParameter):
        bad.partial_fit(X, M)


def test_invalid_streams_are_refused():
    X, M = _stream([[0, 0], [1, 0]])
    with pytest.raises(InvalidInput):
        GridMap().partial_fit(X, None)
    with pytest.raises(InvalidInput):
        GNG().partial_fit([[np.nan, 0.0], [0.0, 0.0]], M)
    model = SensoryTGNG().partial_fit(X, M)
    with pytest.raises(InvalidInput):  # the dimensions of the first batch stay
        model.partial_fit(np.zeros((2, 3)), M)
    with pytest.raises(InvalidParameter):
        GNG().set_params(theta=1.0)
    assert repr(GridMap(theta=5.0)) == "GridMap(theta=5.0, beta_m=0.05)"


def test_baselines_experiment_writes_every_method_per_case(tmp_path, capsys):
    from tgng.cli import main

    status = main(["experiment", "baselines", "--seeds", "1", "--scale", "0.01",
                   "--cases", "teleport-xy-100k", "--out", str(tmp_path)])
    assert status == 0
    payload = json.loads((tmp_path / "baselines.json").read_text())
    methods = {row["method"] for row in payload["rows"]}
    assert methods == {"TGNG", "GNG", "TGNG, sensory edges", "grid"}
    assert {row["steps"] for row in payload["rows"]} == {1_000}
    out = capsys.readouterr().out
    assert "teleport-xy-100k" in out and "grid" in out
