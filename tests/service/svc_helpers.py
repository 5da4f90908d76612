"""Helpers for the service tests: small synthetic streams, map creation, problem checks."""

from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np
from fastapi.testclient import TestClient

from service.config import Settings
from service.main import create_app


def walk(n: int, *, seed: int = 0, start: tuple[float, float] = (0.0, 0.0)) -> dict[str, Any]:
    """A random walk on a lattice of step 0.5 inside start + [0, 4]^2: sensors, motors, resets."""
    rng = np.random.default_rng(seed)
    moves = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]])
    pos = np.array(start, dtype=float)
    sensors, motors = [pos.copy()], [np.zeros(2)]
    for _ in range(n - 1):
        while True:
            mv = moves[rng.integers(4)]
            nxt = pos + mv
            if np.all((nxt >= start) & (nxt <= np.add(start, 4))):
                break
        pos = nxt
        sensors.append(pos.copy())
        motors.append(mv.copy())
    resets = np.zeros(n, dtype=bool)
    resets[0] = True
    return {"sensors": np.array(sensors), "motors": np.array(motors), "resets": resets}


def as_observations(stream: dict[str, Any], lo: int = 0, hi: int | None = None) -> list[dict]:
    """The JSON observations of rows lo:hi of a stream."""
    hi = len(stream["sensors"]) if hi is None else hi
    return [
        {
            "sensor": stream["sensors"][t].tolist(),
            "motor": None if stream["resets"][t] else stream["motors"][t].tolist(),
            "reset": bool(stream["resets"][t]),
        }
        for t in range(lo, hi)
    ]


def episode_batches(n_batches: int, size: int, first_seed: int) -> list[list[dict]]:
    """Independent episodes (each starts with a reset), so any order is a valid stream."""
    return [as_observations(walk(size, seed=first_seed + i)) for i in range(n_batches)]


def concatenated(batches: list[list[dict]]) -> dict:
    """The arrays of batches concatenated."""
    flat = [o for b in batches for o in b]
    return {
        "sensors": np.array([o["sensor"] for o in flat]),
        "motors": np.array([o["motor"] or [0.0, 0.0] for o in flat]),
        "resets": np.array([o["reset"] for o in flat]),
    }


def new_map(client: Any, name: str = "m", sensor_dim: int = 2, **params: Any) -> int:
    """Create a map and return its id."""
    body: dict[str, Any] = {"name": name, "sensor_dim": sensor_dim}
    if params:
        body["params"] = params
    r = client.post("/v1/maps", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def assert_problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    """The response is an RFC 9457 problem with this status and code."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["status"] == status and body["code"] == code, body
    assert body["title"] and body["detail"] and body["type"].endswith(code)
    return body


def library_snapshot(name: str, stream: dict[str, Any], *chunks: int, **params: Any) -> dict:
    """The JSON snapshot the service should hold after learning ``stream`` (in ``chunks``)."""
    from service.storage.export import to_node_link
    from tgng.learner import TGNG

    model = TGNG(**params)
    bounds = [0, *chunks, len(stream["sensors"])]
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        model.partial_fit(
            stream["sensors"][lo:hi], stream["motors"][lo:hi], resets=stream["resets"][lo:hi]
        )
    state = model.get_state()
    return to_node_link(name, state)


def ndjson(observations: list[dict]) -> bytes:
    """Observations one per line."""
    import json

    return b"".join(json.dumps(o).encode() + b"\n" for o in observations)


def app_clients(settings: Settings) -> Iterator[Callable[..., TestClient]]:
    """A maker of started apps (each a 'worker' with its own caches) on ``settings``, with
    overrides per app; every app it started is shut down afterwards (use with ``yield from``)."""
    clients: list[TestClient] = []

    def make(**overrides: Any) -> TestClient:
        client = TestClient(create_app(settings.model_copy(update=overrides)))
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)
