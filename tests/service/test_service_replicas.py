"""Many machines: two independent `tgng serve` processes on separate ports over one PostgreSQL
database behave as one service (PostgreSQL only; SQLite is one machine's file).

Each replica is a real OS process, started as a user would (`tgng serve --database-url ...`),
with its own engines, view cache, learner cache and key cache; they share nothing but the
database. What is checked: after an ingest on either answers version v, both answer with a
version >= v (no stale per-process cache); concurrent ingests through both add up exactly, to
the map a library learner makes of the batches in the order the database committed them; a key
created while both run works on both at once, and its revocation reaches both within
``TGNG_AUTH_CACHE_TTL_S``; each replica's connections stay within its pool settings; and a
replica restarted while the other serves (a rolling restart) answers with the newest version.
"""

import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from conftest import POSTGRES_URL, _ensure_postgres_database
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from svc_helpers import as_observations, concatenated, episode_batches, library_snapshot, walk

TGNG = str(Path(sys.executable).with_name("tgng"))
AUTH_TTL_S = 1.0
POOL_SIZE, POOL_OVERFLOW = 3, 3
# Each replica has two engines (sessions, and one-statement reads), each of at most
# POOL_SIZE + POOL_OVERFLOW connections.
MAX_CONNECTIONS_PER_REPLICA = 2 * (POOL_SIZE + POOL_OVERFLOW)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _url(schema: str, name: str) -> str:
    """The test server's URL on one schema, its connections tagged with ``name``."""
    url = make_url(POSTGRES_URL).update_query_dict(
        {"options": f"-csearch_path={schema}", "application_name": name}
    )
    return url.render_as_string(hide_password=False)


def _cli(*args: str, url: str) -> str:
    """Run `tgng ARGS --database-url URL`; its stdout."""
    done = subprocess.run(
        [TGNG, *args, "--database-url", url], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


class Replica:
    """One `tgng serve` process on a port of its own."""

    def __init__(self, name: str, database_url: str) -> None:
        self.name = name
        self.database_url = database_url
        self.port = _free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = os.environ | {
            "TGNG_AUTH_CACHE_TTL_S": str(AUTH_TTL_S),
            "TGNG_POOL_SIZE": str(POOL_SIZE),
            "TGNG_POOL_MAX_OVERFLOW": str(POOL_OVERFLOW),
        }
        self.process = subprocess.Popen(
            [TGNG, "serve", "--database-url", self.database_url, "--port", str(self.port),
             "--log-level", "warning"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                err = self.process.stderr.read().decode() if self.process.stderr else ""
                raise RuntimeError(f"replica {self.name} exited: {err}")
            try:
                if httpx.get(f"{self.base_url}/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"replica {self.name} did not answer within 180 s")

    def stop(self) -> None:
        if self.process is None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=30)
        if self.process.stderr:
            self.process.stderr.close()
        self.process = None


@pytest.fixture(scope="module")
def replicas(backend: str) -> Iterator[dict[str, Any]]:
    """Two replicas over a fresh schema, and an admin token made before they started."""
    if backend != "postgresql":
        pytest.skip("replicas share a PostgreSQL database; SQLite is single-machine")
    _ensure_postgres_database()
    schema = f"tgng_replicas_{uuid.uuid4().hex[:12]}"
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    nodes = [Replica(name, _url(schema, f"tgng_{schema}_{name}")) for name in ("a", "b")]
    try:
        token = _cli("keys", "create", "--scope", "admin", "--name", "test",
                     url=_url(schema, "tgng_cli"))
        with ThreadPoolExecutor(2) as pool:  # both start (and migrate) at once
            list(pool.map(lambda r: r.start(), nodes))
        yield {"a": nodes[0], "b": nodes[1], "token": token, "schema": schema, "admin": admin}
    finally:
        for node in nodes:
            node.stop()
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def _client(replica: Replica, token: str) -> httpx.Client:
    return httpx.Client(
        base_url=replica.base_url, headers={"Authorization": f"Bearer {token}"}, timeout=120
    )


def _new_map(c: httpx.Client, name: str) -> int:
    r = c.post("/v1/maps", json={"name": name, "sensor_dim": 2})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _batches(n_batches: int, size: int) -> list[list[dict]]:
    """This module's independent episodes, from walk seed 500 on."""
    return episode_batches(n_batches, size, first_seed=500)


def _versions(c: httpx.Client, map_id: int) -> dict[str, int]:
    """The version each read of the map answers with, on one replica."""
    plan = {"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [4.0, 4.0]}}
    answers = {
        "map": c.get(f"/v1/maps/{map_id}"),
        "locate": c.post(f"/v1/maps/{map_id}/locate", json={"sensor": [1.0, 1.0]}),
        "plan": c.post(f"/v1/maps/{map_id}/plan", json=plan),
        "act": c.post(f"/v1/maps/{map_id}/act", json={"sensor": [0.0, 0.0], "goal": {"node": 0}}),
    }
    for what, r in answers.items():
        assert r.status_code == 200, (what, r.text)
    out = {what: int(r.json()["version"]) for what, r in answers.items()}
    snap = c.get(f"/v1/maps/{map_id}/snapshot")
    assert snap.status_code == 200
    out["snapshot"] = int(snap.headers["x-map-version"])
    return out


def test_after_an_ingest_on_either_both_answer_with_its_version(replicas: dict) -> None:
    a, b = _client(replicas["a"], replicas["token"]), _client(replicas["b"], replicas["token"])
    with a, b:
        map_id = _new_map(a, "versions")
        batches = _batches(6, 30)
        first = a.post(f"/v1/maps/{map_id}/observations", json={"observations": batches[0]})
        assert first.status_code == 200, first.text
        for i, batch in enumerate(batches[1:]):
            # Both replicas hold a view of the current version in their caches first...
            for c in (a, b):
                assert set(_versions(c, map_id).values()) == {i + 2}
            writer = (a, b)[i % 2]
            r = writer.post(f"/v1/maps/{map_id}/observations", json={"observations": batch})
            assert r.status_code == 200, r.text
            v = r.json()["version"]
            assert v == i + 3
            # ... and the one that did not write answers with the new one all the same.
            for c in (a, b):
                assert set(_versions(c, map_id).values()) == {v}
        assert a.get(f"/v1/maps/{map_id}/snapshot").content == b.get(
            f"/v1/maps/{map_id}/snapshot"
        ).content
        assert a.get(f"/v1/maps/{map_id}/snapshot").json() == library_snapshot(
            "versions", concatenated(batches), *[30 * k for k in range(1, 6)]
        )


def test_concurrent_ingests_through_both_add_up_exactly(replicas: dict) -> None:
    token, nodes = replicas["token"], (replicas["a"], replicas["b"])
    with _client(nodes[0], token) as c:
        map_id = _new_map(c, "concurrent")
    batches = _batches(16, 40)
    results: list[dict] = []
    lock = threading.Lock()
    done = threading.Event()
    seen: list[int] = []
    peak: dict[str, int] = {}

    def send(i: int) -> None:
        with _client(nodes[i % 2], token) as c:
            r = c.post(f"/v1/maps/{map_id}/observations", json={"observations": batches[i]})
            assert r.status_code == 200, r.text
            with lock:
                results.append({"version": r.json()["version"], "batch": batches[i]})

    def read() -> None:
        # One reader alternating between the replicas: it never sees a version go back.
        clients = [_client(n, token) for n in nodes]
        last, k = 0, 0
        try:
            while not done.is_set():
                r = clients[k % 2].post(f"/v1/maps/{map_id}/locate", json={"sensor": [1.0, 1.0]})
                k += 1
                if r.status_code == 409:  # no node yet
                    continue
                assert r.status_code == 200, r.text
                assert r.json()["version"] >= last
                last = r.json()["version"]
                seen.append(last)
        finally:
            for cl in clients:
                cl.close()

    def sample() -> None:
        query = text(
            "SELECT application_name, count(*) FROM pg_stat_activity "
            "WHERE application_name LIKE :p GROUP BY application_name"
        )
        with replicas["admin"].connect() as conn:
            while not done.is_set():
                for name, n in conn.execute(query, {"p": f"tgng_{replicas['schema']}_%"}):
                    peak[name] = max(peak.get(name, 0), int(n))
                time.sleep(0.05)

    watchers = [threading.Thread(target=read) for _ in range(2)]
    watchers.append(threading.Thread(target=sample))
    for t in watchers:
        t.start()
    try:
        with ThreadPoolExecutor(max_workers=8) as pool:
            list(pool.map(send, range(len(batches))))
    finally:
        done.set()
        for t in watchers:
            t.join()
    assert sorted(r["version"] for r in results) == list(range(2, 18))
    ordered = [r["batch"] for r in sorted(results, key=lambda r: r["version"])]
    want = library_snapshot("concurrent", concatenated(ordered), *[40 * k for k in range(1, 16)])
    for node in nodes:
        with _client(node, token) as c:
            info = c.get(f"/v1/maps/{map_id}").json()
            assert info["steps"] == 16 * 40 and info["version"] == 17
            assert c.get(f"/v1/maps/{map_id}/snapshot").json() == want
    assert seen
    assert set(peak) == {f"tgng_{replicas['schema']}_{n}" for n in ("a", "b")}, peak
    assert max(peak.values()) <= MAX_CONNECTIONS_PER_REPLICA, peak
    print(f"peak connections per replica (pool {POOL_SIZE} + {POOL_OVERFLOW}): {peak}")


def test_a_key_made_while_both_run_works_on_both_and_its_revocation_reaches_both(
    replicas: dict,
) -> None:
    url = _url(replicas["schema"], "tgng_cli")
    token = _cli("keys", "create", "--scope", "read", "--name", "reader", url=url)
    nodes = (replicas["a"], replicas["b"])
    for node in nodes:  # at once, on both: a token not seen before is looked up
        with _client(node, token) as c:
            assert c.get("/v1/maps").status_code == 200
            r = c.post("/v1/maps", json={"name": "nope", "sensor_dim": 2})
            assert r.status_code == 403 and r.json()["code"] == "forbidden"
    prefix = token.split("_")[1]
    _cli("keys", "revoke", prefix, url=url)
    revoked_at = time.monotonic()
    took: dict[str, float] = {}
    clients = {node.name: _client(node, token) for node in nodes}
    try:
        while len(took) < 2 and time.monotonic() - revoked_at < AUTH_TTL_S + 5:
            for name, c in clients.items():
                if name not in took:
                    r = c.get("/v1/maps")
                    if r.status_code == 401:
                        assert r.json()["code"] == "unauthorized"
                        took[name] = time.monotonic() - revoked_at
                    else:
                        assert r.status_code == 200, r.text
            time.sleep(0.02)
    finally:
        for c in clients.values():
            c.close()
    # Refused by both within the TTL of their cached verdicts (and polling's slack).
    assert set(took) == {"a", "b"}, took
    assert max(took.values()) <= AUTH_TTL_S + 1.0, took
    print(f"revocation refused after (s, TTL {AUTH_TTL_S:g}): {took}")


def test_a_replica_restarted_while_the_other_serves_answers_with_the_newest_version(
    replicas: dict,
) -> None:
    token, a, b = replicas["token"], replicas["a"], replicas["b"]
    with _client(a, token) as ca:
        map_id = _new_map(ca, "rolling")
        r = ca.post(f"/v1/maps/{map_id}/observations", json={"observations": _batches(1, 30)[0]})
        assert r.status_code == 200
        assert set(_versions(ca, map_id).values()) == {2}
    a.stop()  # a rolling restart: one replica down, the other serves reads and writes
    with _client(b, token) as cb:
        assert cb.get("/health").status_code == 200
        batch = as_observations(walk(30, seed=77))
        r = cb.post(f"/v1/maps/{map_id}/observations", json={"observations": batch})
        assert r.status_code == 200 and r.json()["version"] == 3, r.text
    a.start()
    with _client(a, token) as ca:
        assert set(_versions(ca, map_id).values()) == {3}


def test_a_worker_out_of_pooled_connections_answers_503_not_500(make_client: Any) -> None:
    # Pools sized small per replica (docs/deployment.md) queue requests for a connection for
    # TGNG_POOL_TIMEOUT_S, then refuse them as busy: a retry, never a 500.
    client = make_client(pool_size=1, pool_max_overflow=0, pool_timeout_s=0.2)
    with client.app.state.engine.connect():  # hold the sessions' one connection
        r = client.get("/v1/maps")
        assert r.status_code == 503 and r.json()["code"] == "database_busy", r.text
        assert r.headers["retry-after"] == "1"
        assert client.get("/health").status_code == 200  # reads of its own pool still answer
    assert client.get("/v1/maps").status_code == 200
