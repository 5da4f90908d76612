"""The one table of problems: every domain error is in it, and answers as documented."""

import json

import pytest

import service.exceptions
from service.errors import PROBLEMS, problem_of, render
from service.exceptions import (
    InvalidObservation,
    MalformedJson,
    MapNotFound,
    ServiceError,
    StepsMismatch,
)
from tgng.exceptions import NoPath, TGNGError


def _subclasses(cls: type) -> set[type]:
    out = set()
    for sub in cls.__subclasses__():
        out |= {sub, *_subclasses(sub)}
    return out


def test_every_service_error_has_a_problem() -> None:
    defined = {
        obj
        for obj in vars(service.exceptions).values()
        if isinstance(obj, type) and issubclass(obj, ServiceError) and obj is not ServiceError
    }
    assert defined <= _subclasses(ServiceError)
    assert defined - set(PROBLEMS) == set()
    assert issubclass(ServiceError, TGNGError)


def test_titles_are_the_codes_in_words() -> None:
    """The titles clients have seen: the code with spaces, capitalised."""
    for problem in PROBLEMS.values():
        assert problem.title == problem.code.replace("_", " ").capitalize()


@pytest.mark.parametrize(
    ("exc", "body"),
    [
        (
            MapNotFound(42),
            {
                "type": "urn:tgng:problem:map_not_found",
                "title": "Map not found",
                "status": 404,
                "detail": "no map with id 42",
                "code": "map_not_found",
                "map_id": 42,
            },
        ),
        (
            StepsMismatch(9, 17, 3),
            {
                "type": "urn:tgng:problem:steps_mismatch",
                "title": "Steps mismatch",
                "status": 409,
                "detail": "expected_steps is 9 but the map has learned 17 steps",
                "code": "steps_mismatch",
                "current_steps": 17,
                "version": 3,
            },
        ),
        (
            InvalidObservation("sensor holds 'x', which is not a number", 2, 1),
            {
                "type": "urn:tgng:problem:invalid_observation",
                "title": "Invalid observation",
                "status": 422,
                "detail": "line 2: sensor holds 'x', which is not a number",
                "code": "invalid_observation",
                "line": 2,
                "index": 1,
            },
        ),
        (
            MalformedJson("the body is not valid JSON: x"),
            {
                "type": "urn:tgng:problem:malformed_json",
                "title": "Malformed json",
                "status": 400,
                "detail": "the body is not valid JSON: x",
                "code": "malformed_json",
            },
        ),
        (
            NoPath("the constraints cut node 3 off from node 0", "constraints"),
            {
                "type": "urn:tgng:problem:unreachable",
                "title": "Unreachable",
                "status": 422,
                "detail": "the constraints cut node 3 off from node 0",
                "code": "unreachable",
                "reason": "constraints",
            },
        ),
    ],
)
def test_render_is_byte_for_byte_the_documented_problem(exc: Exception, body: dict) -> None:
    response = render(exc)
    assert response.status_code == body["status"]
    assert response.media_type == "application/problem+json"
    assert response.body == json.dumps(body, separators=(",", ":")).encode()


def test_a_subclass_answers_as_its_listed_class() -> None:
    class Gone(MapNotFound):
        pass

    assert problem_of(Gone(1)) is PROBLEMS[MapNotFound]
    assert problem_of(ValueError("not a domain error")) is None
