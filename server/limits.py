"""Request body size limit, enforced before the body is parsed (HTTP 413), and the limit on failed logins
and bad tokens (HTTP 429 with Retry-After)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from starlette.exceptions import HTTPException

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

FORM_OVERHEAD = 64 * 1024  # the other form fields and multipart boundaries around the file


class TooLarge(HTTPException):
    """Raised from `receive` when a body without Content-Length grows past the limit; an HTTPException so
    that FastAPI's body parsing passes it on and the handlers answer 413."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(413, too_large_message(max_bytes))


def too_large_message(max_bytes: int) -> str:
    return (f"the upload is larger than the server's limit of {max_bytes / (1024 * 1024):g} MB "
            "(setting LIDARBENCH_MAX_UPLOAD_MB); thin the trajectory or ask the admin")


class BodySizeLimit:
    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.limit = max_bytes + FORM_OVERHEAD

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.limit:
            await self._reject(send)
            return
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                raise TooLarge(self.max_bytes)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except TooLarge:
            if not started:
                await self._reject(send)

    async def _reject(self, send: Send) -> None:
        body = json.dumps({"detail": too_large_message(self.max_bytes), "errors": []}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


class FailureLimiter:
    """Failed authentications per key ("client:<ip>", "account:<name>") in a sliding window.

    In memory, per server process (kept on app.state): a restart forgets the counts, which only gives a
    guesser another `max_failures` tries; a shared store would be needed for several server processes."""

    def __init__(self, max_failures: int, window_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self.clock = clock
        self.failures: dict[str, deque[float]] = {}
        self.lock = threading.Lock()  # handlers run in the thread pool

    def retry_after(self, *keys: str) -> int | None:
        """Whole seconds until the keys may try again, or None when none of them is blocked."""
        if self.max_failures <= 0:
            return None
        now = self.clock()
        waits = []
        with self.lock:
            for key in keys:
                times = self._recent(key, now)
                if len(times) >= self.max_failures:
                    waits.append(times[len(times) - self.max_failures] + self.window_s - now)
        return max(1, math.ceil(max(waits))) if waits else None

    def record(self, *keys: str) -> None:
        now = self.clock()
        with self.lock:
            for key in keys:
                self._recent(key, now).append(now)
            if len(self.failures) > 100_000:  # a flood of distinct keys must not grow memory without bound
                self.failures = {k: v for k, v in self.failures.items() if v and v[-1] > now - self.window_s}

    def _recent(self, key: str, now: float) -> deque[float]:
        times = self.failures.setdefault(key, deque())
        while times and times[0] <= now - self.window_s:
            times.popleft()
        return times
