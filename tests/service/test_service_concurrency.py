"""Many clients: serialised ingests per map, consistent readers, several workers on one database."""

import os
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy import create_engine, text
from svc_helpers import (
    as_observations,
    concatenated,
    episode_batches,
    library_snapshot,
    new_map,
    walk,
)
from test_service_crash import Server

LONG = os.environ.get("TGNG_LONG_TESTS", "") not in ("", "0")


def _batches(n_batches: int, size: int) -> list[list[dict]]:
    """This module's independent episodes, from walk seed 100 on."""
    return episode_batches(n_batches, size, first_seed=100)


def test_concurrent_ingests_into_one_map_sum_exactly(http: httpx.Client, live_url: str) -> None:
    map_id = new_map(http, "c")
    batches = _batches(16, 40)
    results: list[dict] = []
    lock = threading.Lock()

    def send(batch: list[dict]) -> None:
        with httpx.Client(base_url=live_url, timeout=120) as c:
            r = c.post(f"/v1/maps/{map_id}/observations", json={"observations": batch})
            assert r.status_code == 200, r.text
            with lock:
                results.append({"version": r.json()["version"], "batch": batch})

    with ThreadPoolExecutor(max_workers=6) as pool:
        list(pool.map(send, batches))
    assert sorted(r["version"] for r in results) == list(range(2, 18))
    final = http.get(f"/v1/maps/{map_id}").json()
    assert final["steps"] == 16 * 40 and final["version"] == 17
    # The map is exactly the batches learned one after the other, in commit order.
    ordered = [r["batch"] for r in sorted(results, key=lambda r: r["version"])]
    stream = concatenated(ordered)
    cuts = [40 * i for i in range(1, 16)]
    assert http.get(f"/v1/maps/{map_id}/snapshot").json() == library_snapshot("c", stream, *cuts)


def test_readers_see_whole_versions_only(http: httpx.Client, live_url: str) -> None:
    map_id = new_map(http, "r")
    batches = _batches(12, 40)
    first = http.post(f"/v1/maps/{map_id}/observations", json={"observations": batches[0]})
    nodes_at = {first.json()["version"]: first.json()["nodes"]}
    done = threading.Event()
    seen: list[tuple[int, int]] = []

    def read() -> None:
        with httpx.Client(base_url=live_url, timeout=120) as c:
            last = 0
            while not done.is_set():
                r = c.post(f"/v1/maps/{map_id}/locate", json={"sensor": [1.0, 1.0], "k": 1000})
                assert r.status_code == 200, r.text
                body = r.json()
                assert body["version"] >= last  # versions never go backwards for a reader
                last = body["version"]
                seen.append((body["version"], len(body["matches"])))

    readers = [threading.Thread(target=read) for _ in range(3)]
    for t in readers:
        t.start()
    try:
        for batch in batches[1:]:
            r = http.post(f"/v1/maps/{map_id}/observations", json={"observations": batch})
            assert r.status_code == 200
            nodes_at[r.json()["version"]] = r.json()["nodes"]
            after = http.post(f"/v1/maps/{map_id}/locate", json={"sensor": [0.0, 0.0]})
            assert after.json()["version"] >= r.json()["version"]
    finally:
        done.set()
        for t in readers:
            t.join()
    assert seen
    # Every answer shows all the nodes of its version and none of a later one.
    assert all(nodes_at[v] == n for v, n in seen)


def test_workers_share_the_newest_version(make_client) -> None:
    a, b = make_client(), make_client()  # two workers: separate caches, one database
    batches = _batches(4, 50)
    map_id = new_map(a, "w")
    for i, (writer, reader) in enumerate([(a, b), (b, a), (a, b), (a, a)]):
        r = writer.post(f"/v1/maps/{map_id}/observations", json={"observations": batches[i]})
        assert r.status_code == 200, r.text
        v = r.json()["version"]
        for worker in (a, b):
            got = worker.post(f"/v1/maps/{map_id}/locate", json={"sensor": [0.0, 0.0]})
            assert got.status_code == 200 and got.json()["version"] == v, got.text
            plan = worker.post(
                f"/v1/maps/{map_id}/plan",
                json={"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [4.0, 4.0]}},
            )
            assert plan.status_code == 200 and plan.json()["version"] == v, plan.text
        assert reader.get(f"/v1/maps/{map_id}").json()["version"] == v
    stream = concatenated(batches)
    want = library_snapshot("w", stream, 50, 100, 150)
    assert a.get(f"/v1/maps/{map_id}/snapshot").json() == want
    assert b.get(f"/v1/maps/{map_id}/snapshot").json() == want


def test_other_maps_do_not_wait_for_a_locked_map(
    backend: str, database_url: str, http: httpx.Client, live_url: str
) -> None:
    if backend != "postgresql":
        pytest.skip("SQLite has one writer per database: ingests into different maps serialise")
    locked, free = new_map(http, "locked"), new_map(http, "free")
    obs = as_observations(walk(20))
    engine = create_engine(database_url)
    result: dict = {}

    def blocked_ingest() -> None:
        with httpx.Client(base_url=live_url, timeout=120) as c:
            result["r"] = c.post(f"/v1/maps/{locked}/observations", json={"observations": obs})

    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT id FROM maps WHERE id = :i FOR UPDATE"), {"i": locked})
            waiter = threading.Thread(target=blocked_ingest)
            waiter.start()
            r = http.post(f"/v1/maps/{free}/observations", json={"observations": obs}, timeout=20)
            assert r.status_code == 200  # the other map's ingest went through meanwhile
            assert http.get(f"/v1/maps/{locked}").json()["steps"] == 0  # readers not blocked
            waiter.join(timeout=1.0)
            assert waiter.is_alive()  # the locked map's writer is waiting for the lock
            conn.rollback()
        waiter.join(timeout=60)
        assert result["r"].status_code == 200 and result["r"].json()["steps"] == 20
    finally:
        engine.dispose()


def test_ingest_takes_the_write_lock_first(client, backend: str) -> None:
    from sqlalchemy import event

    statements: list[str] = []
    engine = client.app.state.engine

    def record(conn, cursor, statement, *args) -> None:
        statements.append(" ".join(statement.split()))

    map_id = new_map(client)
    event.listen(engine, "before_cursor_execute", record)
    try:
        obs = {"observations": as_observations(walk(10))}
        assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    finally:
        event.remove(engine, "before_cursor_execute", record)
    writes = [i for i, s in enumerate(statements) if s.startswith(("INSERT", "UPDATE"))]
    if backend == "sqlite":
        begin = statements.index("BEGIN IMMEDIATE")  # the write lock, before any read
        assert begin < writes[0] and "SELECT" in statements[begin + 1]
    else:
        locks = [i for i, s in enumerate(statements) if s.endswith("FOR UPDATE")]
        assert locks and locks[0] < writes[0] and "FROM maps" in statements[locks[0]]


def test_readers_do_not_wait_for_a_writer(client, database_url: str, backend: str) -> None:
    map_id = new_map(client, "held")
    obs = {"observations": as_observations(walk(40))}
    assert client.post(f"/v1/maps/{map_id}/observations", json=obs).status_code == 200
    engine = create_engine(database_url)
    try:
        with engine.connect() as conn:
            if backend == "sqlite":
                conn.exec_driver_sql("BEGIN IMMEDIATE")  # the database's one write lock
            conn.execute(
                text("SELECT id FROM maps WHERE id = :i FOR UPDATE")
                if backend == "postgresql"
                else text("SELECT 1"),
                {"i": map_id},
            )
            conn.execute(text("UPDATE maps SET name = 'held!' WHERE id = :i"), {"i": map_id})
            t0 = time.perf_counter()
            for path, body in [
                (f"/v1/maps/{map_id}/locate", {"sensor": [0.0, 0.0]}),
                (f"/v1/maps/{map_id}/plan", {"start": {"node": 0}, "goal": {"node": 1}}),
                (f"/v1/maps/{map_id}/act", {"sensor": [0.0, 0.0], "goal": {"node": 1}}),
            ]:
                r = client.post(path, json=body)
                assert r.status_code == 200 and r.json()["version"] == 2, r.text
            assert client.get(f"/v1/maps/{map_id}").json()["name"] == "held"  # not uncommitted
            assert client.get(f"/v1/maps/{map_id}/snapshot").status_code == 200
            assert client.get("/health").status_code == 200
            assert time.perf_counter() - t0 < 5.0
            conn.rollback()
    finally:
        engine.dispose()


# The load of issue 9: 2 writers and 32 readers against `tgng serve --workers 2`, for
# SHORT_SECONDS by default and LONG_SECONDS with TGNG_LONG_TESTS=1 (docs/reliability.md).
SHORT_SECONDS, LONG_SECONDS = 3.0, 60.0
WRITERS, READERS, WORKERS = 2, 32, 2


@pytest.mark.long
def test_writers_and_readers_against_two_workers(
    backend: str, empty_database_url: str, tmp_path: Path
) -> None:
    if backend == "sqlite" and not LONG:
        pytest.skip("the default run loads PostgreSQL only (TGNG_LONG_TESTS=1: SQLite too)")
    seconds = LONG_SECONDS if LONG else SHORT_SECONDS
    server = Server(empty_database_url, tmp_path, workers=WORKERS)
    server.start()
    try:
        with httpx.Client(base_url=server.url, timeout=60) as c:
            map_id = new_map(c, "load")
            # A first ingest that walks every way across the map, so plans have a path.
            seed = as_observations(walk(2_000, seed=1))
            r = c.post(f"/v1/maps/{map_id}/observations", json={"observations": seed})
            assert r.status_code == 200, r.text
        nodes_at = {r.json()["version"]: r.json()["nodes"]}
        batches: dict[int, list[dict]] = {}  # version -> the batch that made it
        errors: list[str] = []
        answers: Counter[str] = Counter()
        seen: list[tuple[int, int]] = []  # (version, node count) of every locate
        lock = threading.Lock()
        next_seed = iter(range(1_000, 10**9))
        go = threading.Event()  # set, with the deadline, once every thread is started
        deadline = [0.0]

        def until_deadline() -> Iterator[int]:
            """0, 1, 2, ... while the deadline is not passed (and 0 in any case)."""
            go.wait()
            i = 0
            while i == 0 or time.monotonic() < deadline[0]:
                yield i
                i += 1

        def writer() -> None:
            with httpx.Client(base_url=server.url, timeout=60) as c:
                for _ in until_deadline():
                    with lock:
                        batch = as_observations(walk(100, seed=next(next_seed)))
                    try:
                        r = c.post(f"/v1/maps/{map_id}/observations",
                                   json={"observations": batch})
                    except httpx.HTTPError as exc:
                        errors.append(f"ingest: {exc!r}")
                        continue
                    if r.status_code != 200:
                        errors.append(f"ingest: {r.status_code} {r.text[:200]}")
                        continue
                    body = r.json()
                    with lock:
                        batches[body["version"]] = batch
                        nodes_at[body["version"]] = body["nodes"]
                        answers["ingest"] += 1

        def reader(k: int) -> None:
            last = 0
            requests = [
                ("GET", f"/v1/maps/{map_id}", None),
                ("POST", f"/v1/maps/{map_id}/locate", {"sensor": [1.0, 1.0], "k": 1000}),
                ("POST", f"/v1/maps/{map_id}/plan",
                 {"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [4.0, 4.0]}}),
                ("POST", f"/v1/maps/{map_id}/act",
                 {"sensor": [k % 9 / 2, k // 9 % 9 / 2], "goal": {"sensor": [2.0, 2.0]}}),
            ]
            with httpx.Client(base_url=server.url, timeout=60) as c:
                for i in until_deadline():
                    method, path, body = requests[(k + i) % len(requests)]
                    try:
                        r = c.request(method, path, json=body)
                    except httpx.HTTPError as exc:
                        errors.append(f"{path}: {exc!r}")
                        continue
                    if r.status_code != 200:
                        errors.append(f"{path}: {r.status_code} {r.text[:200]}")
                        continue
                    version = r.json()["version"]
                    if version < last:  # versions never go backwards for a reader
                        errors.append(f"{path}: version {version} after {last}")
                    last = version
                    with lock:
                        answers[path.rsplit("/", 1)[-1] if body else "read"] += 1
                        if path.endswith("/locate"):
                            seen.append((version, len(r.json()["matches"])))

        threads = [threading.Thread(target=writer) for _ in range(WRITERS)]
        threads += [threading.Thread(target=reader, args=(k,)) for k in range(READERS)]
        for t in threads:
            t.start()
        started = time.monotonic()
        deadline[0] = started + seconds
        go.set()
        for t in threads:
            t.join(timeout=seconds + 120)
        elapsed = time.monotonic() - started
        assert not any(t.is_alive() for t in threads)
        assert errors == [], errors[:10]
        assert answers["ingest"] >= WRITERS and answers["locate"] > 0 and answers["plan"] > 0
        # Every locate saw all the nodes of its version (k = 1000 is more than the map has),
        # none of a later one.
        assert seen and all(nodes_at[v] == n for v, n in seen)
        with httpx.Client(base_url=server.url, timeout=60) as c:
            final = c.get(f"/v1/maps/{map_id}").json()
            snapshot = c.get(f"/v1/maps/{map_id}/snapshot").json()
        # The counts add up exactly: one version per acknowledged ingest, no gap, no repeat,
        # and every step of every batch learned once ...
        assert sorted(batches) == list(range(3, final["version"] + 1))
        assert final["steps"] == len(seed) + 100 * len(batches)
        # ... in the order of their versions: the map is the library's learner fed them so.
        ordered = [seed] + [batches[v] for v in sorted(batches)]
        cuts = np.cumsum([len(b) for b in ordered])[:-1].tolist()
        assert snapshot == library_snapshot("load", concatenated(ordered), *cuts)
        print(f"\n{backend}: {WRITERS} writers, {READERS} readers, {WORKERS} workers, "
              f"{elapsed:.1f} s: {dict(answers)}, {len(errors)} errors, "
              f"final version {final['version']}, {final['steps']:,} steps")
    finally:
        server.stop()
