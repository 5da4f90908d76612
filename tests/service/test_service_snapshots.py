"""Snapshots: exact JSON round trip through import, GraphML and GeoJSON exports."""

import gc
import io
import json
import weakref
from typing import Any

import networkx as nx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from svc_helpers import as_observations, assert_problem, library_snapshot, new_map, walk

from service.exceptions import ServiceError
from tgng.learner import TGNG

JSON = {"content-type": "application/json"}


@pytest.fixture
def learned(client: TestClient) -> tuple[int, dict]:
    stream = walk(160, seed=11)
    map_id = new_map(client, "snap", theta=0.3)
    obs = as_observations(stream, 0, 100)
    r = client.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
    assert r.status_code == 200
    return map_id, stream


def test_json_snapshot_is_node_link_data(client: TestClient, learned: tuple[int, dict]) -> None:
    map_id, stream = learned
    r = client.get(f"/v1/maps/{map_id}/snapshot?format=json")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    assert r.headers["x-map-version"] == "2"
    data = r.json()
    assert data == library_snapshot("snap", {k: v[:100] for k, v in stream.items()}, theta=0.3)
    g = nx.node_link_graph(data, edges="edges")
    model = TGNG(theta=0.3).partial_fit(
        stream["sensors"][:100], stream["motors"][:100], resets=stream["resets"][:100]
    )
    want = model.graph().to_networkx()
    assert g.is_directed() and sorted(g.edges) == sorted(want.edges)
    assert all(g.nodes[n]["prototype"] == want.nodes[n]["prototype"] for n in want.nodes)
    assert all(g.edges[e] == want.edges[e] for e in want.edges)
    assert data["graph"]["params"] == model.get_params()
    assert data["graph"]["learner"]["n_steps"] == 100


def test_round_trip_and_continued_learning(client: TestClient, learned: tuple[int, dict]) -> None:
    map_id, stream = learned
    snap = client.get(f"/v1/maps/{map_id}/snapshot").content
    r = client.post("/v1/maps/import", content=snap, headers=JSON)
    assert r.status_code == 201, r.text
    copy = r.json()
    assert r.headers["location"] == f"/v1/maps/{copy['id']}"
    original = client.get(f"/v1/maps/{map_id}").json()
    for key in ("name", "sensor_dim", "motor_dim", "params", "nodes", "edges", "steps"):
        assert copy[key] == original[key]
    assert client.get(f"/v1/maps/{copy['id']}/snapshot").content == snap
    rest = {"observations": as_observations(stream, 100)}
    for target in (map_id, copy["id"]):
        assert client.post(f"/v1/maps/{target}/observations", json=rest).status_code == 200
    after = client.get(f"/v1/maps/{map_id}/snapshot").content
    assert client.get(f"/v1/maps/{copy['id']}/snapshot").content == after
    assert json.loads(after) == library_snapshot("snap", stream, 100, theta=0.3)


def _watch_parses(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any]]:
    """Record each parse of the import (of the whole body, ``load_json``; of a part of it,
    ``loads_strict``) with whether the collector ran, and each parsed document's end the
    same way."""
    from service.domain import snapshots
    from service.domain.ingest import load_json, loads_strict

    class Document(dict):  # a dict that can be watched for its end
        pass

    class Items(list):  # a list that can be (an edge list parsed on its own)
        pass

    seen: list[tuple[str, Any]] = []

    def watched(parse: Any, name: str) -> Any:
        def run(body: bytes, *what: str) -> Any:
            value = parse(body, *what)
            doc = Items(value) if isinstance(value, list) else Document(value)
            seen.append((name, gc.isenabled()))
            weakref.finalize(doc, lambda: seen.append(("freed", gc.isenabled())))
            return doc

        return run

    monkeypatch.setattr(snapshots, "load_json", watched(load_json, "whole"))
    monkeypatch.setattr(snapshots, "loads_strict", watched(loads_strict, "part"))
    return seen


def test_import_keeps_the_collector_paused_until_the_parsed_snapshot_is_freed(
    client: TestClient, learned: tuple[int, dict], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The parsed document is freed before the collector resumes (whose first collection would
    otherwise walk all of it), on success and on a refused snapshot alike; the service's own
    export is read without parsing its edge list, another writer's JSON whole."""
    seen = _watch_parses(monkeypatch)
    map_id, _ = learned
    snap = client.get(f"/v1/maps/{map_id}/snapshot").content
    assert gc.isenabled()
    r = client.post("/v1/maps/import", content=snap, headers=JSON)
    assert r.status_code == 201, r.text
    assert seen == [("part", False), ("freed", False)]
    assert gc.isenabled()
    seen.clear()
    bad = json.loads(snap)
    bad["edges"][0]["experience"] += 1.0
    r = client.post("/v1/maps/import", content=json.dumps(bad), headers=JSON)
    assert_problem(r, 422, "invalid_snapshot")
    assert seen == [("whole", False), ("freed", False)]
    assert gc.isenabled()


def test_an_import_reads_another_writers_json_as_its_own(
    client: TestClient, learned: tuple[int, dict], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same document written with other spacing, or with the edges' keys in another
    order, makes the same map; of the own export's bytes only the part before the edge list
    is parsed, of another compact document its edge list too, of a spaced one the whole."""
    map_id, _ = learned
    snap = client.get(f"/v1/maps/{map_id}/snapshot").content
    data = json.loads(snap)
    shuffled = dict(data, edges=[dict(reversed(list(e.items()))) for e in data["edges"]])
    seen = _watch_parses(monkeypatch)
    compact = json.dumps(shuffled, separators=(",", ":")).encode()
    for body, parses in [(snap, ["part"]), (json.dumps(data).encode(), ["whole"]),
                         (compact, ["part", "part"])]:
        seen.clear()
        r = client.post("/v1/maps/import", content=body, headers=JSON)
        assert r.status_code == 201, r.text
        assert [name for name, _ in seen if name != "freed"] == parses
        assert client.get(f"/v1/maps/{r.json()['id']}/snapshot").content == snap


@pytest.mark.parametrize("edit", ["number", "edge", "tail", "member"])
def test_an_edited_own_export_is_read_whole_and_refused(
    client: TestClient, learned: tuple[int, dict], monkeypatch: pytest.MonkeyPatch, edit: str
) -> None:
    """Bytes of the service's own export changed in its edge list (a digit of a motor, an
    edge dropped) are not the list the state gives: the list is parsed on its own, refused,
    and the whole body then gives the refusal. After something after the list, or with the
    list's member renamed, the body is parsed whole (accepted, and refused)."""
    from service.storage.export import EDGES_MEMBER

    map_id, _ = learned
    snap = client.get(f"/v1/maps/{map_id}/snapshot").content
    cut = snap.rfind(EDGES_MEMBER) + len(EDGES_MEMBER)
    head, edges = snap[:cut], snap[cut:-1]
    if edit == "number":  # the first motor's last digit, one more (mod 10)
        at = edges.index(b"]")
        digit = int(edges[at - 1 : at]) if edges[at - 1 : at].isdigit() else 0
        body = head + edges[: at - 1] + str((digit + 1) % 10).encode() + edges[at:] + b"}"
        code = 422
    elif edit == "edge":  # the first edge left out
        body = head + b"[" + edges[edges.index(b"},{") + 3 - 1 :] + b"}"
        code = 422
    elif edit == "tail":  # a member after the edge list: JSON, but not the export's
        body = snap[:-1] + b',"extra":1}'
        code = 201
    else:  # the edge list under another key: no node-link edges at all
        body = snap[: cut - len(EDGES_MEMBER)] + b',"edgez":' + edges + b"}"
        code = 422
    seen = _watch_parses(monkeypatch)
    r = client.post("/v1/maps/import", content=body, headers=JSON)
    parses = {"number": ["part", "part", "whole"], "edge": ["part", "part", "whole"],
              "tail": ["part", "whole"], "member": ["whole"]}  # "member": nothing to cut at
    assert [name for name, _ in seen if name != "freed"] == parses[edit]
    if code == 201:
        assert r.status_code == 201, r.text
    else:
        assert_problem(r, code, "invalid_snapshot")


def test_empty_map_round_trip(client: TestClient) -> None:
    map_id = new_map(client, "empty")
    snap = client.get(f"/v1/maps/{map_id}/snapshot").content
    r = client.post("/v1/maps/import", content=snap, headers=JSON)
    assert r.status_code == 201
    assert client.get(f"/v1/maps/{r.json()['id']}/snapshot").content == snap


def test_graphml(client: TestClient, learned: tuple[int, dict]) -> None:
    map_id, _ = learned
    r = client.get(f"/v1/maps/{map_id}/snapshot?format=graphml")
    assert r.status_code == 200 and "graphml" in r.headers["content-type"]
    g = nx.read_graphml(io.BytesIO(r.content))
    data = client.get(f"/v1/maps/{map_id}/snapshot").json()
    assert g.number_of_nodes() == len(data["nodes"])
    assert g.number_of_edges() == len(data["edges"])
    node = data["nodes"][1]
    assert [g.nodes[str(node["id"])]["p0"], g.nodes[str(node["id"])]["p1"]] == node["prototype"]
    edge = data["edges"][0]
    attrs = g.edges[str(edge["source"]), str(edge["target"])]
    assert attrs["experience"] == edge["experience"]
    assert [attrs["m0"], attrs["m1"]] == edge["motor"]


def test_geojson(client: TestClient, learned: tuple[int, dict]) -> None:
    map_id, _ = learned
    r = client.get(f"/v1/maps/{map_id}/snapshot?format=geojson")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/geo+json")
    fc = r.json()
    data = client.get(f"/v1/maps/{map_id}/snapshot").json()
    points = [f for f in fc["features"] if f["geometry"]["type"] == "Point"]
    lines = [f for f in fc["features"] if f["geometry"]["type"] == "LineString"]
    assert fc["type"] == "FeatureCollection"
    assert [p["geometry"]["coordinates"] for p in points] == [n["prototype"] for n in data["nodes"]]
    assert len(lines) == len(data["edges"])
    first = lines[0]
    src, dst = first["properties"]["source"], first["properties"]["target"]
    assert first["geometry"]["coordinates"] == [
        data["nodes"][src]["prototype"],
        data["nodes"][dst]["prototype"],
    ]


def test_geojson_needs_two_dimensions(client: TestClient) -> None:
    map_id = new_map(client, sensor_dim=3)
    assert_problem(
        client.get(f"/v1/maps/{map_id}/snapshot?format=geojson"), 422, "not_two_dimensional"
    )
    assert_problem(client.get(f"/v1/maps/{map_id}/snapshot?format=csv"), 422, "invalid_request")


def _mutations(data: dict) -> list[tuple[str, dict]]:
    out = []

    def variant(name: str, fn) -> None:
        d = json.loads(json.dumps(data))
        fn(d)
        out.append((name, d))

    variant("format", lambda d: d["graph"].update(format="other"))
    variant("name", lambda d: d["graph"].update(name=""))
    variant("dims", lambda d: d["graph"].update(sensor_dim=0))
    variant("params", lambda d: d["graph"]["params"].update(delta=5.0))
    variant("unknown param", lambda d: d["graph"]["params"].update(colour=1))
    variant("node ids", lambda d: d["nodes"].reverse())
    variant("prototype", lambda d: d["nodes"][0].update(prototype=[1.0]))
    variant("prototype type", lambda d: d["nodes"][0].update(prototype=["a", 1.0]))
    variant("edges list", lambda d: d["edges"].pop())
    variant("learner edges", lambda d: d["graph"]["learner"]["edges"][0].reverse())
    variant("learner edge range", lambda d: d["graph"]["learner"]["edges"].append([0, 9999]))
    variant("experience", lambda d: d["graph"]["learner"]["experience"].pop())
    variant("age", lambda d: d["graph"]["learner"].update(age=[]))
    variant("winner", lambda d: d["graph"]["learner"].update(previous_winner=10**6))
    variant("steps", lambda d: d["graph"]["learner"].update(n_steps=-1))
    variant("error", lambda d: d["graph"]["learner"].update(error="x"))
    variant("version", lambda d: d["graph"]["learner"].update(version=99))
    variant("no graph", lambda d: d.pop("graph"))
    return out


def test_import_rejects_invalid_snapshots(client: TestClient, learned: tuple[int, dict]) -> None:
    map_id, _ = learned
    data = client.get(f"/v1/maps/{map_id}/snapshot").json()
    count = client.get("/v1/maps").json()["count"]
    for name, bad in _mutations(data):
        r = client.post("/v1/maps/import", content=json.dumps(bad), headers=JSON)
        assert (r.status_code, r.json()["code"]) == (422, "invalid_snapshot"), (name, r.text)
    assert_problem(
        client.post("/v1/maps/import", content=b"[1,", headers=JSON), 400, "malformed_json"
    )
    text = json.dumps(data).replace('"error":', '"error":NaN,"_":', 1)
    assert_problem(
        client.post("/v1/maps/import", content=text, headers=JSON), 400, "malformed_json"
    )
    r = client.post("/v1/maps/import", content=b"{}", headers={"content-type": "text/plain"})
    assert_problem(r, 415, "unsupported_media_type")
    assert_problem(
        client.post("/v1/maps/import", content=b"[]", headers=JSON), 422, "invalid_snapshot"
    )
    assert client.get("/v1/maps").json()["count"] == count


def _outcome(read: Any) -> Any:
    """What reading a body gives: the name and state's arrays, or the refusal's type and
    message."""
    try:
        name, state = read()
    except ServiceError as exc:
        return type(exc).__name__, str(exc)
    return name, state.to_json()


@pytest.mark.parametrize("case", [
    "own", "spaced list", "depth 1023", "depth 1024", "depth 1025", "edges twice, first bad",
    "edges twice, last bad", "space at the end", "space before the last brace",
    "member after", "empty head", "not an object", "an escaped look-alike in a string",
])
def test_the_two_part_read_is_the_whole_bodys(case: str) -> None:
    """parse_snapshot's answer (the state, or the refusal and its message) is the one of
    parsing the whole body and checking it, for bodies made to tell them apart."""
    from service.domain.ingest import load_json
    from service.domain.snapshots import parse_snapshot
    from service.storage.export import EDGES_MEMBER, from_node_link, iter_node_link

    rng = np.random.default_rng(0)
    model = TGNG(theta=0.3).partial_fit(rng.random((300, 2)) * 3, rng.normal(size=(300, 2)))
    snap = b"".join(iter_node_link("m", model.get_state()))
    cut = snap.rfind(EDGES_MEMBER)
    head, edges = snap[:cut], snap[cut + len(EDGES_MEMBER) : -1]
    spaced = json.dumps(json.loads(edges)).encode()
    body = {
        "own": snap,
        "spaced list": head + EDGES_MEMBER + spaced + b"}",
        "depth 1023": head + EDGES_MEMBER + b"[" * 1023 + b"]" * 1023 + b"}",
        "depth 1024": head + EDGES_MEMBER + b"[" * 1024 + b"]" * 1024 + b"}",
        "depth 1025": head + EDGES_MEMBER + b"[" * 1025 + b"]" * 1025 + b"}",
        "edges twice, first bad": head + b',"edges":[]' + EDGES_MEMBER + edges + b"}",
        "edges twice, last bad": head + EDGES_MEMBER + edges + b',"edges":[]}',
        "space at the end": snap + b" ",
        "space before the last brace": snap[:-1] + b" }",
        "member after": snap[:-1] + b',"x":[1]}',
        "empty head": b"{" + EDGES_MEMBER + edges + b"}",
        "not an object": b"[" + head[1:] + EDGES_MEMBER + edges + b"]",
        "an escaped look-alike in a string": snap[:-1] + b',"y":"' + EDGES_MEMBER.replace(
            b'"', b'\\"') + b'[]"}',
    }[case]
    limits = {"max_nodes": 10**6, "max_degree": 10**6}
    two_part = _outcome(lambda: parse_snapshot(body, **limits))
    whole = _outcome(lambda: from_node_link(load_json(body, "the snapshot"), **limits))
    assert two_part == whole
    if case in ("own", "spaced list", "edges twice, first bad", "space at the end",
                "space before the last brace", "member after",
                "an escaped look-alike in a string"):
        assert two_part[0] == "m"  # accepted
    else:
        assert two_part[0] in ("InvalidSnapshot", "MalformedJson"), two_part


def test_a_snapshot_from_before_a_parameter_shows_the_value_it_learns_with(
    client: TestClient,
) -> None:
    """A snapshot stored before confidence, adaptation and the rest existed names none of
    them; the map learns on with the values of its time (ABSENT_PARAMS), and says so."""
    old = {"theta": 0.4, "confidence": 0.0, "adapt": 0.0, "stall": 0.0}
    snap = library_snapshot("old", walk(60), **old)
    later = ("auto_factor", "confidence", "confidence_share", "adapt", "stall",
             "neighbour_ageing")
    for name in later:
        del snap["graph"]["params"][name]
    r = client.post("/v1/maps/import", content=json.dumps(snap), headers=JSON)
    assert r.status_code == 201, r.text
    shown = r.json()["params"]
    # the values of their time (auto_factor's, 0.8, unused at a fixed theta); the rest
    # named, or unchanged since
    assert shown == {**TGNG(**old).get_params(), "auto_factor": 0.8}
    assert client.get(f"/v1/maps/{r.json()['id']}").json()["params"] == shown
    listed = {m["id"]: m for m in client.get("/v1/maps").json()["data"]}
    assert listed[r.json()["id"]]["params"] == shown
