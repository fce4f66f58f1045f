"""Request body size limit answering with problem details (Starlette's own limit answers in
plain text and bypasses the exception handlers)."""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.problems import refuse
from service.errors import BodyTooLarge
from service.ingest.dropped import DROPPED


def _too_large(limit: int) -> BodyTooLarge:
    DROPPED.add("too_large")
    return BodyTooLarge.over(limit)


class BodyLimitMiddleware:
    """Refuse bodies above ``max_bytes``: at once when ``Content-Length`` says so, otherwise
    while the body streams in (raising 413 to whoever reads it)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await refuse(_too_large(self.max_bytes), scope, receive, send)
                    return
        seen = 0

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise _too_large(self.max_bytes)
            return message

        await self.app(scope, limited_receive, send)
