"""Parsing of a sensor stream (JSON body or NDJSON lines) into arrays, rejecting it whole on any
bad line, with that line's number."""

import math
import re
from dataclasses import dataclass
from itertools import chain, islice
from typing import Any

import numpy as np
import orjson

from service.exceptions import (
    BodyTooLarge,
    InvalidObservation,
    InvalidRequest,
    MalformedJson,
    TooManyObservations,
    UnsupportedMediaType,
)
from service.storage import collector
from tgng.state import MAX_VALUE

NDJSON_TYPES = frozenset({"application/x-ndjson", "application/ndjson", "application/jsonl"})
JSON_TYPES = frozenset({"application/json"})
_OBSERVATION_KEYS = frozenset({"sensor", "motor", "reset", "failed"})
_BATCH_KEYS = frozenset({"observations", "expected_steps"})
# A body is checked against the observation limit before it is parsed, as parsing is what costs
# memory (about 17 bytes of Python objects per byte of compact observations). First its size:
# the bytes an observation may take, generously (at full precision and with both flags, a 2-D
# map's take 39% of this compact, 86% indented by 4).
BODY_BYTES_PER_OBSERVATION = 160
BODY_BYTES_PER_VALUE = 48
# The start of a line that holds something other than whitespace (bytes.strip's whitespace).
_NONBLANK_LINE = re.compile(rb"^[ \t\r\x0b\x0c]*[^ \t\r\n\x0b\x0c]", re.M)


@dataclass(frozen=True)
class ParsedStream:
    """A validated stream: row t is ``sensors[t]``, reached by ``motors[t]``; ``resets[t]`` starts
    an episode, ``failed[t]`` marks a motor that failed. ``motor_missing[t]`` marks rows whose
    motor was null (zeros in ``motors``)."""

    sensors: np.ndarray
    motors: np.ndarray
    resets: np.ndarray
    failed: np.ndarray
    motor_missing: np.ndarray
    expected_steps: int | None
    lines: list[int]

    def __len__(self) -> int:
        return len(self.lines)


#: Bodies of this size or more are parsed with the garbage collector paused (see
#: :mod:`service.storage.collector`).
PAUSE_COLLECTOR_BYTES = 1 << 20


def loads_strict(text: bytes | memoryview | str) -> Any:
    """Strict RFC 8259 JSON (orjson): NaN, Infinity and numbers beyond float64 are errors."""
    if len(text) < PAUSE_COLLECTOR_BYTES:
        return orjson.loads(text)
    with collector.paused:
        return orjson.loads(text)


def load_json(body: bytes, what: str) -> Any:
    """Strict JSON of a whole body, or :class:`MalformedJson` naming ``what``."""
    try:
        return loads_strict(body)
    except (ValueError, UnicodeDecodeError) as exc:
        raise MalformedJson(f"{what} is not valid JSON: {exc}") from exc


def _bad(detail: str, line: int, index: int) -> InvalidObservation:
    return InvalidObservation(detail, line, index)


def _vector(value: Any, dim: int, what: str, line: int, index: int) -> list[float]:
    """A list of ``dim`` finite JSON numbers, as floats."""
    if not isinstance(value, list):
        raise _bad(f"{what} must be an array of {dim} numbers", line, index)
    if len(value) != dim:
        raise _bad(f"{what} has {len(value)} values, the map needs {dim}", line, index)
    out = []
    for x in value:
        if type(x) is not float and type(x) is not int:
            raise _bad(f"{what} holds {x!r}, which is not a number", line, index)
        try:
            f = float(x)
        except OverflowError:
            f = math.inf
        if not math.isfinite(f):
            raise _bad(f"{what} holds a number that is not finite", line, index)
        if abs(f) > MAX_VALUE:
            raise _bad(f"{what} holds {x!r}, beyond {MAX_VALUE:g} in magnitude", line, index)
        out.append(f)
    return out


def max_body_bytes(sensor_dim: int, motor_dim: int, max_observations: int) -> int:
    """The largest body that may hold ``max_observations`` observations of these dimensions."""
    per = BODY_BYTES_PER_OBSERVATION + BODY_BYTES_PER_VALUE * (sensor_dim + motor_dim)
    return 1024 + max_observations * per


# Then how many values it can parse into: a container holds at most its commas plus one values,
# and every container is counted by its opening character, so commas plus twice the containers
# bound the values inside containers, escapes or not (a ',' '[' or '{' within a string counts
# too, and a valid body has none: its only strings are the field names).


def max_structure(sensor_dim: int, motor_dim: int, max_observations: int) -> int:
    """The largest :func:`structure` of a body of ``max_observations`` observations: each an
    object of two arrays and two flags (d + m + 2 commas, one more between observations, 3
    containers), in a batch object with an array and expected_steps."""
    return 5 + max_observations * (sensor_dim + motor_dim + 2 + 2 * 3)


def structure(body: bytes) -> int:
    """Commas plus twice the containers in ``body``: at least the values inside containers."""
    return body.count(b",") + 2 * (body.count(b"[") + body.count(b"{"))


def _more_lines_than(body: bytes, limit: int) -> bool:
    """Whether ``body`` holds more than ``limit`` NDJSON lines that are not blank (found without
    splitting it, and counting no further than ``limit + 1``)."""
    if body.count(b"\n") < limit:  # at most ``limit`` lines, blank ones included
        return False
    return next(islice(_NONBLANK_LINE.finditer(body), limit, None), None) is not None


def parse_stream(
    body: bytes, media: str, *, sensor_dim: int, motor_dim: int, max_observations: int
) -> ParsedStream:
    """Validate a whole request body of media type ``media`` (lowercased, without parameters)
    before anything is learned. The body's size and structure (:func:`structure`), and an
    NDJSON body's line count, are checked against ``max_observations`` before it is parsed."""
    expected_steps: Any = None
    if media in JSON_TYPES or media in NDJSON_TYPES:
        limit = max_body_bytes(sensor_dim, motor_dim, max_observations)
        if len(body) > limit:
            raise BodyTooLarge(len(body), limit)
        if structure(body) > max_structure(sensor_dim, motor_dim, max_observations):
            raise TooManyObservations(None, max_observations)
    if media in JSON_TYPES:
        doc = load_json(body, "the body")
        if not isinstance(doc, dict) or not isinstance(doc.get("observations"), list):
            raise InvalidRequest(
                'the body must be an object {"observations": [...], "expected_steps": N}'
            )
        unknown = set(doc) - _BATCH_KEYS
        if unknown:
            raise InvalidRequest(f"unknown fields: {sorted(unknown)}")
        expected_steps = doc.get("expected_steps")
        items = doc["observations"]
        if len(items) > max_observations:
            raise TooManyObservations(len(items), max_observations)
        numbered = [(i + 1, obj) for i, obj in enumerate(items)]
    elif media in NDJSON_TYPES:
        if _more_lines_than(body, max_observations):
            raise TooManyObservations(max_observations + 1, max_observations)
        numbered = []
        for line_no, raw in enumerate(body.split(b"\n"), start=1):
            if not raw.strip():
                continue
            if len(numbered) >= max_observations:
                raise TooManyObservations(len(numbered) + 1, max_observations)
            try:
                numbered.append((line_no, loads_strict(raw)))
            except (ValueError, UnicodeDecodeError) as exc:
                raise MalformedJson(f"not valid JSON: {exc}", line_no, len(numbered)) from exc
    else:
        raise UnsupportedMediaType(
            f"send application/json or application/x-ndjson, not {media or 'nothing'}"
        )
    if expected_steps is not None and (type(expected_steps) is not int or expected_steps < 0):
        raise InvalidRequest("expected_steps must be a non-negative integer")

    items = [obj for _, obj in numbered]
    arrays = _fast_arrays(items, sensor_dim, motor_dim)
    if arrays is None:  # something is wrong: find the first bad line, with its message
        arrays = _checked_arrays(numbered, sensor_dim, motor_dim)
    sensors, motors, resets, failed, missing = arrays
    # A motor may be null only where there is no previous reading to have moved from.
    bad = np.nonzero(missing & ~resets)[0]
    bad = bad[bad > 0]
    if len(bad):
        t = int(bad[0])
        raise _bad("motor is required unless reset is true", numbered[t][0], t)
    return ParsedStream(
        sensors, motors, resets, failed, missing, expected_steps, [line for line, _ in numbered]
    )


_NUMBER_TYPES = frozenset({int, float})


def _fast_arrays(
    items: list[Any], d: int, m: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The stream's arrays by whole-batch checks (the common, valid case), or None if any check
    fails; :func:`_checked_arrays` then finds the line."""
    n = len(items)
    try:
        if not all(type(o) is dict and o.keys() <= _OBSERVATION_KEYS for o in items):
            return None
        sens = [o["sensor"] for o in items]
        mots = [o.get("motor") for o in items]
        resets = [o.get("reset", False) for o in items]
        failed = [o.get("failed", False) for o in items]
        if not all(type(r) is bool for r in chain(resets, failed)):
            return None
        if not all(type(x) is list and len(x) == d for x in sens):
            return None
        present = [x for x in mots if x is not None]
        if not all(type(x) is list and len(x) == m for x in present):
            return None
        flat_s = list(chain.from_iterable(sens))
        flat_m = list(chain.from_iterable(present))
        if not (set(map(type, flat_s)) | set(map(type, flat_m))) <= _NUMBER_TYPES:
            return None
        sensors = np.array(flat_s, dtype=np.float64).reshape(n, d)
        given = np.array(flat_m, dtype=np.float64).reshape(len(present), m)
    except (KeyError, OverflowError):
        return None
    # False for NaN and infinity too.
    if not ((np.abs(sensors) <= MAX_VALUE).all() and (np.abs(given) <= MAX_VALUE).all()):
        return None
    missing = np.fromiter((x is None for x in mots), dtype=bool, count=n)
    motors = np.zeros((n, m))
    motors[~missing] = given
    return sensors, motors, np.array(resets, dtype=bool), np.array(failed, dtype=bool), missing


def _checked_arrays(
    numbered: list[tuple[int, Any]], d: int, m: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The stream's arrays, checked one observation at a time (raises on the first bad line)."""
    n = len(numbered)
    sensors = np.empty((n, d), dtype=np.float64)
    motors = np.zeros((n, m), dtype=np.float64)
    resets = np.zeros(n, dtype=bool)
    failed = np.zeros(n, dtype=bool)
    missing = np.zeros(n, dtype=bool)
    for t, (line, obj) in enumerate(numbered):
        if not isinstance(obj, dict):
            raise _bad("an observation must be a JSON object", line, t)
        unknown = set(obj) - _OBSERVATION_KEYS
        if unknown:
            raise _bad(f"unknown fields {sorted(unknown)}", line, t)
        if "sensor" not in obj:
            raise _bad("sensor is required", line, t)
        sensors[t] = _vector(obj["sensor"], d, "sensor", line, t)
        resets[t] = _flag(obj, "reset", line, t)
        failed[t] = _flag(obj, "failed", line, t)
        motor = obj.get("motor")
        if motor is None:
            missing[t] = True
        else:
            motors[t] = _vector(motor, m, "motor", line, t)
    return sensors, motors, resets, failed, missing


def _flag(obj: dict[str, Any], name: str, line: int, t: int) -> bool:
    """The boolean field ``name`` of an observation (False when absent)."""
    value = obj.get(name, False)
    if type(value) is not bool:
        raise _bad(f"{name} must be true or false", line, t)
    return value
