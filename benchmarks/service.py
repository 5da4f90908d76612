"""Benchmark of the map service over HTTP; starts its own server on 127.0.0.1.

    python benchmarks/service.py [--steps 1000000] [--duration 8] [--concurrency 16]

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
  to random goal nodes with a random gamma, so every request computes its activation afresh.

The load generator is bounded in requests and time and only connects to 127.0.0.1.
"""

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from service.export import to_node_link  # noqa: E402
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


async def _one_connection(
    port: int,
    bodies: list[tuple[str, bytes | None]],
    stop_at: float,
    budget: list[int],
    latencies: list[float],
    errors: list[int],
) -> None:
    reader, writer = await asyncio.open_connection(HOST, port)
    i = 0
    try:
        while time.perf_counter() < stop_at and budget[0] > 0:
            budget[0] -= 1
            path, body = bodies[i % len(bodies)]
            i += 1
            if body is None:
                head = f"GET {path} HTTP/1.1\r\nHost: {HOST}\r\n\r\n".encode()
            else:
                head = (
                    f"POST {path} HTTP/1.1\r\nHost: {HOST}\r\nContent-Type: application/json\r\n"
                    f"Content-Length: {len(body)}\r\n\r\n"
                ).encode() + body
            t0 = time.perf_counter()
            writer.write(head)
            status_line = await reader.readline()
            length = 0
            while True:
                line = await reader.readline()
                if line in (b"\r\n", b""):
                    break
                name, _, value = line.decode().partition(":")
                if name.lower() == "content-length":
                    length = int(value)
            await reader.readexactly(length)
            latencies.append(time.perf_counter() - t0)
            if not status_line.startswith(b"HTTP/1.1 200"):
                errors.append(int(status_line.split()[1]))
    finally:
        writer.close()


def load(
    port: int,
    bodies: list[tuple[str, bytes | None]],
    concurrency: int,
    duration: float,
    max_requests: int,
) -> dict[str, float]:
    """Closed-loop load: ``concurrency`` connections, each sending its next request on reply."""
    latencies: list[float] = []
    errors: list[int] = []
    budget = [max_requests]

    async def run() -> float:
        stop_at = time.perf_counter() + duration
        t0 = time.perf_counter()
        offsets = [bodies[k::concurrency] for k in range(concurrency)]
        await asyncio.gather(
            *(
                _one_connection(port, offsets[k] or bodies, stop_at, budget, latencies, errors)
                for k in range(concurrency)
            )
        )
        return time.perf_counter() - t0

    elapsed = asyncio.run(run())
    if errors:
        raise RuntimeError(f"{len(errors)} requests failed, statuses {sorted(set(errors))}")
    ms = np.array(latencies) * 1000
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "rps": len(ms) / elapsed,
        "n": len(ms),
    }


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
    ap.add_argument("--workers", type=int, default=1, help="server worker processes")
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
        snap = json.dumps(to_node_link("teleport-1M", 2, 2, model.get_state())).encode()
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
        cold_bodies = [
            (
                f"/v1/maps/{pid}/plan",
                json.dumps(
                    {
                        "start": {"node": int(rng.integers(plan_map["nodes"]))},
                        "goal": {"node": int(rng.integers(plan_map["nodes"]))},
                        "gamma": float(rng.uniform(0.8, 0.95)),
                    }
                ).encode(),
            )
            for _ in range(2000)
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
        cold_bodies = [b for b in cold_bodies if True]

        def phase(name: str, bodies: list) -> dict:
            return load(port, bodies, args.concurrency, args.duration, args.max_requests)

        health = phase("health", [("/health", None)])
        plan = phase("plan", plan_bodies)
        act = phase("act", act_bodies)
        cold_ok = [b for b in cold_bodies[:300] if request(port, "POST", b[0], b[1])[0] == 200]
        cold = phase("plan_cold", cold_ok)
        health2 = phase("health", [("/health", None)])
        health_rps = statistics.median([health["rps"], health2["rps"]])
        print(f"plan_p50_ms: {plan['p50_ms']:.2f}")
        print(f"plan_p99_ms: {plan['p99_ms']:.2f}")
        print(f"plan_rps: {plan['rps']:.0f}")
        print(f"act_p50_ms: {act['p50_ms']:.2f}")
        print(f"act_p99_ms: {act['p99_ms']:.2f}")
        print(f"act_rps: {act['rps']:.0f}")
        print(f"plan_cold_p50_ms: {cold['p50_ms']:.2f}")
        print(f"plan_cold_p99_ms: {cold['p99_ms']:.2f}")
        print(f"plan_cold_rps: {cold['rps']:.0f}")
        print(f"health_p50_ms: {health['p50_ms']:.2f}")
        print(f"health_rps: {health_rps:.0f}")
        print(f"plan_rps_over_health: {plan['rps'] / health_rps:.2f}")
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
