"""The page at / in a real browser: headless Chromium (Debian's, /usr/bin/chromium) driven by
Playwright against a live server. It selects a learned map, clicks a start and a goal, and the
path it draws must be /plan's; it redraws when the map grows, shows the API's problems, and
works with an API key.

Playwright rather than Selenium: one PyPI wheel that carries its own driver (no chromedriver of
a matching version to find), it drives the system's Chromium by ``executable_path`` (no browser
download), and it waits for the page's asynchronous redraws by itself.

No browser: the tests skip saying why, or fail with TGNG_TEST_REQUIRE_BROWSER=1. The screenshots
go to TGNG_TEST_OUTPUT (default tests/output/, not in git), for CI to keep.
"""

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy.orm import Session
from svc_helpers import as_observations, new_map, walk

from service.config import Settings
from service.storage import db, keys

CHROMIUM = os.environ.get("TGNG_TEST_CHROMIUM", "/usr/bin/chromium")
OUTPUT = Path(os.environ.get("TGNG_TEST_OUTPUT", Path(__file__).parents[1] / "output"))
TIMEOUT_MS = 10_000

# The page sees only HTTP: one backend is enough (and halves the browser time).
pytestmark = pytest.mark.parametrize("backend", ["sqlite"])


def _no_browser(reason: str) -> None:
    message = f"NO BROWSER, the web page is not tested: {reason}"
    if os.environ.get("TGNG_TEST_REQUIRE_BROWSER") == "1":
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Headless Chromium, shared by the module's tests."""
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError:
        _no_browser("the Python package playwright is missing (pip install -e '.[test]')")
    path = CHROMIUM if os.path.isabs(CHROMIUM) else shutil.which(CHROMIUM)
    if not path or not os.access(path, os.X_OK):
        _no_browser(f"{CHROMIUM} not found (apt-get install chromium, or TGNG_TEST_CHROMIUM)")
    with sync_playwright() as p:
        try:
            chromium = p.chromium.launch(executable_path=path, headless=True)
        except Error as exc:
            _no_browser(f"{path} does not start: {exc}")
        yield chromium
        chromium.close()


@pytest.fixture
def settings(empty_database_url: str) -> Settings:
    """A database of the test's own (a key made here must not reach the other tests)."""
    return Settings(database_url=empty_database_url, auth_cache_ttl_s=0.2)


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    """A fresh tab (its own sessionStorage)."""
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    tab = context.new_page()
    tab.set_default_timeout(TIMEOUT_MS)
    yield tab
    context.close()


def _screenshot(page: Any, name: str) -> None:
    OUTPUT.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(OUTPUT / name), full_page=True)


def _ingest(http: httpx.Client, map_id: int, stream: dict[str, Any], **headers: str) -> int:
    """Learn a stream; the map's new version."""
    r = http.post(
        f"/v1/maps/{map_id}/observations",
        json={"observations": as_observations(stream)},
        headers=headers,
    )
    assert r.status_code == 200, r.text
    return int(r.json()["version"])


def _click_node(page: Any, node: int) -> None:
    """Click the drawn centre of a node."""
    box = page.locator(f'#map-svg circle.node[data-node="{node}"]').bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)


def _drawn_path(page: Any) -> tuple[list[int], list[list[float]]]:
    """The nodes and (x, y) points of the drawn plan."""
    path = page.locator("#plan-path")
    nodes = [int(n) for n in path.get_attribute("data-nodes").split(",")]
    points = [[float(v) for v in p.split(",")] for p in path.get_attribute("points").split()]
    return nodes, [[x, -y] for x, y in points]  # the SVG's y runs down


def _plan(http: httpx.Client, map_id: int, start: int, goal: int, **constraints: Any) -> Any:
    body = {"start": {"node": start}, "goal": {"node": goal}, "constraints": constraints}
    return http.post(f"/v1/maps/{map_id}/plan", json=body)


def test_page_plans_what_plan_plans_and_follows_growth(page: Any, live_url: str) -> None:
    with httpx.Client(base_url=live_url, timeout=30) as http:
        new_map(http, "other")
        map_id = new_map(http, "lattice")
        version = _ingest(http, map_id, walk(3000, seed=3))
        nodes = http.get(f"/v1/maps/{map_id}/snapshot").json()["nodes"]
        by_sum = sorted(range(len(nodes)), key=lambda i: sum(nodes[i]["prototype"]))
        start, goal = by_sum[0], by_sum[-1]  # opposite corners of the lattice

        page.goto(live_url + "/")
        row = page.locator(f'#maps tr[data-map-id="{map_id}"]')
        row.wait_for()
        record = http.get(f"/v1/maps/{map_id}").json()
        counts = [record[k] for k in ("id", "name", "nodes", "edges", "steps", "version")]
        assert row.locator("td").all_inner_texts() == [f"{c:,}" if c != "lattice" else c
                                                       for c in counts]
        assert record["nodes"] == len(nodes) and record["version"] == version
        row.click()
        page.wait_for_selector(f'#map-svg[data-version="{version}"]')
        assert page.locator("#map-svg circle.node").count() == len(nodes)

        _click_node(page, start)
        assert page.locator("#start-node").inner_text() == str(start)
        _click_node(page, goal)
        page.wait_for_selector("#plan-path")
        expected = _plan(http, map_id, start, goal).json()
        drawn, points = _drawn_path(page)
        assert drawn == expected["nodes"] and drawn[0] == start and drawn[-1] == goal
        assert points == expected["prototypes"]
        summary = page.locator("#plan-summary").inner_text()
        assert f"cost {expected['cost']:.3f}" in summary
        assert f"length {expected['length']:.2f}" in summary
        assert page.locator("#error").is_hidden()

        # The reachable set from the start within a cost: /reachable's nodes, drawn.
        page.fill("#reachable-cost", "0.5")
        page.locator("#reachable-on").check()
        # (a longer wait: the first query of a fresh server may compile its kernel)
        page.wait_for_selector("#reachable-layer[data-nodes]", state="attached", timeout=30_000)
        body = {"start": {"node": start}, "max_cost": 0.5, "constraints": {}}
        reach = http.post(f"/v1/maps/{map_id}/reachable", json=body).json()
        assert 1 < len(reach["nodes"]) < len(nodes)
        layer = page.locator("#reachable-layer")
        assert layer.get_attribute("data-nodes") == ",".join(map(str, reach["nodes"]))
        assert layer.locator("circle.reach").count() == len(reach["nodes"])
        summary = page.locator("#reachable-summary").inner_text()
        assert summary == f"{len(reach['nodes'])} nodes within cost 0.5"

        # A direction penalty: the page asks again and draws the new answer.
        page.locator('input.penalty[value="+x"]').check()
        penalised = _plan(http, map_id, start, goal, direction_penalties={"+x": 0.5}).json()
        assert penalised["nodes"] != expected["nodes"]  # so the page must have sent it
        expected = penalised
        page.wait_for_function(
            "nodes => document.querySelector('#plan-path')?.dataset.nodes === nodes",
            arg=",".join(map(str, expected["nodes"])),
        )

        # Shift-click: a region around the path's middle node is avoided.
        middle = expected["nodes"][len(expected["nodes"]) // 2]
        box = page.locator(f'#map-svg circle.node[data-node="{middle}"]').bounding_box()
        page.keyboard.down("Shift")
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.keyboard.up("Shift")
        circle = page.locator("#map-svg circle.region")
        center = [float(circle.get_attribute("cx")), -float(circle.get_attribute("cy"))]
        region = {"center": center, "radius": float(circle.get_attribute("r"))}
        answer = _plan(
            http, map_id, start, goal, direction_penalties={"+x": 0.5}, avoid_regions=[region]
        )
        if answer.status_code == 200:
            page.wait_for_function(
                "nodes => document.querySelector('#plan-path')?.dataset.nodes === nodes",
                arg=",".join(map(str, answer.json()["nodes"])),
            )
            assert middle not in _drawn_path(page)[0]
        else:  # cut off: the page says so, with the API's problem
            assert answer.json()["code"] == "unreachable"
            page.wait_for_selector("#error:has-text('unreachable')")
        _screenshot(page, "web-plan.png")

        # The map grows: the page redraws it by itself, with the new version and nodes.
        grown = _ingest(http, map_id, walk(1500, seed=4, start=(4.0, 0.0)))
        page.wait_for_selector(f'#map-svg[data-version="{grown}"]')
        total = http.get(f"/v1/maps/{map_id}").json()["nodes"]
        assert total > len(nodes)
        assert page.locator("#map-svg circle.node").count() == total
        assert row.locator("td").nth(5).inner_text() == str(grown)
        _screenshot(page, "web-grown.png")

        # A value the API refuses: its problem is shown, and the stale path is not drawn.
        page.fill("#penalty", "2")
        page.locator("#penalty").dispatch_event("change")
        page.wait_for_selector("#error:has-text('invalid_request')")
        assert "direction_penalties" in page.locator("#error").inner_text()
        assert page.locator("#plan-path").count() == 0


def test_page_and_assets_are_public_and_outside_the_spec(
    live_url: str, settings: Settings
) -> None:
    with httpx.Client(base_url=live_url, timeout=30) as http:
        _make_key(settings, "read")
        assert http.get("/v1/maps").status_code == 401
        for path, media in [("/", "text/html"), ("/web/app.js", "text/javascript"),
                            ("/web/style.css", "text/css")]:
            r = http.get(path)
            assert r.status_code == 200 and r.headers["content-type"].startswith(media)
            assert "script-src 'self'" in r.headers["content-security-policy"]
        assert 'src="web/app.js"' in http.get("/").text
        assert http.get("/web/nothing.js").status_code == 404
        paths = http.get("/openapi.json").json()["paths"]
        assert not [p for p in paths if not p.startswith(("/v1/", "/health"))]


def _make_key(settings: Settings, scope: str) -> str:
    engine = db.make_engine(settings, pool_size=1)
    try:
        with Session(engine) as session:
            _, token = keys.create_key(session, "web", scope)
            session.commit()
            return token
    finally:
        engine.dispose()


def test_page_shows_problems_and_sends_the_key(
    page: Any, live_url: str, settings: Settings
) -> None:
    with httpx.Client(base_url=live_url, timeout=30) as http:
        map_id = new_map(http, "keyed")
        _ingest(http, map_id, walk(400))
    token = _make_key(settings, "read")

    page.goto(live_url + "/")  # public, as its assets; the API behind it is not
    page.wait_for_selector("#error:has-text('unauthorized')")
    assert "enter an API key" in page.locator("#error").inner_text()
    assert page.locator("#maps tbody tr").count() == 0
    _screenshot(page, "web-no-key.png")

    page.fill("#api-key", token)
    page.click("#key-save")
    page.locator(f'#maps tr[data-map-id="{map_id}"]').click()
    page.wait_for_selector("#map-svg[data-version]")
    assert page.locator("#error").is_hidden()
    assert page.evaluate("sessionStorage.getItem('tgng.apiKey')") == token
    assert page.evaluate("localStorage.length") == 0

    # A key the service does not know is refused by the API, and the page shows that.
    page.fill("#api-key", "tgng_not_a_key")
    page.click("#key-save")
    page.wait_for_selector("#error:has-text('unauthorized')")
