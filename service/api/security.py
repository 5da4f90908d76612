"""ASGI middleware: API keys (401/403), the per-key rate limit (429) and load shedding (503).

Both answer before the request reaches the router, its body or a dependency. A request with a
token whose verdict is cached costs a header lookup, a SHA-256 and a dict lookup: no database
round trip (see :class:`service.domain.auth.Authenticator`).
"""

import ipaddress
from collections.abc import Callable
from typing import Any, TypeVar

from anyio import to_thread
from starlette.types import ASGIApp, Receive, Scope, Send

from service.domain.auth import Authenticator, RateLimiter, required_scope
from service.errors import render
from service.exceptions import DatabaseUnavailable, Overloaded, ServiceError, Unauthorized

T = TypeVar("T")


def is_local(server: tuple[str, int | None] | None) -> bool:
    """Whether a connection arrived on a loopback address. An address that is not an IP (an
    in-process test transport, a Unix socket) counts as local."""
    if server is None:
        return True
    try:
        return ipaddress.ip_address(server[0]).is_loopback
    except ValueError:
        return True


def bearer_token(scope: Scope) -> str | None:
    """The token of an ``Authorization: Bearer`` header; "" for any other Authorization."""
    for name, value in scope["headers"]:
        if name == b"authorization":
            kind, _, token = value.decode("latin-1").partition(" ")
            return token.strip() if kind.lower() == "bearer" else ""
    return None


async def _ask(fn: Callable[..., T], *args: Any) -> T:
    """A key check's database call, in the threadpool; 503 if the database does not answer."""
    try:
        return await to_thread.run_sync(fn, *args)
    except Exception as exc:  # any failure to reach the database (driver errors included)
        raise DatabaseUnavailable(
            f"cannot check the API key: the database is not reachable ({type(exc).__name__})"
        ) from exc


class Authenticate:
    """Refuse requests without the scope their route needs (:func:`required_scope`).

    While no key exists, requests on a loopback connection (or any, with ``insecure``) are
    served without one. The app's :class:`Authenticator` and :class:`RateLimiter` are read from
    ``app.state`` (made at start).
    """

    def __init__(self, app: ASGIApp, insecure: bool = False) -> None:
        self.app = app
        self.insecure = insecure

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        needed = required_scope(scope["method"], scope["path"])
        if needed is not None:
            try:
                await self._check(scope, needed)
            except ServiceError as exc:
                await render(exc)(scope, receive, send)
                return
        await self.app(scope, receive, send)

    async def _check(self, scope: Scope, needed: str) -> None:
        state = scope["app"].state
        auth: Authenticator = state.auth
        limiter: RateLimiter = state.rate_limiter
        token = bearer_token(scope)
        if not token:
            if token is None:  # no Authorization at all: allowed while no key exists, locally
                exist = auth.keys_known_to_exist()
                if exist is None:
                    exist = await _ask(auth.keys_exist)
                    auth.learn_keys_exist(exist)
                if not exist:
                    if self.insecure or is_local(scope.get("server")):
                        return
                    raise Unauthorized(
                        "no API key exists and this connection is not on loopback: create "
                        "one with `tgng keys create` and send it as Authorization: Bearer"
                    )
            auth.check_scope(None, needed, has_token=token == "")
            return
        digest = auth.digest(token)
        hit, key = auth.cached(digest)
        if not hit:
            key = await _ask(auth.lookup, token)
            auth.remember(digest, key)
        auth.check_scope(key, needed, has_token=True)
        assert key is not None
        limiter.take(key.id)


class LoadShed:
    """503 ``overloaded`` (Retry-After) when ``limit`` requests are already in flight here."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit
        self.in_flight = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or self.limit <= 0:
            await self.app(scope, receive, send)
            return
        if self.in_flight >= self.limit:
            exc = Overloaded(f"more than {self.limit} requests in flight in this worker")
            await render(exc)(scope, receive, send)
            return
        self.in_flight += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.in_flight -= 1
