"""Speed of the whole-map queries, POST /table and POST /reachable (issue 11).

    python benchmarks/table.py [--repeats 5] [--skip-large] [--skip-http]

Two maps, learned with the library:

* ``tele``: the teleporter maze after 1,000,000 exploration steps (x,y sensors, the defaults;
  about 800 nodes);
* ``large``: the teleporter maze scaled down by 0.08 (step length, turning probability and θ
  times 0.08, as ``benchmarks/scale.py`` makes it), 2,800,000 steps: about 100,000 nodes.

Prints ``name: value`` lines, medians of ``--repeats`` runs:

* ``*_server_ms``: the time the server spends on one request's answer, in process: the
  domain function (``service.domain.planning.table`` / ``reachable``) on a map view, body
  parsed, answer serialised to JSON bytes. ``cold`` computes every goal field afresh (a view
  of its own each run), ``warm`` finds them cached (the same request again);
* ``tele_table_100x100_http_cold_ms`` / ``_warm_ms``: the same request over HTTP to a
  uvicorn worker on 127.0.0.1 (SQLite, the map imported), timed by the client: the server
  time plus the loopback round trip and the body's transfer (cold runs use a gamma of their
  own, so no field is cached);
* ``load``: ``os.getloadavg()`` at the start and the end, as the machine is shared.
"""

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from service.domain import planning  # noqa: E402
from service.domain.schemas import ReachableRequest, TableRequest  # noqa: E402
from service.domain.views import MapView, build_view  # noqa: E402
from service.storage.export import iter_node_link  # noqa: E402
from tgng.learner import TGNG  # noqa: E402
from tgng.state import TGNGState  # noqa: E402
from tgng.world import explore  # noqa: E402

HOST = "127.0.0.1"
LIMIT = 1_000_000


def say(name: str, value: object) -> None:
    print(f"{name}: {value}", flush=True)


def learn(scale: float, steps: int) -> TGNGState:
    """The teleporter maze explored at ``scale`` (1: the defaults), learned."""
    tr = explore("teleport", steps, seed=0, step_length=0.5 * scale, p=0.2 * scale)
    model = TGNG(theta=0.4 * scale).partial_fit(tr.sensors, tr.motors, resets=tr.resets)
    return model.get_state()


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def table_body(n_nodes: int, size: int, seed: int, gamma: float = 0.9) -> bytes:
    rng = np.random.default_rng(seed)
    nodes = rng.choice(n_nodes, size=2 * size, replace=False).tolist()
    body = {
        "sources": [{"node": i} for i in nodes[:size]],
        "targets": [{"node": i} for i in nodes[size:]],
        "gamma": gamma,
    }
    return json.dumps(body).encode()


def server_table_ms(state: TGNGState, body: bytes, repeats: int) -> tuple[float, float]:
    """Cold (a new view each run) and warm (one view, asked again) in-process times."""

    def once(view: MapView) -> bytes:
        request = TableRequest.model_validate_json(body)
        return planning.table(view, request, LIMIT).model_dump_json().encode()

    views = [build_view(1, 1, state) for _ in range(repeats)]
    once(build_view(1, 1, state))  # numba kernels loaded outside the clock
    it = iter(views)
    cold = median_ms(lambda: once(next(it)), repeats)
    warm = median_ms(lambda: once(views[0]), repeats)
    return cold, warm


def server_reachable_ms(state: TGNGState, body: dict, repeats: int) -> tuple[float, int]:
    view = build_view(1, 1, state)
    raw = json.dumps(body).encode()

    def once() -> bytes:
        request = ReachableRequest.model_validate_json(raw)
        return planning.reachable(view, request, LIMIT).model_dump_json().encode()

    count = len(json.loads(once())["nodes"])
    return median_ms(once, repeats), count


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def post(port: int, path: str, body: bytes) -> bytes:
    req = urllib.request.Request(
        f"http://{HOST}:{port}{path}", data=body, method="POST",
        headers={"content-type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=600) as r:
        return bytes(r.read())


def http_table_ms(state: TGNGState, repeats: int) -> tuple[float, float]:
    """Client-timed /table of 100 x 100 on a uvicorn worker that imported the map."""
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, TGNG_DATABASE_URL=f"sqlite:///{tmp}/tgng.sqlite")
        cmd = [sys.executable, "-m", "uvicorn", "service.main:create_app", "--factory",
               "--host", HOST, "--port", str(port), "--log-level", "warning",
               "--no-access-log"]
        proc = subprocess.Popen(cmd, env=env, cwd=ROOT)
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    urllib.request.urlopen(f"http://{HOST}:{port}/health", timeout=5)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            snap = b"".join(iter_node_link("tele", state))  # as exported
            map_id = json.loads(post(port, "/v1/maps/import", snap))["id"]
            url = f"/v1/maps/{map_id}/table"
            post(port, url, table_body(state.n_nodes, 100, 1, gamma=0.5))  # view and kernels
            gammas = iter(0.9 - 1e-6 * k for k in range(repeats))
            cold = median_ms(
                lambda: post(port, url, table_body(state.n_nodes, 100, 2, next(gammas))),
                repeats,
            )
            warm_body = table_body(state.n_nodes, 100, 2, 0.9)
            warm = median_ms(lambda: post(port, url, warm_body), repeats)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    return cold, warm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--skip-http", action="store_true")
    args = ap.parse_args()
    say("load_start", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    tele = learn(1.0, 1_000_000)
    say("tele_nodes", tele.n_nodes)
    body = table_body(tele.n_nodes, 100, 2)
    cold, warm = server_table_ms(tele, body, args.repeats)
    say("tele_table_100x100_server_cold_ms", f"{cold:.1f}")
    say("tele_table_100x100_server_warm_ms", f"{warm:.1f}")
    for name, extra in (("all", {"max_cost": 1e300}), ("cost2", {"max_cost": 2.0}),
                        ("length5", {"max_length": 5.0})):
        ms, count = server_reachable_ms(tele, {"start": {"node": 0}, **extra}, args.repeats)
        say(f"tele_reachable_{name}_server_ms", f"{ms:.1f}")
        say(f"tele_reachable_{name}_nodes", count)
    if not args.skip_http:
        cold, warm = http_table_ms(tele, args.repeats)
        say("tele_table_100x100_http_cold_ms", f"{cold:.1f}")
        say("tele_table_100x100_http_warm_ms", f"{warm:.1f}")
    if not args.skip_large:
        t0 = time.perf_counter()
        large = learn(0.08, 2_800_000)
        say("large_learn_s", f"{time.perf_counter() - t0:.1f}")
        say("large_nodes", large.n_nodes)
        cold, warm = server_table_ms(large, table_body(large.n_nodes, 25, 3), args.repeats)
        say("large_table_25x25_server_cold_ms", f"{cold:.1f}")
        say("large_table_25x25_server_warm_ms", f"{warm:.1f}")
        ms, count = server_reachable_ms(large, {"start": {"node": 0}, "max_cost": 1.0},
                                        args.repeats)
        say("large_reachable_cost1_server_ms", f"{ms:.1f}")
        say("large_reachable_cost1_nodes", count)
    say("load_end", " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
