"""Scale figures of a map of ~100,000 nodes through the API; starts its own server on 127.0.0.1.

    python benchmarks/scale.py [--quick] [--database-url URL] [--repeats 3] [--cache-dir DIR]

The map is learned with the library from an exploration of the teleporter maze scaled down by
``--scale`` (step length, turning probability per step and θ all times the scale, so the walk
and the map look as at the defaults, with 1/scale² as many nodes): 0.08 and 2,800,000 steps give
about 100,000 nodes and 350,000 edges; ``--quick`` (0.25, 600,000 steps) about 10,500 nodes
and finishes in under a minute. Its JSON snapshot is cached in ``--cache-dir`` (default
``$TMPDIR/tgng-scale``), keyed by the map's recipe (the maze, the scale, the steps, the
snapshot format and every learner parameter, defaults included), so later runs skip the
learning; after a change to the learner's code itself, delete the cache or pass ``--rebuild``.

The server is one uvicorn worker (``--workers 1``: the figures are one worker's) on a fresh
SQLite file, or on ``--database-url``. Prints ``name: value`` lines:

* ``import_s``: ``POST /v1/maps/import`` of the snapshot (median of ``--repeats``), and
  ``import_peak_rss_mb``, the worker's peak resident memory during it (largest of the repeats);
* ``first_plan_after_restart_s``: the server is restarted (nothing cached), then the time of its
  first ``/plan`` on the map, which loads the map from the database (median of ``--repeats``);
* ``plan_new_goal_p50_ms`` / ``plan_new_goal_p99_ms``: plans one after the other on one
  keep-alive connection, between random free positions, every goal new (so every one computes a
  goal activation over the whole map);
* ``ingest_obs_per_s``: observations learned per second, ``--batch`` per request one after the
  other into the imported map (a first batch, which restores the learner from the rows, is timed
  apart as ``ingest_first_batch_s``);
* ``rss_mb``: the worker's resident memory after all of that (its view and learner held), and
  ``rss_peak_mb`` its peak until then;
* ``graphml_s`` and ``graphml_peak_rss_mb``: ``GET .../snapshot?format=graphml`` (median time,
  largest peak), and ``json_export_s`` for the JSON snapshot;
* ``plan_after_ingest_s``: the first plan on the version the ingests left (its view is built
  then, from the state the last ingest kept);
* ``load_*``: ``os.getloadavg()`` before each phase and at the end: the figures are times on a
  shared machine, and should be read with it.

With ``--baseline TREE`` the same figures are measured first on a server run from another
source tree (say ``git archive REV | tar -x -C TREE``), printed with the suffix ``_before``,
and each figure's ``*_after_over_before`` ratio follows: the two runs share the machine's load
within minutes of each other, so the ratios say more than the times.

The worker's peak memory is its ``VmHWM`` (Linux), reset before each measured request by
writing 5 to ``/proc/PID/clear_refs``; where that is not allowed it is sampled every 5 ms.
"""

import argparse
import hashlib
import http.client
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from service.storage.export import FORMAT_VERSION, iter_node_link  # noqa: E402
from tgng.learner import TGNG  # noqa: E402
from tgng.world import Maze, explore  # noqa: E402

HOST = "127.0.0.1"
MAZE = "teleport"
# The snapshot is the export's bytes (in the recipe: a snapshot written otherwise is not reused).
EXPORT = "iter_node_link, orjson"


def say(name: str, value: Any) -> None:
    print(f"{name}: {value}", flush=True)


def say_load(phase: str) -> None:
    one, five, fifteen = os.getloadavg()
    say(f"load_{phase}", f"{one:.2f} {five:.2f} {fifteen:.2f}")


# --------------------------------------------------------------------- the map
def walk(scale: float, steps: int, seed: int):
    """An exploration of the maze scaled by ``scale`` (see the module docstring)."""
    return explore(MAZE, steps, seed=seed, step_length=0.5 * scale, p=0.2 * scale)


def snapshot(scale: float, steps: int, cache_dir: Path, rebuild: bool = False) -> bytes:
    """The JSON snapshot of the map, from the cache (unless ``rebuild``) or learned now."""
    learner = TGNG(theta=0.4 * scale)
    # every learner parameter is in the recipe: a changed default must not reuse an old map
    params = json.dumps(learner.get_params(), sort_keys=True)
    recipe = f"{MAZE} {scale!r} {steps} {FORMAT_VERSION} {params} {EXPORT}"
    key = hashlib.sha256(recipe.encode()).hexdigest()
    path = cache_dir / f"scale-{scale:g}-{steps}-{key[:12]}.json"
    if path.exists() and not rebuild:
        say("map_cached", path)
        return path.read_bytes()
    t0 = time.perf_counter()
    tr = walk(scale, steps, seed=0)
    model = learner.partial_fit(tr.sensors, tr.motors, resets=tr.resets)
    body = b"".join(iter_node_link("scale", model.get_state()))  # as GET .../snapshot sends it
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(body)
    tmp.replace(path)
    say("map_built_s", f"{time.perf_counter() - t0:.1f}")
    return body


# --------------------------------------------------------------------- the server
def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


class Server:
    """One uvicorn worker process serving the app (restartable on the same database)."""

    def __init__(self, database_url: str, max_body: int, cwd: Path = ROOT) -> None:
        self.cwd = cwd
        self.env = dict(os.environ, TGNG_DATABASE_URL=database_url,
                        TGNG_MAX_BODY_BYTES=str(max_body))
        self.proc: subprocess.Popen | None = None
        self.port = 0

    def start(self) -> None:
        self.port = free_port()
        cmd = [sys.executable, "-m", "uvicorn", "service.main:create_app", "--factory",
               "--host", HOST, "--port", str(self.port), "--workers", "1",
               "--log-level", "warning", "--no-access-log"]
        self.proc = subprocess.Popen(cmd, env=self.env, cwd=self.cwd)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with {self.proc.returncode}")
            try:
                conn = http.client.HTTPConnection(HOST, self.port, timeout=5)
                conn.request("GET", "/health")
                if conn.getresponse().status == 200:
                    conn.close()
                    return
            except OSError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("the server did not start")

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc = None

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def connect(self) -> http.client.HTTPConnection:
        return http.client.HTTPConnection(HOST, self.port, timeout=900)


def call(conn: http.client.HTTPConnection, method: str, path: str,
         body: bytes | None = None) -> tuple[int, bytes]:
    headers = {"content-type": "application/json"} if body is not None else {}
    conn.request(method, path, body=body, headers=headers)
    r = conn.getresponse()
    return r.status, r.read()


# --------------------------------------------------------------------- memory
def _status_kb(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/{pid}/status")


def rss_mb(pid: int) -> float:
    return _status_kb(pid, "VmRSS") / 1024


class Peak:
    """The peak resident memory of a process during a block (VmHWM reset, or sampling)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.mb = 0.0

    def __enter__(self) -> "Peak":
        try:
            Path(f"/proc/{self.pid}/clear_refs").write_text("5")
            self.reset = True
        except OSError:
            self.reset = False
        self.stop = threading.Event()
        self.sampled = 0.0
        self.thread = threading.Thread(target=self._sample, daemon=True)
        self.thread.start()
        return self

    def _sample(self) -> None:
        while not self.stop.wait(0.005):
            self.sampled = max(self.sampled, rss_mb(self.pid))

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()
        self.sampled = max(self.sampled, rss_mb(self.pid))
        self.mb = _status_kb(self.pid, "VmHWM") / 1024 if self.reset else self.sampled


# --------------------------------------------------------------------- the figures
def free_positions(rng: np.random.Generator, n: int) -> list[list[float]]:
    maze = Maze.load(MAZE)
    free = maze.free_blocks()
    return [(maze.block_center(*free[rng.integers(len(free))]) + rng.uniform(-0.45, 0.45, 2))
            .tolist() for _ in range(n)]


def observation_bodies(scale: float, n: int, batch: int, steps0: int) -> list[bytes]:
    tr = walk(scale, n, seed=1)
    bodies = []
    for lo in range(0, n, batch):
        hi = min(lo + batch, n)
        obs = [{"sensor": tr.sensors[t].tolist(),
                "motor": None if tr.resets[t] else tr.motors[t].tolist(),
                "reset": bool(tr.resets[t])} for t in range(lo, hi)]
        bodies.append(json.dumps({"observations": obs, "expected_steps": steps0 + lo}).encode())
    return bodies


class Client:
    """Requests on one keep-alive connection, opened again when the server has closed it."""

    def __init__(self, server: Server) -> None:
        self.server = server
        self.conn = server.connect()

    def call(self, method: str, path: str, body: bytes | None = None) -> tuple[int, bytes]:
        try:
            return call(self.conn, method, path, body)
        except (http.client.RemoteDisconnected, ConnectionError, BrokenPipeError):
            # closed while idle (uvicorn's keep-alive timeout): the request never arrived
            self.conn.close()
            self.conn = self.server.connect()
            return call(self.conn, method, path, body)

    def must(self, method: str, path: str, body: bytes | None = None,
             ok: tuple[int, ...] = (200,)) -> Any:
        status, out = self.call(method, path, body)
        if status not in ok:
            raise RuntimeError(f"{method} {path}: {status} {out[:300]!r}")
        return json.loads(out) if out and out[:1] in b"{[" else out

    def close(self) -> None:
        self.conn.close()


def measure(tree: Path, url: str, snap: bytes, scale: float, n_ingest: int,
            args: argparse.Namespace, label: str) -> dict[str, float]:
    """Every figure on a server run from the source tree ``tree``; printed, and returned."""
    figures: dict[str, float] = {}

    def fig(name: str, value: float, fmt: str) -> None:
        figures[name] = value
        say(name + label, format(value, fmt))

    def load(phase: str) -> None:
        say_load(phase + label)

    server = Server(url, max_body=max(64 << 20, 2 * len(snap)), cwd=tree)
    made: list[int] = []
    try:
        server.start()
        client = Client(server)
        # --- import
        load("import")
        import_s, import_peak = [], []
        for _ in range(args.repeats):
            with Peak(server.pid) as peak:
                t0 = time.perf_counter()
                public = client.must("POST", "/v1/maps/import", snap, ok=(201,))
                import_s.append(time.perf_counter() - t0)
            import_peak.append(peak.mb)
            made.append(public["id"])
        map_id, map_steps = made[0], public["steps"]
        say("map_nodes" + label, public["nodes"])
        say("map_edges" + label, public["edges"])
        fig("import_s", statistics.median(import_s), ".2f")
        say("import_s_runs" + label, " ".join(f"{s:.2f}" for s in import_s))
        fig("import_peak_rss_mb", max(import_peak), ".0f")
        for extra in made[1:]:
            client.must("DELETE", f"/v1/maps/{extra}", ok=(204,))
        del made[1:]
        client.close()

        # --- first plan after a restart
        load("first_plan")
        rng = np.random.default_rng(3)
        first_s = []
        for _ in range(args.repeats):
            server.stop()
            server.start()
            client = Client(server)
            start, goal = free_positions(rng, 2)
            body = json.dumps({"start": {"sensor": start}, "goal": {"sensor": goal}}).encode()
            t0 = time.perf_counter()
            status, out = client.call("POST", f"/v1/maps/{map_id}/plan", body)
            first_s.append(time.perf_counter() - t0)
            if status not in (200, 422):
                raise RuntimeError(f"first plan: {status} {out[:300]!r}")
        fig("first_plan_after_restart_s", statistics.median(first_s), ".2f")
        say("first_plan_after_restart_s_runs" + label, " ".join(f"{s:.2f}" for s in first_s))

        # --- plans with new goals (the view is loaded: the first plan built it)
        load("plan_new_goal")
        points = free_positions(rng, 2 * args.plans)
        plan_ms, unreachable = [], 0
        for i in range(args.plans):
            body = json.dumps({"start": {"sensor": points[2 * i]},
                               "goal": {"sensor": points[2 * i + 1]}}).encode()
            t0 = time.perf_counter()
            status, out = client.call("POST", f"/v1/maps/{map_id}/plan", body)
            plan_ms.append((time.perf_counter() - t0) * 1000)
            if status == 422:
                unreachable += 1
            elif status != 200:
                raise RuntimeError(f"plan: {status} {out[:300]!r}")
        fig("plan_new_goal_p50_ms", float(np.percentile(plan_ms, 50)), ".1f")
        fig("plan_new_goal_p99_ms", float(np.percentile(plan_ms, 99)), ".1f")
        say("plan_new_goal_unreachable" + label, f"{unreachable} of {args.plans}")
        fig("rss_after_plans_mb", rss_mb(server.pid), ".0f")

        # --- ingest into the big map
        bodies = observation_bodies(scale, n_ingest + args.batch, args.batch, map_steps)
        load("ingest")
        t0 = time.perf_counter()
        client.must("POST", f"/v1/maps/{map_id}/observations", bodies[0])
        fig("ingest_first_batch_s", time.perf_counter() - t0, ".2f")
        batch_s = []
        t0 = time.perf_counter()
        for b in bodies[1:]:
            t1 = time.perf_counter()
            out = client.must("POST", f"/v1/maps/{map_id}/observations", b)
            batch_s.append(time.perf_counter() - t1)
        fig("ingest_obs_per_s", n_ingest / (time.perf_counter() - t0), ".0f")
        fig("ingest_batch_p50_ms", statistics.median(batch_s) * 1000, ".0f")
        say("ingest_map_nodes" + label, out["nodes"])
        # A plan on the new version, so that the worker holds its view, as in service.
        t0 = time.perf_counter()
        client.must("POST", f"/v1/maps/{map_id}/plan", json.dumps(
            {"start": {"sensor": points[0]}, "goal": {"sensor": points[1]}}).encode(),
            ok=(200, 422))
        fig("plan_after_ingest_s", time.perf_counter() - t0, ".2f")
        fig("rss_mb", rss_mb(server.pid), ".0f")
        fig("rss_peak_mb", _status_kb(server.pid, "VmHWM") / 1024, ".0f")

        # --- exports
        load("graphml")
        graphml_s, graphml_peak = [], []
        for _ in range(args.repeats):
            with Peak(server.pid) as peak:
                t0 = time.perf_counter()
                out = client.must("GET", f"/v1/maps/{map_id}/snapshot?format=graphml")
                graphml_s.append(time.perf_counter() - t0)
            graphml_peak.append(peak.mb)
        fig("graphml_s", statistics.median(graphml_s), ".2f")
        say("graphml_s_runs" + label, " ".join(f"{s:.2f}" for s in graphml_s))
        fig("graphml_peak_rss_mb", max(graphml_peak), ".0f")
        say("graphml_mb" + label, f"{len(out) / 2**20:.1f}")
        json_s = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            status, out = client.call("GET", f"/v1/maps/{map_id}/snapshot")  # not parsed here
            json_s.append(time.perf_counter() - t0)
            if status != 200:
                raise RuntimeError(f"JSON export: {status} {out[:300]!r}")
        fig("json_export_s", statistics.median(json_s), ".2f")
        for extra in made:
            client.must("DELETE", f"/v1/maps/{extra}", ok=(204,))
        made.clear()
        client.close()
        load("end")
    finally:
        if made and server.proc is not None:  # the maps of a failed run, on a database kept
            try:
                client = Client(server)
                for extra in made:
                    client.call("DELETE", f"/v1/maps/{extra}")
            except OSError:
                pass
        server.stop()
    return figures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a map of ~10,000 nodes (< 1 minute)")
    ap.add_argument("--scale", type=float, default=None, help="maze scale (default 0.08)")
    ap.add_argument("--steps", type=int, default=None, help="learning steps (default 2,800,000)")
    ap.add_argument("--database-url", default=None, help="default: a temporary SQLite file")
    ap.add_argument("--repeats", type=int, default=3, help="imports, restarts, exports")
    ap.add_argument("--plans", type=int, default=200, help="plans with new goals")
    ap.add_argument("--ingest", type=int, default=None, help="observations to ingest "
                    "(default 100,000; 30,000 with --quick)")
    ap.add_argument("--batch", type=int, default=10_000, help="observations per ingest request")
    ap.add_argument("--cache-dir", type=Path,
                    default=Path(tempfile.gettempdir()) / "tgng-scale")
    ap.add_argument("--rebuild", action="store_true", help="learn the map again")
    ap.add_argument("--baseline", type=Path, default=None, metavar="TREE",
                    help="also measure a server run from this source tree (e.g. `git archive "
                    "REV | tar -x -C TREE`), first, and print each figure's ratio")
    args = ap.parse_args()
    scale = args.scale or (0.25 if args.quick else 0.08)
    steps = args.steps or (600_000 if args.quick else 2_800_000)
    n_ingest = args.ingest or (30_000 if args.quick else 100_000)
    t_start = time.perf_counter()
    say_load("start")
    snap = snapshot(scale, steps, args.cache_dir, rebuild=args.rebuild)
    say("snapshot_mb", f"{len(snap) / 2**20:.1f}")
    runs = [(args.baseline.resolve(), "_before")] if args.baseline else []
    runs.append((ROOT, ""))
    results = []
    for tree, label in runs:
        with tempfile.TemporaryDirectory() as tmp:
            url = args.database_url or f"sqlite:///{tmp}/scale.sqlite"
            results.append(measure(tree, url, snap, scale, n_ingest, args, label))
    if args.baseline:
        before, after = results
        for name, value in after.items():
            if before.get(name):
                say(name + "_after_over_before", f"{value / before[name]:.3f}")
    say("database", "postgresql" if args.database_url else "sqlite")
    say("total_s", f"{time.perf_counter() - t_start:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
