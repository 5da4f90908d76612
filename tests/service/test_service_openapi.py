"""The committed OpenAPI document is what the app serves; operationIds are stable."""

import json
import re
from pathlib import Path

from fastapi.testclient import TestClient

from service.openapi import OPENAPI_PATH, render

EXPECTED_OPERATIONS = {
    "health",
    "read_status",
    "create_map",
    "list_maps",
    "read_map",
    "delete_map",
    "ingest_observations",
    "locate",
    "plan",
    "act",
    "table",
    "reachable",
    "render_map",
    "read_snapshot",
    "import_map",
}


def test_committed_spec_matches_the_app(client: TestClient) -> None:
    served = client.get("/openapi.json").json()
    committed = json.loads(Path(OPENAPI_PATH).read_text())
    assert committed == served, "run `python -m service.openapi` and commit openapi/openapi.json"
    assert Path(OPENAPI_PATH).read_text() == render()


def test_operation_ids_are_route_names(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    ids = [op["operationId"] for path in spec["paths"].values() for op in path.values()]
    assert len(ids) == len(set(ids))
    assert set(ids) == EXPECTED_OPERATIONS
    schemas = spec["components"]["schemas"]
    assert {"Observation", "ObservationBatch", "TGNGParams", "PlanRequest"} <= set(schemas)
    params = schemas["TGNGParams"]["properties"]
    assert params["theta"]["default"] == "auto" and params["theta"]["description"]


def test_learner_parameter_descriptions_are_plain_text(client: TestClient) -> None:
    params = client.get("/openapi.json").json()["components"]["schemas"]["TGNGParams"]
    texts = [p["description"] for p in params["properties"].values()]
    assert all(texts) and not any(re.search(r":\w+:`|``", t) for t in texts)
    # the roles' text stays: "(tgng.controller.control_motor)" in confidence's
    assert "(tgng.controller.control_motor)" in params["properties"]["confidence"]["description"]
