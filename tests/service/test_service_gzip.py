"""Bodies in and out with gzip: inflated as they arrive within a limit (bombs refused before
they inflate), corrupt streams refused, snapshots bigger than the body limit moved gzipped, and
the streamed exports byte for byte the documents they stream."""

import gzip
import io
import json
import tracemalloc
import zlib
from typing import Any

import anyio
import httpx
import networkx as nx
import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from starlette.types import Message, Receive, Scope, Send
from svc_helpers import as_observations, assert_problem, library_snapshot, ndjson, new_map, walk

from service.api.middleware import INFLATE_PIECE, BodySizeLimit
from service.api.routes.snapshots import accepts_gzip
from service.storage import export
from tgng.graph import SensorimotorGraph
from tgng.learner import TGNG
from tgng.state import TGNGState

JSON = {"content-type": "application/json"}
GZIP_JSON = {"content-type": "application/json", "content-encoding": "gzip"}


def _dumps(data: Any) -> bytes:
    return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()


def _big_state(n: int = 3000, seed: int = 0) -> TGNGState:
    """A learned 2-D map of some hundreds of nodes whose JSON snapshot passes 256 KiB."""
    rng = np.random.default_rng(seed)
    model = TGNG(theta=0.12)
    model.partial_fit(rng.random((n, 2)) * 4, rng.normal(size=(n, 2)))
    return model.get_state()


def _networkx_graphml(name: str, state: TGNGState) -> bytes:
    """The GraphML networkx writes for the traversable graph (the export's reference)."""
    sg = SensorimotorGraph.from_state(state)
    g: nx.DiGraph[int] = nx.DiGraph(name=name)
    for i, w in enumerate(sg.nodes):
        attrs = {f"p{k}": float(v) for k, v in enumerate(w)}
        if len(w) >= 2:
            attrs |= {"x": float(w[0]), "y": float(w[1])}
        g.add_node(i, **attrs)
    for s, t, mv, ex in zip(sg.sources, sg.indices, sg.motor, sg.experience, strict=True):
        g.add_edge(
            int(s), int(t), experience=float(ex), **{f"m{k}": float(v) for k, v in enumerate(mv)}
        )
    buf = io.BytesIO()
    nx.write_graphml(g, buf)
    return buf.getvalue()


# --- request bodies ---------------------------------------------------------------------


def test_a_gzip_ingest_learns_what_the_plain_one_does(client: TestClient) -> None:
    stream = walk(120, seed=3)
    plain, packed = new_map(client, "g"), new_map(client, "g")
    obs = as_observations(stream)
    r = client.post(f"/v1/maps/{plain}/observations", json={"observations": obs[:60]})
    assert r.status_code == 200, r.text
    r = client.post(
        f"/v1/maps/{packed}/observations",
        content=gzip.compress(_dumps({"observations": obs[:60]})),
        headers=GZIP_JSON,
    )
    assert r.status_code == 200 and r.json()["steps"] == 60, r.text
    for map_id in (plain, packed):  # the rest as NDJSON, gzipped in two gzip members
        body = ndjson(obs[60:])
        half = len(body) // 2
        r = client.post(
            f"/v1/maps/{map_id}/observations?expected_steps=60",
            content=gzip.compress(body[:half]) + gzip.compress(body[half:]),
            headers={"content-type": "application/x-ndjson", "content-encoding": "gzip"},
        )
        assert r.status_code == 200 and r.json()["steps"] == 120, r.text
    want = library_snapshot("g", stream, 60)
    assert client.get(f"/v1/maps/{plain}/snapshot").json() == want
    assert client.get(f"/v1/maps/{packed}/snapshot").json() == want


def test_a_snapshot_bigger_than_the_body_limit_imports_gzipped(
    client: TestClient, settings: Any
) -> None:
    state = _big_state()
    body = _dumps(export.to_node_link("big", state))
    packed = gzip.compress(body)
    assert len(packed) < settings.max_body_bytes < len(body)  # the case this is about
    assert_problem(client.post("/v1/maps/import", content=body, headers=JSON), 413,
                   "body_too_large")
    r = client.post("/v1/maps/import", content=packed, headers=GZIP_JSON)
    assert r.status_code == 201, r.text
    copy = r.json()["id"]
    assert r.json()["nodes"] == state.n_nodes
    again = client.get(f"/v1/maps/{copy}/snapshot", headers={"accept-encoding": "identity"})
    assert again.content == body  # byte for byte the snapshot it was made from


def test_a_gzip_bomb_is_refused_with_413_before_it_inflates(make_client: Any) -> None:
    mib = 1024 * 1024
    client = make_client(max_body_bytes=mib, max_inflated_body_bytes=2 * mib)
    map_id = new_map(client, "bomb")
    maps = client.get("/v1/maps").json()["count"]
    bomb = gzip.compress(b" " * (16 * mib), 9)  # 16 MiB of blanks (valid JSON space)
    assert len(bomb) < 32 * 1024
    # Only a snapshot import may inflate past max_body_bytes, to max_inflated_body_bytes.
    limits = {f"/v1/maps/{map_id}/observations": mib, "/v1/maps/import": 2 * mib,
              "/v1/maps": mib}
    for path, limit in limits.items():
        body = assert_problem(client.post(path, content=bomb, headers=GZIP_JSON), 413,
                              "body_too_large")
        assert body["limit"] == limit, path
    info = client.get(f"/v1/maps/{map_id}").json()
    assert info["version"] == 1 and info["steps"] == 0
    assert client.get("/v1/maps").json()["count"] == maps  # no import or create made a map


def test_a_gzip_plan_or_table_inflates_at_most_max_body_bytes(make_client: Any) -> None:
    """The inflated limit of a snapshot import is no other route's: a small gzip body to /plan
    or /table is refused once it inflates past max_body_bytes, as it would be sent as is."""
    client = make_client(max_body_bytes=64 * 1024, max_inflated_body_bytes=64 * 1024 * 1024)
    map_id = new_map(client, "small")
    padded = b'{"start": {"node": 0}, "goal": {"node": 0}' + b" " * (1024 * 1024) + b"}"
    bomb = gzip.compress(padded, 9)
    assert len(bomb) < 64 * 1024 < len(padded)  # small as sent, past the limit once inflated
    for route in ("plan", "table"):
        path = f"/v1/maps/{map_id}/{route}"
        body = assert_problem(client.post(path, content=bomb, headers=GZIP_JSON), 413,
                              "body_too_large")
        assert body["limit"] == 64 * 1024
    small = gzip.compress(b'{"start": {"node": 0}, "goal": {"node": 0}}')
    r = client.post(f"/v1/maps/{map_id}/plan", content=small, headers=GZIP_JSON)
    assert r.status_code != 413, r.text  # a small gzip body is still inflated and answered


def _drive(app_body_limit: int, chunks: list[bytes]) -> tuple[int, int, int]:
    """Post ``chunks`` (one gzip body) through the middleware to an app that reads the whole
    body; (status, bytes the app was handed, peak bytes allocated meanwhile)."""
    handed = 0

    async def app(scope: Scope, receive: Receive, send: Send) -> None:
        nonlocal handed
        from starlette.requests import Request

        request = Request(scope, receive)
        async for piece in request.stream():
            handed += len(piece)
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    middleware = BodySizeLimit(
        app, max_bytes=1 << 30, max_inflated_bytes=app_body_limit, inflated_paths=frozenset({"/x"})
    )
    sent: list[Message] = []
    messages = [
        {"type": "http.request", "body": c, "more_body": i < len(chunks) - 1}
        for i, c in enumerate(chunks)
    ]

    async def receive() -> Message:
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    async def send(message: Message) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "method": "POST",
        "path": "/x",
        "headers": [(b"content-encoding", b"gzip")],
    }

    async def run() -> None:
        from starlette.exceptions import HTTPException

        try:
            await middleware(scope, receive, send)
        except HTTPException as exc:  # what the app's handlers would answer
            sent.append({"type": "http.response.start", "status": exc.status_code})

    tracemalloc.start()
    try:
        anyio.run(run)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return sent[0]["status"], handed, peak


def test_the_inflater_never_holds_more_than_the_limit_and_a_piece() -> None:
    deflate = zlib.compressobj(9, zlib.DEFLATED, 31)
    bomb = deflate.compress(b"\0" * (32 * 1024 * 1024)) + deflate.flush()  # 32 MiB -> 32 KB
    chunks = [bomb[i : i + 4096] for i in range(0, len(bomb), 4096)]
    status, handed, peak = _drive(1024 * 1024, chunks)
    assert status == 413
    assert handed <= 1024 * 1024 + INFLATE_PIECE
    assert peak < 4 * 1024 * 1024, peak  # not the 32 MiB the body inflates to
    # Under the limit, everything arrives, in pieces of at most INFLATE_PIECE.
    small = gzip.compress(b"\0" * (3 * INFLATE_PIECE + 5))
    assert _drive(1 << 30, [small[:10], small[10:]])[:2] == (200, 3 * INFLATE_PIECE + 5)


@pytest.mark.parametrize(
    "body",
    [
        pytest.param(gzip.compress(b'{"name": "x", "sensor_dim": 2}')[:-6], id="truncated"),
        pytest.param(b"\x1f\x8b\x08\x00" + b"\x00" * 6 + b"not deflate data", id="corrupt"),
        pytest.param(b'{"name": "x", "sensor_dim": 2}', id="not-gzip"),
        pytest.param(gzip.compress(b'{"name": "x", "sensor_dim": 2}') + b"junk", id="trailing"),
    ],
)
def test_a_corrupt_gzip_body_is_400(client: TestClient, body: bytes) -> None:
    before = client.get("/v1/maps").json()["count"]
    assert_problem(client.post("/v1/maps", content=body, headers=GZIP_JSON), 400,
                   "invalid_content_encoding")
    map_id = new_map(client, "c")
    ingest = client.post(f"/v1/maps/{map_id}/observations", content=body, headers=GZIP_JSON)
    assert_problem(ingest, 400, "invalid_content_encoding")
    imported = client.post("/v1/maps/import", content=body, headers=GZIP_JSON)
    assert_problem(imported, 400, "invalid_content_encoding")
    assert client.get(f"/v1/maps/{map_id}").json()["steps"] == 0
    assert client.get("/v1/maps").json()["count"] == before + 1  # only the map made above


@pytest.mark.parametrize("coding", ["br", "deflate", "gzip, gzip", "compress"])
def test_another_content_coding_is_415_naming_gzip(client: TestClient, coding: str) -> None:
    r = client.post(
        "/v1/maps",
        content=b'{"name": "x", "sensor_dim": 2}',
        headers={"content-type": "application/json", "content-encoding": coding},
    )
    assert_problem(r, 415, "unsupported_content_encoding")
    assert r.headers["accept-encoding"] == "gzip"


def test_identity_coding_is_no_coding(client: TestClient) -> None:
    r = client.post(
        "/v1/maps",
        content=b'{"name": "x", "sensor_dim": 2}',
        headers={"content-type": "application/json", "content-encoding": "identity"},
    )
    assert r.status_code == 201, r.text


# --- the export -------------------------------------------------------------------------


@pytest.mark.parametrize("rows", [1, 7, export.BATCH_ROWS])
def test_the_streamed_exports_are_the_documents_byte_for_byte(
    rows: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(export, "BATCH_ROWS", rows)
    rng = np.random.default_rng(rows)
    for d, m, n in [(2, 2, 400), (1, 1, 60), (3, 2, 300), (2, 3, 1)]:
        model = TGNG(theta=0.3).partial_fit(rng.random((n, d)) * 4, rng.normal(size=(n, m)))
        state = model.get_state()
        for name in ["m", 'x<&>"\'é\U0001f600 z']:
            streamed = list(export.iter_node_link(name, state))
            assert b"".join(streamed) == orjson.dumps(export.to_node_link(name, state))
            pieces = list(export.iter_graphml(name, state))
            assert b"".join(pieces) == _networkx_graphml(name, state)
            if state.n_nodes > rows:  # several pieces, none of them the whole
                assert len(streamed) > 3 and len(pieces) > 3


def test_the_snapshot_is_streamed_and_equals_the_document(
    http: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    state = _big_state()
    body = _dumps(export.to_node_link("s", state))
    created = http.post(
        "/v1/maps/import", content=gzip.compress(body), headers=GZIP_JSON
    )
    assert created.status_code == 201, created.text
    map_id = created.json()["id"]
    plain = {"accept-encoding": "identity"}
    with http.stream("GET", f"/v1/maps/{map_id}/snapshot", headers=plain) as r:
        assert r.status_code == 200
        assert r.headers["transfer-encoding"] == "chunked" and "content-length" not in r.headers
        assert "content-encoding" not in r.headers and r.headers["x-map-version"] == "1"
        assert b"".join(r.iter_raw()) == body
    with http.stream(
        "GET", f"/v1/maps/{map_id}/snapshot?format=graphml", headers=plain
    ) as r:
        assert r.status_code == 200 and r.headers["content-type"] == "application/graphml+xml"
        assert b"".join(r.iter_raw()) == _networkx_graphml("s", state)


@pytest.mark.parametrize("fmt", ["json", "graphml", "geojson"])
def test_the_export_is_gzipped_when_the_client_accepts_it(client: TestClient, fmt: str) -> None:
    map_id = new_map(client, "z")
    obs = {"observations": as_observations(walk(200, seed=1))}
    assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    url = f"/v1/maps/{map_id}/snapshot?format={fmt}"
    plain = client.get(url, headers={"accept-encoding": "identity"})
    assert plain.status_code == 200 and "content-encoding" not in plain.headers
    assert plain.headers["vary"] == "Accept-Encoding"
    with client.stream("GET", url, headers={"accept-encoding": "br;q=1, gzip;q=0.5"}) as r:
        assert r.headers["content-encoding"] == "gzip"
        raw = b"".join(r.iter_raw())
    assert len(raw) < len(plain.content) and gzip.decompress(raw) == plain.content
    refused = client.get(url, headers={"accept-encoding": "gzip;q=0"})
    assert "content-encoding" not in refused.headers and refused.content == plain.content


def test_the_snapshot_of_an_empty_map_streams(client: TestClient) -> None:
    map_id = new_map(client, "empty")
    r = client.get(f"/v1/maps/{map_id}/snapshot", headers={"accept-encoding": "gzip"})
    assert r.status_code == 200 and r.json()["nodes"] == [] and r.json()["edges"] == []
    graphml = client.get(f"/v1/maps/{map_id}/snapshot?format=graphml")
    graph = nx.read_graphml(io.BytesIO(graphml.content))
    assert graph.number_of_nodes() == 0 and graph.graph["name"] == "empty"
    copy = client.post("/v1/maps/import", content=gzip.compress(r.content), headers=GZIP_JSON)
    assert copy.status_code == 201 and copy.json()["nodes"] == 0, copy.text


@pytest.mark.parametrize(
    ("header", "want"),
    [
        (None, False),
        ("", False),
        ("gzip", True),
        ("GZIP", True),
        ("deflate, gzip;q=0.3", True),
        ("gzip;q=0", False),
        ("gzip; q=0.000", False),
        ("*", True),
        ("*;q=0", False),
        ("identity", False),
        ("x-gzip", True),
        ("gzip;q=bad", False),
    ],
)
def test_accept_encoding_is_read_with_its_weights(header: str | None, want: bool) -> None:
    assert accepts_gzip(header) is want
