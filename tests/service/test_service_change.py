"""A world that changes, streamed through the API: failed moves re-route /plan and /act as
they re-route the library's plan."""

import numpy as np
from fastapi.testclient import TestClient
from svc_helpers import new_map

from tgng.controller import control_motor
from tgng.learner import TGNG
from tgng.planner import goal_activation, plan

# A square loop walked both ways, then two pushes (+1, 0) at (0, 0) that change nothing
# (the passage to (1, 0) has closed): tests/test_change.py's stream.
X = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0], [0.0, 1.0], [1.0, 1.0],
     [1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
M = [None] + np.diff(np.array(X[:9]), axis=0).tolist() + [[1.0, 0.0], [1.0, 0.0]]
PARAMS = {"theta": 0.4, "delta": 1.0, "max_age": None, "stall": 0.1}


def _ingest(client: TestClient, map_id: int, lo: int, hi: int) -> None:
    obs = [{"sensor": X[t], "motor": M[t], "reset": t == 0} for t in range(lo, hi)]
    r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
    assert r.status_code == 200, r.text


def _plan_and_act(client: TestClient, map_id: int) -> tuple[list[int], list[float]]:
    p = client.post(f"/v1/maps/{map_id}/plan",
                    json={"start": {"node": 0}, "goal": {"node": 1}})
    a = client.post(f"/v1/maps/{map_id}/act", json={"sensor": [0.0, 0.0], "goal": {"node": 1}})
    assert p.status_code == 200 and a.status_code == 200, (p.text, a.text)
    return p.json()["nodes"], a.json()["motor"]


def _library(n: int) -> tuple[list[int], list[float]]:
    motors = np.array([m or [0.0, 0.0] for m in M[:n]])
    graph = TGNG(**PARAMS).partial_fit(np.array(X[:n]), motors).graph()
    act = control_motor(graph, goal_activation(graph, 1, gamma=0.9), 0)
    return plan(graph, 0, 1).nodes, act.tolist()


def test_failed_moves_streamed_reroute_plan_and_act(client: TestClient) -> None:
    map_id = new_map(client, "changing", **PARAMS)
    _ingest(client, map_id, 0, 9)
    assert _plan_and_act(client, map_id) == _library(9) == ([0, 1], [1.0, 0.0])
    _ingest(client, map_id, 9, 11)  # the failed pushes
    nodes, motor = _plan_and_act(client, map_id)
    assert (nodes, motor) == _library(11)
    assert nodes == [0, 3, 2, 1] and motor == [0.0, 1.0]  # round the other way


def test_a_move_reported_failed_reroutes_however_the_reading_changed(client: TestClient) -> None:
    # the two pushes at (0, 0) now slide along the wall by 0.15 (the reading changes by more
    # than stall times the median change, so stall alone does not see them) and say so
    slid = [{"sensor": [0.0, 0.15 * k], "motor": [1.0, 0.0], "failed": True} for k in (1, 2)]
    unsaid = [{k: v for k, v in o.items() if k != "failed"} for o in slid]
    plans = []
    for pushes in (unsaid, slid):
        map_id = new_map(client, "sliding", **PARAMS)
        _ingest(client, map_id, 0, 9)
        r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": pushes})
        assert r.status_code == 200, r.text
        p = client.post(f"/v1/maps/{map_id}/plan",
                        json={"start": {"node": 0}, "goal": {"node": 1}})
        assert p.status_code == 200, p.text
        plans.append(p.json()["nodes"])
    assert plans == [[0, 1], [0, 3, 2, 1]]
    # as the library learns the same stream with the same reports
    sensors = np.array(X[:9] + [o["sensor"] for o in slid])
    motors = np.array([m or [0.0, 0.0] for m in M[:9]] + [o["motor"] for o in slid])
    failed = np.arange(len(sensors)) >= 9
    graph = TGNG(**PARAMS).partial_fit(sensors, motors, failed=failed).graph()
    assert plan(graph, 0, 1).nodes == plans[1]
