"""The winner-search grid finds exactly the scan's winner (ties included), and a learner that
uses it learns the identical map."""

from types import SimpleNamespace

import numpy as np
import pytest

from tgng import _grid
from tgng.learner import TGNG
from tgng.world import explore


def _grid_for(W: np.ndarray, h: float):
    n = len(W)
    size = 1 << int(8 * n).bit_length()
    g = SimpleNamespace(h=h, gnext=np.full(n, -1, dtype=np.int64),
                        gcell=np.zeros((n, 2), dtype=np.int64),
                        hkeys=np.zeros((size, 2), dtype=np.int64),
                        hhead=np.full(size, -1, dtype=np.int64), gint=np.zeros(4, dtype=np.int64))
    assert _grid.grid_build(W, n, h, g.gnext, g.gcell, g.hkeys, g.hhead, g.gint)
    return g


@pytest.mark.parametrize("d", [2, 3, 8])
@pytest.mark.parametrize("h", [0.05, 0.5, 3.0])
def test_grid_nearest_equals_the_scan_on_random_and_tied_points(d, h):
    rng = np.random.default_rng(d)
    # Points on a coarse lattice, so that many queries are at exactly equal distances.
    W = rng.integers(0, 12, size=(3000, d)).astype(float) * 0.5
    g = _grid_for(W, h)
    queries = np.vstack([rng.integers(0, 12, size=(300, d)) * 0.5 + 0.25,  # ties
                         rng.uniform(-3, 9, size=(300, d)),                 # anywhere
                         W[:50]])                                           # on a node
    for x in queries:
        assert _grid.grid_nearest(W, len(W), x, h, g.gnext, g.hkeys, g.hhead) == \
            _grid.nearest(W, len(W), x)


def test_far_readings_fall_back_to_the_scan():
    W = np.random.default_rng(1).uniform(0, 10, size=(500, 2))
    g = _grid_for(W, 0.3)
    for x in ([1e100, 5.0], [5.0, -1e120], [1e6, 1e6]):
        x = np.array(x)
        assert _grid.grid_nearest(W, 500, x, 0.3, g.gnext, g.hkeys, g.hhead) == \
            _grid.nearest(W, 500, x)


def test_moving_a_node_keeps_the_grid_exact():
    rng = np.random.default_rng(2)
    W = rng.uniform(0, 5, size=(400, 2))
    g = _grid_for(W, 0.25)
    for i in rng.integers(0, 400, size=200):
        W[i] += rng.normal(0, 0.5, size=2)
        assert _grid.grid_move(W, i, 0.25, g.gnext, g.gcell, g.hkeys, g.hhead, g.gint)
    for x in rng.uniform(-1, 6, size=(300, 2)):
        assert _grid.grid_nearest(W, 400, x, 0.25, g.gnext, g.hkeys, g.hhead) == \
            _grid.nearest(W, 400, x)


def _both(traj, **params):
    grid, scan = TGNG(**params), TGNG(**params)
    grid._INDEX_MIN_NODES = 64  # use the grid from small maps on
    scan._INDEX_MIN_NODES = 0  # never
    grid.partial_fit(traj.sensors, traj.motors, traj.resets)
    scan.partial_fit(traj.sensors, traj.motors, traj.resets)
    assert grid._gint[2] == 1 and grid._gint[0] >= 64  # the grid was in use
    return grid.get_state().differences(scan.get_state())


@pytest.mark.parametrize(
    ("maze", "sensor", "params"),
    [
        ("teleport", "xy", {"theta": 0.15}),
        ("teleport", "xy", {"theta": "auto", "adapt": 0.05, "min_share": 0.2}),
        ("generated:islands:2", "xy", {"theta": 0.2, "association": "trajectory"}),
        ("maze", "distance", {"theta": 3.0}),
    ],
)
def test_a_learner_with_the_grid_learns_the_identical_map(maze, sensor, params):
    traj = explore(maze, 30_000, sensor=sensor, seed=4, noise=0.1 if sensor == "xy" else 0.0)
    assert _both(traj, **params) == []


def test_one_dimensional_readings_are_scanned():
    X = np.linspace(0, 100, 5000).reshape(-1, 1)
    model = TGNG(theta=0.01)
    model._INDEX_MIN_NODES = 64
    model.partial_fit(X, np.ones_like(X))
    assert model.n_nodes_ > 64 and model._gint[2] == 0  # no grid over one coordinate
