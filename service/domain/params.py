"""The TGNG parameters as a pydantic model, derived from the learner's own signature and docstring
(so names, defaults and descriptions are written once, in tgng.learner)."""

import inspect
import re
import typing
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model

from tgng.learner import TGNG
from tgng.state import learned_params


def _descriptions(doc: str) -> dict[str, str]:
    """Parameter descriptions from a numpydoc ``Parameters`` section, as plain text."""
    section = re.search(r"Parameters\n\s*-+\n(.*?)\n\s*\n\s*[A-Z][a-z]+\n\s*-+\n", doc, re.S)
    out: dict[str, str] = {}
    if section is None:
        return out
    for match in re.finditer(r"^(\w+) : (.*)\n((?:    .*\n?|[ ]*\n)*)", section.group(1), re.M):
        name, kind, body = match.groups()
        text = " ".join(body.split())
        # reST roles (:math:, :func:, ...) to their text, a leading `~` dropped
        text = re.sub(r":\w+:`~?([^`]*)`", r"\1", text).replace("``", "")
        out[name] = f"({kind.strip()}) {text}"
    return out


def _build() -> type[BaseModel]:
    """One optional field per keyword-only parameter of ``TGNG.__init__``."""
    hints = typing.get_type_hints(TGNG.__init__)
    docs = _descriptions(inspect.getdoc(TGNG) or "")
    fields: dict[str, Any] = {}
    for name, p in inspect.signature(TGNG.__init__).parameters.items():
        if p.kind is not inspect.Parameter.KEYWORD_ONLY:
            continue
        fields[name] = (hints.get(name, Any), Field(p.default, description=docs.get(name)))
    return create_model(
        "TGNGParams",
        __config__=ConfigDict(extra="forbid", strict=True),
        __doc__="Parameters of the TGNG learner; every field is optional (defaults shown).",
        **fields,
    )


if TYPE_CHECKING:
    # The fields exist only at run time; to a type checker this is the model class it is.
    class TGNGParams(BaseModel):
        """Parameters of the TGNG learner (built by :func:`_build`)."""
else:
    TGNGParams = _build()


def check_params(params: dict[str, Any], sensor_dim: int, motor_dim: int) -> None:
    """Raise ValueError (the learner's own message) if the learner rejects these parameters."""
    TGNG(**params).partial_fit(np.zeros((0, sensor_dim)), np.zeros((0, motor_dim)))


def learned_with(stored: Mapping[str, Any]) -> dict[str, Any]:
    """Every learner parameter of a stored map as it learns (``TGNG.from_state``): those it
    names, ABSENT_PARAMS' value of their time for those it predates, else the default."""
    return TGNG(**learned_params(stored)).get_params()
