"""ASGI middleware that refuses request bodies above the configured size with a 413."""

from fastapi import status
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import render
from service.exceptions import BodyTooLarge, InvalidContentLength


class BodySizeLimit:
    """413 when Content-Length says too much, or when the streamed body grows past the limit."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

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

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise HTTPException(
                        status.HTTP_413_CONTENT_TOO_LARGE,
                        f"the body exceeds {self.max_bytes} bytes",
                    )
            return message

        await self.app(scope, limited, send)
