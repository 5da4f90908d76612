"""Fuzzing from the checked-in spec (schemathesis): every operation of openapi/openapi.json gets
generated requests, valid and invalid, against a live server on each backend.

Each answer must not be a server error (5xx), its status code must be one the spec documents
for the operation, its content type one the spec lists for that status, and its body must
match the response schema. The server runs on loopback with no API key made, so it serves
every request (docs/security.md); it holds a map with a learned graph (id 1) and an empty one
(id 2), the ids generated integers hit most often.

The default run makes ``SHORT_EXAMPLES`` random cases per operation (about 150 per backend);
``TGNG_LONG_TESTS=1`` makes ``LONG_EXAMPLES`` and adds schemathesis's coverage phase, which
derives about 100 more per operation from the schemas' bounds, types and required fields (both
phases together, about 2,800 per backend; docs/reliability.md).
"""

import json
import os
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import schemathesis
from conftest import LiveServer, fresh_database
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from svc_helpers import as_observations, new_map, walk

from service.config import Settings
from service.main import create_app
from service.openapi import OPENAPI_PATH

LONG = os.environ.get("TGNG_LONG_TESTS", "") not in ("", "0")
SHORT_EXAMPLES, LONG_EXAMPLES = 10, 90
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]

schema = schemathesis.openapi.from_path(OPENAPI_PATH)
schema.config.phases.coverage.enabled = LONG
CASES: Counter[str] = Counter()  # cases sent, per backend


@pytest.fixture(scope="module")
def fuzz_url(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A live server on a database of its own, holding maps 1 (learned) and 2 (empty)."""
    for url in fresh_database(backend, tmp_path_factory):
        settings = Settings(database_url=url, max_observations=500, max_body_bytes=256 * 1024)
        with LiveServer(create_app(settings)) as base, httpx.Client(base_url=base) as c:
            learned, empty = new_map(c, "fuzz"), new_map(c, "empty")
            assert (learned, empty) == (1, 2)
            obs = {"observations": as_observations(walk(300, seed=3))}
            assert c.post(f"/v1/maps/{learned}/observations", json=obs).status_code == 200
            yield base
    print(f"\n{backend}: {CASES[backend]} cases sent")


@pytest.mark.long
@schema.parametrize()
@settings(
    max_examples=LONG_EXAMPLES if LONG else SHORT_EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=list(HealthCheck),
)
def test_the_spec_holds_for_generated_requests(
    case: schemathesis.Case, fuzz_url: str, backend: str
) -> None:
    CASES[backend] += 1
    response = case.call(base_url=fuzz_url, timeout=60)
    case.validate_response(response, checks=CHECKS)


def test_the_spec_documents_the_404_and_400_every_route_can_answer(fuzz_url: str) -> None:
    # Regressions of what the fuzzing found: a route on an unknown map answered an
    # undocumented 404, a body that is not JSON an undocumented 400, and errors came as
    # application/problem+json where the spec said application/json or nothing.
    spec = json.loads(Path(OPENAPI_PATH).read_text())
    tried = 0
    with httpx.Client(base_url=fuzz_url, timeout=60) as c:
        own = new_map(c, "own")  # the fuzzing may have deleted maps 1 and 2
        for path, operations in spec["paths"].items():
            for method, operation in operations.items():
                url = path.replace("{map_id}", "2147483647")
                answers = []
                if "{map_id}" in path:
                    answers.append(("404", c.request(method, url, json={})))
                if "requestBody" in operation:
                    answers.append(("400", c.request(
                        method, path.replace("{map_id}", str(own)), content=b"\x00",
                        headers={"content-type": "application/json"})))
                for status, r in answers:
                    assert str(r.status_code) == status, (method, path, r.text)
                    assert r.headers["content-type"] == "application/problem+json"
                    documented = operation["responses"][status]["content"]
                    assert list(documented) == ["application/problem+json"]
                    tried += 1
    assert tried >= 18  # 10 routes on one map, 8 that take a body
