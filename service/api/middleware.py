"""ASGI middleware that refuses request bodies above the configured size with a 413, and
bodies that stop arriving with a 408; it inflates ``Content-Encoding: gzip`` bodies as they
arrive, within a limit of their own."""

import zlib

import anyio
from anyio.lowlevel import checkpoint
from fastapi import status
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import render
from service.exceptions import (
    BodyInflatesTooLarge,
    BodyTooLarge,
    InvalidContentEncoding,
    InvalidContentLength,
    UnsupportedContentEncoding,
)

#: The most inflated bytes passed on in one message: a gzip bomb is inflated this much at a
#: time, and refused as soon as the total passes the limit.
INFLATE_PIECE = 256 * 1024
_GZIP = frozenset({"gzip", "x-gzip"})


def content_coding(scope: Scope) -> str | None:
    """The request body's content coding: "" for none (or identity), "gzip", or None for any
    other (or several)."""
    value = b",".join(v for k, v in scope["headers"] if k == b"content-encoding")
    codings = [c.strip().lower() for c in value.decode("latin-1").split(",")]
    codings = [c for c in codings if c and c != "identity"]
    if not codings:
        return ""
    if len(codings) == 1 and codings[0] in _GZIP:
        return "gzip"
    return None


class GzipInflater:
    """Inflates a gzip stream (one member or several, RFC 1952) piece by piece: at most
    ``max_length`` bytes per call, so memory never holds more than what was asked for."""

    def __init__(self) -> None:
        self._inflater = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
        self._input = b""
        self._full = False  # the last call filled its max_length: zlib may hold more output
        self.fed = False

    @property
    def has_input(self) -> bool:
        """Whether :meth:`inflate` has more to give before it needs more input."""
        return bool(self._input) or self._full

    def feed(self, data: bytes) -> None:
        """Add compressed bytes (after :meth:`inflate` has taken the previous ones)."""
        self._input += data
        self.fed = self.fed or bool(data)

    def inflate(self, max_length: int) -> bytes:
        """Up to ``max_length`` inflated bytes; raises :class:`InvalidContentEncoding`."""
        try:
            if self._inflater.eof:  # a member ended and more bytes follow: the next member
                self._inflater = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
            out = self._inflater.decompress(self._input, max_length)
        except zlib.error as exc:
            raise InvalidContentEncoding(f"the body is not a valid gzip stream: {exc}") from None
        d = self._inflater
        self._input = d.unused_data if d.eof else d.unconsumed_tail
        self._full = len(out) == max_length
        return out

    def finish(self) -> None:
        """Raise :class:`InvalidContentEncoding` unless the stream ended where a member ends."""
        if self.fed and not self._inflater.eof:
            raise InvalidContentEncoding("the gzip stream of the body is truncated")


class BodySizeLimit:
    """413 when Content-Length says too much, or when the streamed body grows past the limit;
    408 (and the connection closed) when the next part of the body does not arrive within
    ``timeout_s`` seconds, as a client that sends less than its Content-Length would otherwise
    hold its request, and its connection, forever.

    Both are raised as ``HTTPException`` from the body's ``receive``: FastAPI passes those on
    when it reads a body parameter (any other exception there becomes a 400).
    """

    def __init__(
        self,
        app: ASGIApp,
        max_bytes: int,
        timeout_s: float = 10.0,
        max_inflated_bytes: int | None = None,
        inflated_paths: frozenset[str] = frozenset(),
    ) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s
        self.max_inflated_bytes = max_bytes if max_inflated_bytes is None else max_inflated_bytes
        # The POST paths whose gzip bodies may inflate to max_inflated_bytes; others: max_bytes.
        self.inflated_paths = inflated_paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        coding = content_coding(scope)
        if coding is None:
            exc = UnsupportedContentEncoding("send the body as is, or as Content-Encoding: gzip")
            await render(exc)(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None:
            try:
                size = int(declared)
            except ValueError:
                size = -1
            if size < 0:
                await render(InvalidContentLength())(scope, receive, send)
                return
            if size > self.max_bytes:
                await render(BodyTooLarge(size, self.max_bytes))(scope, receive, send)
                return
        received = 0
        complete = timed_out = False

        async def limited() -> Message:
            nonlocal received, complete, timed_out
            if complete:  # past the body, receive() waits for the disconnect: no deadline
                return await receive()
            try:
                with anyio.fail_after(self.timeout_s):
                    message = await receive()
            except TimeoutError:
                timed_out = True
                raise HTTPException(
                    status.HTTP_408_REQUEST_TIMEOUT,
                    f"no part of the request body arrived for {self.timeout_s:g} s",
                ) from None
            if message["type"] != "http.request" or not message.get("more_body", False):
                complete = True
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise HTTPException(
                        status.HTTP_413_CONTENT_TOO_LARGE,
                        f"the body exceeds {self.max_bytes} bytes",
                    )
            return message

        async def closing(message: Message) -> None:
            # The rest of a timed-out body may still come: the connection cannot be reused.
            if timed_out and message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", []) if k != b"connection"]
                message = {**message, "headers": [*headers, (b"connection", b"close")]}
            await send(message)

        if coding == "gzip":
            large = scope["method"] == "POST" and scope["path"] in self.inflated_paths
            limit = self.max_inflated_bytes if large else self.max_bytes
            scope = self._inflated_scope(scope)
            await self.app(scope, self._inflating(limited, limit), closing)
            return
        await self.app(scope, limited, closing)

    @staticmethod
    def _inflated_scope(scope: Scope) -> Scope:
        """The scope the app sees: the body as inflated, so without its coding and length."""
        drop = (b"content-encoding", b"content-length")
        return {**scope, "headers": [(k, v) for k, v in scope["headers"] if k not in drop]}

    def _inflating(self, receive: Receive, limit: int) -> Receive:
        """``receive`` with each gzip body inflated as it arrives, at most
        :data:`INFLATE_PIECE` bytes per message, and 413 once the total passes ``limit``
        (an ``HTTPException`` from the problem, which FastAPI passes on; see
        :func:`service.errors._http_handler`)."""
        inflater = GzipInflater()
        inflated = 0
        last = False  # the last compressed message has been received
        done = False

        async def inflating() -> Message:
            nonlocal inflated, last, done
            try:
                while not done:
                    if inflater.has_input:
                        piece = inflater.inflate(INFLATE_PIECE)
                        inflated += len(piece)
                        if inflated > limit:
                            raise BodyInflatesTooLarge(limit)
                        if piece:
                            await checkpoint()  # let other requests run
                            return {"type": "http.request", "body": piece, "more_body": True}
                        continue
                    if last:
                        inflater.finish()
                        done = True
                        return {"type": "http.request", "body": b"", "more_body": False}
                    message = await receive()
                    if message["type"] != "http.request":
                        return message
                    inflater.feed(message.get("body", b""))
                    last = not message.get("more_body", False)
            except (BodyInflatesTooLarge, InvalidContentEncoding) as exc:
                code = 413 if isinstance(exc, BodyInflatesTooLarge) else 400
                raise HTTPException(code, str(exc)) from exc
            return await receive()  # past the body: wait for the disconnect

        return inflating
