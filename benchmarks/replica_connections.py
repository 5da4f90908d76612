"""PostgreSQL connections of one `tgng serve` replica under load (docs/deployment.md).

    python benchmarks/replica_connections.py [--clients 64] [--duration 20] [NAME=VALUE ...]

Starts `tgng serve` (one worker, on a free port) on a fresh schema of the PostgreSQL at
``$TGNG_TEST_POSTGRES_URL`` (default ``postgresql+psycopg://postgres@127.0.0.1:5432/test``),
its connections tagged with an ``application_name`` of their own, with the environment given as
``NAME=VALUE`` (``TGNG_POOL_SIZE=5 TGNG_POOL_MAX_OVERFLOW=5``, say). ``--clients`` threads then
drive it for ``--duration`` seconds: a client in eight ingests 50 observations at a time into one
of eight maps, the others plan (a gamma of their own, so most activations are computed afresh)
or read a snapshot. ``pg_stat_activity`` is sampled every 20 ms. Prints ``name: value`` lines:

* ``start_to_health_s``: from starting the process to the first 200 of ``/health``;
* ``statuses``: how many answers of each HTTP status;
* ``peak_connections``, ``connections_after_load``: the replica's connections, at most and
  once the load ends (the pools keep up to ``TGNG_POOL_SIZE`` each open).

The schema is dropped afterwards. Only 127.0.0.1 is contacted.
"""

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url


def free_port() -> int:
    """A port nothing listens on now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def observations(n: int, seed: int) -> list[dict]:
    """An episode of ``n`` steps of 0.5 in a random direction inside [0, 4]^2."""
    rng = np.random.default_rng(seed)
    pos = rng.integers(0, 9, 2) * 0.5
    out: list[dict] = [{"sensor": pos.tolist(), "motor": None, "reset": True}]
    for _ in range(n - 1):
        move = [[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]][rng.integers(4)]
        pos = np.clip(pos + move, 0, 4)
        out.append({"sensor": pos.tolist(), "motor": move})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clients", type=int, default=64)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("env", nargs="*", help="NAME=VALUE settings for the replica")
    args = ap.parse_args()
    base = os.environ.get(
        "TGNG_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
    )
    schema = f"tgng_bench_{uuid.uuid4().hex[:8]}"
    name = f"bench_{schema}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = make_url(base).update_query_dict(
        {"options": f"-csearch_path={schema}", "application_name": name}
    ).render_as_string(hide_password=False)
    env = os.environ | dict(item.split("=", 1) for item in args.env)
    tgng = str(Path(sys.executable).with_name("tgng"))
    port = free_port()
    t0 = time.monotonic()
    server = subprocess.Popen(
        [tgng, "serve", "--database-url", url, "--port", str(port), "--log-level", "warning"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    base_url = f"http://127.0.0.1:{port}"
    try:
        while True:
            if server.poll() is not None:
                raise SystemExit("tgng serve exited")
            try:
                if httpx.get(f"{base_url}/health").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        print(f"start_to_health_s: {time.monotonic() - t0:.1f}")
        maps = []
        with httpx.Client(base_url=base_url, timeout=120) as c:
            for i in range(8):
                map_id = c.post("/v1/maps", json={"name": f"m{i}", "sensor_dim": 2}).json()["id"]
                obs = observations(200, seed=i)
                c.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
                maps.append(map_id)
        done = threading.Event()
        peak = [0]
        codes: dict[int, int] = {}
        lock = threading.Lock()
        count = text("SELECT count(*) FROM pg_stat_activity WHERE application_name = :n")

        def sample() -> None:
            with admin.connect() as conn:
                while not done.is_set():
                    peak[0] = max(peak[0], conn.execute(count, {"n": name}).scalar() or 0)
                    time.sleep(0.02)

        def work(k: int) -> None:
            with httpx.Client(base_url=base_url, timeout=120) as c:
                end, j = time.monotonic() + args.duration, 0
                while time.monotonic() < end:
                    map_id = maps[(k + j) % 8]
                    j += 1
                    if k < 8:
                        obs = observations(50, seed=j)
                        r = c.post(f"/v1/maps/{map_id}/observations", json={"observations": obs})
                    elif k % 3 == 0:
                        r = c.get(f"/v1/maps/{map_id}/snapshot")
                    else:
                        body = {"start": {"sensor": [0.0, 0.0]}, "goal": {"sensor": [4.0, 4.0]},
                                "gamma": 0.5 + (j % 400) / 1000}
                        r = c.post(f"/v1/maps/{map_id}/plan", json=body)
                    with lock:
                        codes[r.status_code] = codes.get(r.status_code, 0) + 1

        sampler = threading.Thread(target=sample)
        sampler.start()
        with ThreadPoolExecutor(args.clients) as pool:
            list(pool.map(work, range(args.clients)))
        done.set()
        sampler.join()
        with admin.connect() as conn:
            after = conn.execute(count, {"n": name}).scalar()
        print(f"statuses: {dict(sorted(codes.items()))}")
        print(f"peak_connections: {peak[0]}")
        print(f"connections_after_load: {after}")
    finally:
        server.terminate()
        server.wait(30)
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()
    return 0


if __name__ == "__main__":
    sys.exit(main())
