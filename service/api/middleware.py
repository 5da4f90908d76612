"""ASGI middleware that refuses request bodies above the configured size with a 413, and
bodies that stop arriving with a 408."""

import anyio
from fastapi import status
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import render
from service.exceptions import BodyTooLarge, InvalidContentLength


class BodySizeLimit:
    """413 when Content-Length says too much, or when the streamed body grows past the limit;
    408 (and the connection closed) when the next part of the body does not arrive within
    ``timeout_s`` seconds, as a client that sends less than its Content-Length would otherwise
    hold its request, and its connection, forever.

    Both are raised as ``HTTPException`` from the body's ``receive``: FastAPI passes those on
    when it reads a body parameter (any other exception there becomes a 400).
    """

    def __init__(self, app: ASGIApp, max_bytes: int, timeout_s: float = 10.0) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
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

        await self.app(scope, limited, closing)
