"""SIGKILL a real `tgng serve` mid-ingest, again and again: nothing acknowledged is lost.

One client streams batches of one long exploration (each batch continues the one before it)
into a map, back to back, while the server is killed with SIGKILL at a random moment. After
each restart the map must hold exactly the batches the server acknowledged, plus the one in
flight at the kill either whole or not at all, and be bit for bit the state of an
uninterrupted library learner (:meth:`tgng.TGNG.partial_fit`) fed the same batches. Then the
client sends the batch in flight again with ``expected_steps`` (the retry the API documents),
which is either learned or refused with 409 ``steps_mismatch``, and streaming goes on.

The default run kills the server ``SHORT_KILLS`` times per backend; ``TGNG_LONG_TESTS=1``
kills it ``LONG_KILLS`` times (docs/reliability.md).
"""

import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import orjson
import pytest

from service.storage.export import from_node_link, to_node_link
from tgng.learner import TGNG
from tgng.state import TGNGState

LONG = os.environ.get("TGNG_LONG_TESTS", "") not in ("", "0")
SHORT_KILLS, LONG_KILLS = 2, 20
BATCH = 2_000  # observations per ingest request
# Batches prepared per kill: more than a fast machine acknowledges within the longest delay
# before a kill (0.5 s); with 30, a long run at 9b4ba80 had them all acknowledged first.
PREPARED = 100
PARAMS = {"theta": 0.4}
NAME = "crash"


def exploration(n: int, seed: int, side: float = 15.0) -> dict[str, np.ndarray]:
    """A random walk of ``n`` steps of 0.5 on a lattice, folded into [0, side]^2 (so a map of
    up to (2 side + 1)^2 nodes keeps growing for a while); one episode, reset at row 0."""
    rng = np.random.default_rng(seed)
    moves = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]])[rng.integers(4, size=n)]
    moves[0] = 0.0
    unfolded = np.cumsum(moves, axis=0) + side / 2
    sensors = side - np.abs(side - np.mod(unfolded, 2 * side))  # reflected at the walls
    motors = np.diff(sensors, axis=0, prepend=sensors[:1])
    resets = np.zeros(n, dtype=bool)
    resets[0] = True
    return {"sensors": sensors, "motors": motors, "resets": resets}


def batch_body(stream: dict[str, np.ndarray], lo: int, hi: int) -> bytes:
    """The JSON body of an ingest of rows lo:hi."""
    observations = [
        {"sensor": s, "motor": None if r else m, "reset": bool(r)}
        for s, m, r in zip(
            stream["sensors"][lo:hi].tolist(),
            stream["motors"][lo:hi].tolist(),
            stream["resets"][lo:hi].tolist(),
            strict=True,
        )
    ]
    return orjson.dumps({"observations": observations})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """`tgng serve` on a database, as a child process that can be SIGKILLed and started again
    on the same port. With one worker (the default) uvicorn serves in that process itself."""

    def __init__(self, database_url: str, cwd: Path, workers: int = 1) -> None:
        self.database_url = database_url
        self.cwd = cwd
        self.workers = workers
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = cwd / "server.log"

    def start(self) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith("TGNG_")}
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "tgng.cli", "serve", "--port", str(self.port),
                 "--database-url", self.database_url, "--log-level", "warning",
                 "--workers", str(self.workers)],
                cwd=self.cwd, env=env, stdout=log, stderr=log,
            )
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"tgng serve exited: {self.log.read_text()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/health", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise RuntimeError("tgng serve did not answer in 300 s")

    def kill(self) -> None:
        """SIGKILL: no shutdown handler, no flush, no rollback by the server itself."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)
        assert self.proc.returncode == -signal.SIGKILL

    def stop(self) -> None:
        """Ctrl-C (uvicorn stops its workers too), or SIGKILL if that does not end it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=30)


@pytest.fixture
def server(empty_database_url: str, tmp_path: Path) -> Iterator[Server]:
    s = Server(empty_database_url, tmp_path)
    try:
        yield s
    finally:
        s.stop()


class Reference:
    """The uninterrupted library learner, fed the batches the map holds, in order."""

    def __init__(self, stream: dict[str, np.ndarray]) -> None:
        self.stream = stream
        self.model = TGNG(**PARAMS)
        self.batches = 0

    def learn(self, lo: int, hi: int) -> None:
        s = self.stream
        self.model.partial_fit(s["sensors"][lo:hi], s["motors"][lo:hi], s["resets"][lo:hi])
        self.batches += 1

    def check(self, client: httpx.Client, map_id: int) -> None:
        """The stored map is this learner's state, bit for bit, and one version per batch."""
        model = self.model
        fitted = model.__sklearn_is_fitted__()  # not before the first batch
        want = model.get_state() if fitted else TGNGState.empty(2, 2, model.get_params())
        row = client.get(f"/v1/maps/{map_id}").json()
        assert (row["steps"], row["version"]) == (want.n_steps, 1 + self.batches)
        got = client.get(f"/v1/maps/{map_id}/snapshot")
        assert got.status_code == 200, got.text
        _, state = from_node_link(got.json(), max_nodes=10**7, max_degree=10**6)
        assert state.differences(want) == []
        assert got.json() == to_node_link(NAME, want)  # and so is the whole snapshot


@pytest.mark.long
def test_sigkill_mid_ingest_loses_nothing_acknowledged(server: Server, backend: str) -> None:
    kills = LONG_KILLS if LONG else SHORT_KILLS
    rng = random.Random(9)
    stream = exploration(BATCH * PREPARED * kills, seed=9)
    reference = Reference(stream)
    done = 0  # rows the map holds, as far as the client knows
    outcomes = {"in flight, committed": 0, "in flight, absent": 0, "between requests": 0}
    server.start()
    with httpx.Client(base_url=server.url, timeout=60) as client:
        r = client.post("/v1/maps", json={"name": NAME, "sensor_dim": 2, "params": PARAMS})
        assert r.status_code == 201, r.text
        map_id = r.json()["id"]
    for _ in range(kills):
        # Bodies made before streaming starts, so that the client's gap between two requests
        # (the only time a kill can miss an ingest) is as short as it can be.
        end = min(done + PREPARED * BATCH, len(stream["sensors"]))
        bodies = {lo: batch_body(stream, lo, lo + BATCH) for lo in range(done, end, BATCH)}
        streaming = threading.Event()
        delay = rng.uniform(0.05, 0.5)
        killed_at: list[float] = []

        def killer(streaming: threading.Event = streaming, delay: float = delay,
                   killed_at: list[float] = killed_at) -> None:
            streaming.wait()
            time.sleep(delay)
            killed_at.append(time.monotonic())
            server.kill()

        assassin = threading.Thread(target=killer)
        assassin.start()
        acked: list[int] = []
        sent_at = 0.0
        with httpx.Client(base_url=server.url, timeout=60) as client:
            for lo in bodies:
                streaming.set()
                sent_at = time.monotonic()
                try:
                    r = client.post(
                        f"/v1/maps/{map_id}/observations", content=bodies[lo],
                        headers={"content-type": "application/json"},
                    )
                except httpx.TransportError:
                    break
                assert r.status_code == 200, r.text  # acknowledged: from now on it must stay
                assert r.json()["steps"] == lo + BATCH
                acked.append(lo)
            else:
                pytest.fail("every prepared batch was acknowledged before the kill")
        assassin.join(timeout=60)
        for a in acked:
            reference.learn(a, a + BATCH)
        lo, hi = lo, lo + BATCH  # the batch in flight, which got no answer
        server.start()
        with httpx.Client(base_url=server.url, timeout=60) as client:
            row = client.get(f"/v1/maps/{map_id}").json()
            # Nothing acknowledged is lost, and the batch in flight is whole or absent.
            assert row["steps"] in (lo, hi), (row, lo, hi)
            if killed_at[0] < sent_at:
                outcomes["between requests"] += 1  # the kill came before this request
                assert row["steps"] == lo
            else:
                outcomes["in flight, committed" if row["steps"] == hi else
                         "in flight, absent"] += 1
            if row["steps"] == hi:
                reference.learn(lo, hi)
            reference.check(client, map_id)
            # The client's retry of the batch it got no answer for: safe either way.
            ndjson = b"".join(orjson.dumps(o) + b"\n"
                              for o in orjson.loads(bodies[lo])["observations"])
            retry = client.post(
                f"/v1/maps/{map_id}/observations", params={"expected_steps": lo},
                content=ndjson, headers={"content-type": "application/x-ndjson"},
            )
            if row["steps"] == lo:
                assert retry.status_code == 200, retry.text
                reference.learn(lo, hi)
            else:
                assert retry.status_code == 409 and retry.json()["code"] == "steps_mismatch"
                assert retry.json()["current_steps"] == hi
            done = hi
            reference.check(client, map_id)
    print(f"\n{backend}: {kills} SIGKILLs, {reference.batches} batches of {BATCH} "
          f"({done:,} observations) in the map, {outcomes}")
    # The kills struck ingests in flight, not only the gaps between them.
    assert outcomes["in flight, committed"] + outcomes["in flight, absent"] >= 1
