"""Benchmark of the map service over HTTP; starts its own server on 127.0.0.1.

    python benchmarks/service.py [--steps 1000000] [--duration 8] [--concurrency 16] [--workers N]

Prints ``name: value`` lines:

* ``ingest_obs_per_s``: observations learned per second over HTTP, posting batches of
  ``--batch`` (10,000) readings of a teleporter-maze exploration one after the other to a fresh
  map (SQLite unless ``--database-url``); the bodies are encoded before the clock starts.
* ``plan_*``, ``act_*``, ``health_rps``: latency percentiles and requests per second at
  ``--concurrency`` keep-alive connections. The plan/act map is the teleporter maze after
  ``--steps`` exploration steps, learned with the library and created by ``POST /v1/maps/import``
  (so building it does not take minutes of HTTP ingest). Plans go from random free positions to
  the maze's nine test locations (so the service's per-version goal-activation cache is warm
  after the first request per goal, as for an agent driving to a goal); ``plan_cold_*`` plans
  between random nodes with a gamma of their own, so every request computes its activation
  afresh.

* ``*_server_cpu_us``, ``*_client_cpu_us``: CPU time per request of the server's processes and
  of this load generator, which share the machine's cores.

The server runs ``--workers`` uvicorn processes, by default one per core this process may use
(as ``tgng serve --workers`` would be deployed); ``--workers 1`` measures one process. The load
generator is bounded in requests and time and only connects to 127.0.0.1.
"""

import argparse
import asyncio
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from service.storage.export import iter_node_link  # noqa: E402
from tgng.learner import TGNG  # noqa: E402
from tgng.world import Maze, explore  # noqa: E402

HOST = "127.0.0.1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def request(port: int, method: str, path: str, body: bytes | None = None) -> tuple[int, bytes]:
    req = urllib.request.Request(
        f"http://{HOST}:{port}{path}",
        data=body,
        method=method,
        headers={"content-type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=600) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def usable_cores() -> int:
    """How many cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def start_server(port: int, database_url: str, workers: int) -> subprocess.Popen:
    env = dict(os.environ, TGNG_DATABASE_URL=database_url)
    cmd = [
        sys.executable,
        "-m",
        "uvicorn",
        "service.main:create_app",
        "--factory",
        "--host",
        HOST,
        "--port",
        str(port),
        "--workers",
        str(workers),
        "--log-level",
        "warning",
        "--no-access-log",
    ]
    proc = subprocess.Popen(cmd, env=env, cwd=ROOT)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if request(port, "GET", "/health")[0] == 200:
                return proc
        except OSError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("server did not start")


class _Connection(asyncio.Protocol):
    """One keep-alive connection of the closed loop: it sends its next request as soon as the
    previous response is complete. A protocol, not streams, so the client's own cost per request
    stays small beside the server's (both share this machine's cores)."""

    def __init__(
        self, requests: list[bytes], stop_at: float, budget: list[int], done: asyncio.Future
    ) -> None:
        self.requests, self.stop_at, self.budget, self.done = requests, stop_at, budget, done
        self.i = 0
        self.buffer = b""
        self.latencies: list[float] = []
        self.statuses: list[int] = []
        self.finished = False  # this side closed the connection: the phase is over

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport
        self._send()

    def _send(self) -> None:
        if time.perf_counter() >= self.stop_at or self.budget[0] <= 0:
            self.finished = True
            self.transport.close()
            return
        self.budget[0] -= 1
        self.t0 = time.perf_counter()
        self.transport.write(self.requests[self.i % len(self.requests)])
        self.i += 1

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        end = self.buffer.find(b"\r\n\r\n")
        if end < 0:
            return
        head = self.buffer[:end].lower().split(b"\r\n")
        length = None
        for line in head[1:]:
            name, _, value = line.partition(b":")
            if name == b"content-length":
                length = int(value)
        if length is None:
            raise RuntimeError("a response without Content-Length")
        if len(self.buffer) < end + 4 + length:
            return
        self.latencies.append(time.perf_counter() - self.t0)
        self.statuses.append(int(head[0][9:12]))
        self.buffer = self.buffer[end + 4 + length :]
        self._send()

    def connection_lost(self, exc: Exception | None) -> None:
        if exc is None and not self.finished:
            exc = ConnectionError("the server closed the connection during the phase")
        if not self.done.done():
            self.done.set_result(exc)


def _encode(path: str, body: bytes | None) -> bytes:
    if body is None:
        return f"GET {path} HTTP/1.1\r\nHost: {HOST}\r\n\r\n".encode()
    return (
        f"POST {path} HTTP/1.1\r\nHost: {HOST}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    ).encode() + body


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc), or NaN where there is none."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def process_tree(pid: int) -> list[int]:
    """A process and its children (the workers of ``uvicorn --workers N``), Linux only."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return [pid]
    return [pid, *(q for c in children for q in process_tree(int(c)))]


def load(
    port: int,
    bodies: list[tuple[str, bytes | None]],
    concurrency: int,
    duration: float,
    max_requests: int,
    server_pids: list[int],
) -> dict[str, float]:
    """Closed-loop load: ``concurrency`` connections, each sending its next request on reply.

    Besides latency and throughput, it reports the CPU time per request spent by the server's
    processes and by this client, so a reader can see which side bounds the throughput."""
    requests = [_encode(path, body) for path, body in bodies]
    budget = [max_requests]

    async def run() -> tuple[float, list[_Connection]]:
        loop = asyncio.get_running_loop()
        stop_at = time.perf_counter() + duration
        t0 = time.perf_counter()
        conns, waits = [], []
        for k in range(concurrency):
            done = loop.create_future()
            mine = requests[k::concurrency] or requests
            _, conn = await loop.create_connection(
                lambda mine=mine, done=done: _Connection(mine, stop_at, budget, done), HOST, port
            )
            conns.append(conn)
            waits.append(done)
        failures = [exc for exc in await asyncio.gather(*waits) if exc is not None]
        if failures:
            raise RuntimeError(f"connection failed: {failures[0]!r}")
        return time.perf_counter() - t0, conns

    server0 = sum(_cpu_seconds(pid) for pid in server_pids)
    client0 = time.process_time()
    elapsed, conns = _run(run())
    client_s = time.process_time() - client0
    server_s = sum(_cpu_seconds(pid) for pid in server_pids) - server0
    statuses = [s for c in conns for s in c.statuses]
    bad = [s for s in statuses if s != 200]
    if bad:
        raise RuntimeError(f"{len(bad)} requests failed, statuses {sorted(set(bad))}")
    ms = np.array([t for c in conns for t in c.latencies]) * 1000
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "rps": len(ms) / elapsed,
        "n": len(ms),
        "server_cpu_us": server_s / len(ms) * 1e6,
        "client_cpu_us": client_s / len(ms) * 1e6,
    }


def _run(coro: Any) -> Any:
    """Run on uvloop where it is installed (it comes with the service extra), else asyncio."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(coro)
    return uvloop.run(coro)


def observations(tr, lo: int, hi: int) -> list[dict]:
    return [
        {
            "sensor": tr.sensors[t].tolist(),
            "motor": None if tr.resets[t] else tr.motors[t].tolist(),
            "reset": bool(tr.resets[t]),
        }
        for t in range(lo, hi)
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=1_000_000, help="steps of the plan/act map")
    ap.add_argument("--ingest-steps", type=int, default=200_000, help="observations to ingest")
    ap.add_argument("--batch", type=int, default=10_000, help="observations per ingest request")
    ap.add_argument("--concurrency", type=int, default=16)
    ap.add_argument("--duration", type=float, default=8.0, help="seconds per load phase")
    ap.add_argument("--max-requests", type=int, default=200_000, help="cap per load phase")
    ap.add_argument(
        "--workers",
        type=int,
        default=usable_cores(),
        help="server worker processes (default: one per usable core)",
    )
    ap.add_argument("--database-url", default=None, help="default: a temporary SQLite file")
    args = ap.parse_args()

    tmp = tempfile.TemporaryDirectory()
    url = args.database_url or f"sqlite:///{tmp.name}/bench.sqlite"
    port = free_port()
    server = start_server(port, url, args.workers)
    try:
        maze = Maze.load("teleport")
        # --- ingest over HTTP
        tr = explore(maze, args.ingest_steps, seed=1)
        status, body = request(
            port, "POST", "/v1/maps", json.dumps({"name": "ingest", "sensor_dim": 2}).encode()
        )
        map_id = json.loads(body)["id"]
        bodies = [
            json.dumps(
                {
                    "observations": observations(tr, lo, min(lo + args.batch, len(tr.sensors))),
                    "expected_steps": lo,
                }
            ).encode()
            for lo in range(0, len(tr.sensors), args.batch)
        ]
        batch_s = []
        t0 = time.perf_counter()
        for b in bodies:
            t1 = time.perf_counter()
            status, out = request(port, "POST", f"/v1/maps/{map_id}/observations", b)
            if status != 200:
                raise RuntimeError(f"ingest failed: {status} {out[:300]!r}")
            batch_s.append(time.perf_counter() - t1)
        elapsed = time.perf_counter() - t0
        final = json.loads(out)
        print(f"ingest_obs_per_s: {args.ingest_steps / elapsed:.0f}")
        print(f"ingest_batch_p50_ms: {statistics.median(batch_s) * 1000:.1f}")
        print(f"ingest_map_nodes: {final['nodes']}")

        # --- the plan/act map: learned with the library, created by import
        tr = explore(maze, args.steps, seed=2)
        model = TGNG().partial_fit(tr.sensors, tr.motors, resets=tr.resets)
        snap = b"".join(iter_node_link("teleport-1M", model.get_state()))  # as exported
        status, out = request(port, "POST", "/v1/maps/import", snap)
        if status != 201:
            raise RuntimeError(f"import failed: {status} {out[:300]!r}")
        plan_map = json.loads(out)
        pid = plan_map["id"]
        print(f"plan_map_steps: {plan_map['steps']}")
        print(f"plan_map_nodes: {plan_map['nodes']}")
        print(f"plan_map_edges: {plan_map['edges']}")

        rng = np.random.default_rng(3)
        free = maze.free_blocks()
        starts = [
            maze.block_center(*free[rng.integers(len(free))]) + rng.uniform(-0.4, 0.4, 2)
            for _ in range(2000)
        ]
        goals = maze.evaluation_locations()
        plan_bodies = [
            (
                f"/v1/maps/{pid}/plan",
                json.dumps(
                    {
                        "start": {"sensor": s.tolist()},
                        "goal": {"sensor": goals[i % len(goals)].tolist()},
                    }
                ).encode(),
            )
            for i, s in enumerate(starts)
        ]
        # Cold plans: a gamma of their own each (so no two share a cached activation, in any
        # worker), between nodes of the map's largest strongly connected component (so every
        # one has a path).
        core = sorted(max(nx.strongly_connected_components(model.graph().to_networkx()), key=len))
        cold_bodies = [
            (
                f"/v1/maps/{pid}/plan",
                json.dumps(
                    {
                        "start": {"node": int(rng.choice(core))},
                        "goal": {"node": int(rng.choice(core))},
                        "gamma": float(g),
                    }
                ).encode(),
            )
            for g in np.unique(rng.uniform(0.8, 0.95, args.max_requests))
        ]
        act_bodies = [
            (
                f"/v1/maps/{pid}/act",
                json.dumps(
                    {"sensor": s.tolist(), "goal": {"sensor": goals[i % len(goals)].tolist()}}
                ).encode(),
            )
            for i, s in enumerate(starts)
        ]
        # Plans may be unreachable for a few starts; keep only those the service answers with 200.
        plan_bodies = [b for b in plan_bodies[:400] if request(port, "POST", b[0], b[1])[0] == 200]
        act_bodies = [b for b in act_bodies[:400] if request(port, "POST", b[0], b[1])[0] == 200]

        pids = process_tree(server.pid)

        def phase(name: str, bodies: list) -> dict:
            return load(port, bodies, args.concurrency, args.duration, args.max_requests, pids)

        health = phase("health", [("/health", None)])
        plan = phase("plan", plan_bodies)
        act = phase("act", act_bodies)
        cold = phase("plan_cold", cold_bodies)
        health2 = phase("health", [("/health", None)])
        health_rps = statistics.median([health["rps"], health2["rps"]])
        for name, r in (("plan", plan), ("act", act), ("plan_cold", cold)):
            print(f"{name}_p50_ms: {r['p50_ms']:.2f}")
            print(f"{name}_p99_ms: {r['p99_ms']:.2f}")
            print(f"{name}_rps: {r['rps']:.0f}")
        print(f"health_p50_ms: {health['p50_ms']:.2f}")
        print(f"health_rps: {health_rps:.0f}")
        print(f"plan_rps_over_health: {plan['rps'] / health_rps:.2f}")
        # CPU time per request, server (all its processes) and this client: which side is busy.
        for name, r in (("health", health), ("plan", plan), ("act", act)):
            print(f"{name}_server_cpu_us: {r['server_cpu_us']:.0f}")
            print(f"{name}_client_cpu_us: {r['client_cpu_us']:.0f}")
        print(f"concurrency: {args.concurrency}")
        print(f"workers: {args.workers}")
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
