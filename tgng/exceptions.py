"""The library's exceptions: one base class, in the style of networkx's ``NetworkXException``.

Every error the library raises on purpose derives from :class:`TGNGError`, so a caller (the
service, a script) can tell a domain error from a bug with one ``except`` clause. Where an error
is also a ``ValueError`` (bad input) or an ``AttributeError`` (an unfitted estimator, as
scikit-learn's ``NotFittedError`` is), it derives from that too, so ``except ValueError`` keeps
working.
"""

from __future__ import annotations

__all__ = [
    "TGNGError",
    "InvalidParameter",
    "InvalidInput",
    "NotFittedError",
    "InvalidState",
    "NoPath",
    "NodeNotFound",
]


class TGNGError(Exception):
    """Base class of every exception the library raises on purpose."""


class InvalidParameter(TGNGError, ValueError):
    """A parameter (of the learner, the planner, the world) outside its valid range."""


class InvalidInput(TGNGError, ValueError):
    """Readings or motor vectors the learner cannot learn: wrong shape, not finite, too large."""


class NotFittedError(TGNGError, ValueError, AttributeError):
    """A learned attribute was read before :meth:`tgng.learner.TGNG.partial_fit` learned anything.

    Derives from ``ValueError`` and ``AttributeError``, as scikit-learn's ``NotFittedError``
    does (so ``hasattr(model, "nodes_")`` is False on an unfitted learner).
    """


class InvalidState(TGNGError, ValueError):
    """A learner state (:class:`tgng.state.TGNGState`) breaks one of its invariants."""


class NoPath(TGNGError):
    """The goal cannot be reached from the start.

    Attributes
    ----------
    reason : {"map", "constraints"}
        ``"map"`` if the learned map itself has no path (or none whose activation
        stays above the smallest normal float: more than 708 nats), ``"constraints"`` if
        a path exists but the constraints (penalties, avoided nodes, effort) cut
        every one.
    """

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class NodeNotFound(TGNGError, ValueError):
    """A node id that is not in the graph."""
