"""/plan toward a new goal on a large map: a search that stops at the start, the same answer as
the goal field's, and the field computed and cached once the goal is asked for again."""

from typing import Any

import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, new_map, walk

import service.domain.planning
from service.domain.views import MapView


@pytest.fixture
def goal_fields(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Every map counts as large; the goals whose field /plan computes, in order."""
    monkeypatch.setattr(service.domain.planning, "WHOLE_FIELD_MAX_NODES", 0)
    calls: list[int] = []
    real = service.domain.planning.goal_field

    def counting(*args: Any, **kwargs: Any) -> Any:
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(service.domain.planning, "goal_field", counting)
    return calls


def _learned(client: TestClient, **params: Any) -> int:
    """A map of two episodes far apart (nothing links them), with these learner parameters."""
    map_id = new_map(client, **params)
    for stream in (walk(300, seed=4), walk(60, seed=5, start=(20.0, 20.0))):
        r = client.post(
            f"/v1/maps/{map_id}/observations", json={"observations": as_observations(stream)}
        )
        assert r.status_code == 200, r.text
    return map_id


BODIES = [
    {"start": {"node": 0}, "goal": {"sensor": [4.0, 4.0]}},
    {"start": {"sensor": [4.0, 0.0]}, "goal": {"sensor": [0.0, 4.0]}, "gamma": 0.8},
    {
        "start": {"sensor": [0.0, 0.0]},
        "goal": {"sensor": [4.0, 4.0]},
        "constraints": {"direction_penalties": {"+x": 0.5, "-y": 0.2}, "avoid_nodes": [3, 5]},
    },
    {
        "start": {"sensor": [0.0, 4.0]},
        "goal": {"sensor": [4.0, 0.0]},
        "constraints": {"effort": 0.01},
    },
    {
        "start": {"sensor": [0.0, 0.0]},
        "goal": {"sensor": [4.0, 4.0]},
        "constraints": {"avoid_regions": [{"center": [2.0, 2.0], "radius": 0.6}]},
    },
    {"start": {"node": 2}, "goal": {"node": 2}},
    # no path: the map's (another episode), and the constraints' (the goal avoided)
    {"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [22.0, 22.0]}},
    {"start": {"node": 0}, "goal": {"node": 1}, "constraints": {"avoid_nodes": [1]}},
    {"start": {"node": 1}, "goal": {"node": 4}, "constraints": {"avoid_nodes": [1]}},
]


@pytest.mark.parametrize("params", [{}, {"confidence": 2.0}], ids=["plain", "confidence"])
def test_a_new_goals_plan_is_the_fields_and_a_second_one_caches_the_field(
    client: TestClient, goal_fields: list[int], params: dict[str, Any]
) -> None:
    map_id = _learned(client, **params)
    url = f"/v1/maps/{map_id}/plan"
    statuses = set()
    for i, body in enumerate(BODIES):
        body = {"gamma": 0.9 - 0.01 * i, **body}  # one key per body
        searched = client.post(url, json=body)  # a new goal: no field
        assert goal_fields == []
        from_field = client.post(url, json=body)  # asked again: the field, computed and cached
        computed = len(goal_fields)
        cached = client.post(url, json=body)
        assert computed == len(goal_fields) == 1
        for r in (from_field, cached):
            assert (r.status_code, r.headers["content-type"]) == (
                searched.status_code,
                searched.headers["content-type"],
            )
            assert r.content == searched.content
        statuses.add(searched.status_code)
        goal_fields.clear()
    assert statuses == {200, 422}


def test_act_after_a_searched_plan_computes_the_field_once(
    client: TestClient, goal_fields: list[int]
) -> None:
    map_id = _learned(client)
    goal = {"sensor": [4.0, 4.0]}
    r = client.post(f"/v1/maps/{map_id}/plan", json={"start": {"node": 0}, "goal": goal})
    assert r.status_code == 200 and goal_fields == []
    for sensor in ([0.0, 0.0], [0.5, 0.0]):
        act = client.post(f"/v1/maps/{map_id}/act", json={"sensor": sensor, "goal": goal})
        assert act.status_code == 200, act.text
    assert len(goal_fields) == 1
    again = client.post(f"/v1/maps/{map_id}/plan", json={"start": {"node": 0}, "goal": goal})
    assert again.content == r.content and len(goal_fields) == 1


def test_seen_remembers_the_last_cache_size_keys() -> None:
    view = MapView(1, 1, 2, 2, graph=None, tree=None, cache_size=2)  # type: ignore[arg-type]
    assert [view.seen(k) for k in ("a", "b", "a")] == [False, False, True]
    assert view.seen("c") is False  # "b" was the least recent: forgotten
    assert [view.seen(k) for k in ("a", "c", "b")] == [True, True, False]
    none = MapView(1, 1, 2, 2, graph=None, tree=None, cache_size=0)  # type: ignore[arg-type]
    assert [none.seen("a"), none.seen("a")] == [False, False]
