"""The per-version map view's cache of goal activations: once per key, even under concurrency."""

import threading
import time

import pytest

from service.domain.views import PLAN_CACHE_BYTES, MapView, plan_cache_entries


def _view(cache_size: int = 4) -> MapView:
    """A view whose graph the cache never reads."""
    return MapView(1, 1, 2, 2, graph=None, tree=None, cache_size=cache_size)  # type: ignore[arg-type]


def _ask_together(view: MapView, key: object, compute, n: int = 8) -> list[object]:
    """``view.cached(key, compute)`` from ``n`` threads released at once; their answers."""
    start = threading.Barrier(n)
    answers: list[object] = [None] * n

    def ask(i: int) -> None:
        start.wait()
        try:
            answers[i] = view.cached(key, compute)
        except Exception as exc:  # the test looks at what each thread got
            answers[i] = exc

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    return answers


def test_concurrent_askers_compute_once() -> None:
    view, calls = _view(), []

    def compute() -> object:
        calls.append(threading.get_ident())
        time.sleep(0.05)  # long enough for every other thread to ask meanwhile
        return object()

    answers = _ask_together(view, "goal", compute)
    assert len(calls) == 1
    assert all(a is answers[0] for a in answers)
    assert view.has("goal")
    assert view.cached("goal", compute) is answers[0] and len(calls) == 1


def test_a_key_being_computed_is_not_yet_cached() -> None:
    view, started, release = _view(), threading.Event(), threading.Event()

    def compute() -> str:
        started.set()
        release.wait(30)
        return "field"

    owner = threading.Thread(target=view.cached, args=("goal", compute))
    owner.start()
    assert started.wait(30)
    assert not view.has("goal")  # the event loop must not wait for it
    release.set()
    owner.join(30)
    assert view.has("goal")


def test_a_failed_compute_reaches_every_asker_and_is_not_cached() -> None:
    view, calls = _view(), []

    def failing() -> object:
        calls.append(1)
        time.sleep(0.05)
        raise RuntimeError("no field")

    answers = _ask_together(view, "goal", failing)
    assert len(calls) == 1
    assert all(isinstance(a, RuntimeError) for a in answers)
    assert not view.has("goal")
    assert view.cached("goal", lambda: "field") == "field"


def test_least_recently_used_keys_go_first() -> None:
    view = _view(cache_size=2)
    for key in ("a", "b"):
        view.cached(key, lambda k=key: k)
    view.cached("a", pytest.fail)  # a hit: "a" becomes the most recent
    view.cached("c", lambda: "c")
    assert (view.has("a"), view.has("b"), view.has("c")) == (True, False, True)


def test_cache_of_a_large_map_is_bounded_in_bytes():
    # A goal field takes ~104 bytes per node: a large map's view keeps fewer than the setting.
    assert plan_cache_entries(256, 1_000) == 256
    assert plan_cache_entries(256, 96_000) == PLAN_CACHE_BYTES // (96_000 * 104) == 26
    assert plan_cache_entries(256, 10**8) == 1
    assert plan_cache_entries(0, 96_000) == 0
