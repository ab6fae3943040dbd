"""Admission limits: solves in flight, requests in progress, request body size and time."""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence

import anyio
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.problems import (
    BODY_TIMEOUT,
    BODY_TOO_LARGE,
    BUSY,
    PROBLEM_MEDIA_TYPE,
    ProblemKind,
    problem_json,
)

BUSY_RETRY_S = 1
"""Retry-After of a request refused at the concurrency limit (s): requests in progress end, or
time out their bodies, within seconds."""


class SolveSlots:
    """At most `capacity` solves running or queued; never waits (a full house is answered 503).

    Thread-safe: a slot is released when its solve really ends, which may be in the thread that
    completes a solver future, after the request that started it has timed out. `observe` is
    called with the new count at every change (the in-flight gauge).
    """

    def __init__(self, capacity: int, observe: Callable[[int], object] = lambda _: None) -> None:
        self.capacity = capacity
        self._in_flight = 0
        self._observe = observe
        self._lock = threading.Lock()

    @property
    def in_flight(self) -> int:
        """Solves running now."""
        return self._in_flight

    def try_acquire(self) -> bool:
        """Take a slot if one is free."""
        with self._lock:
            if self._in_flight >= self.capacity:
                return False
            self._in_flight += 1
            self._observe(self._in_flight)
            return True

    def release(self) -> None:
        """Give a slot back."""
        with self._lock:
            self._in_flight -= 1
            self._observe(self._in_flight)


class _BodyRefused(Exception):
    """The streamed body broke a limit (raised out of `receive` to stop the read)."""


async def send_problem(
    send: Send,
    kind: ProblemKind,
    detail: str,
    path: str | None,
    headers: Sequence[tuple[bytes, bytes]] = (),
) -> None:
    """Answer `kind` as problem+json and close the connection (what the client sent is unread)."""
    body = problem_json(kind, detail, path)
    await send(
        {
            "type": "http.response.start",
            "status": kind.status,
            "headers": [
                (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *headers,
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """Pure ASGI: a body above `max_body_bytes` bytes is answered 413 (`…/body-too-large`), one
    not in whole within `body_timeout_s` of the request's headers 408 (`…/body-timeout`).

    Both apply when the app reads the body, so that a route that answers first (401 without the
    API key) reads none of it: a declared Content-Length is checked at the first read, streamed
    bytes are counted and timed as they come, and the app's own answer to the broken read is
    replaced by the problem. Either closes the connection, so that a stalled upload frees its
    slot. `path_limits` gives a path its own limit and the fix a refusal names (path → bytes,
    fix).
    """

    def __init__(
        self,
        app: ASGIApp,
        max_body_bytes: int,
        body_timeout_s: float,
        path_limits: Mapping[str, tuple[int, str]] | None = None,
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.body_timeout_s = body_timeout_s
        self.path_limits = dict(path_limits or {})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, fix = self.path_limits.get(
            scope["path"], (self.max_body_bytes, "longer segments or fewer list entries")
        )
        declared = dict(scope["headers"]).get(b"content-length", b"")
        deadline = anyio.current_time() + self.body_timeout_s
        received = 0
        whole = started = answered = False
        # The problem that replaces the app's answer, once the body broke a limit.
        kind: ProblemKind = BODY_TOO_LARGE
        refused: str | None = None

        async def guarded_receive() -> Message:
            nonlocal received, whole, refused, kind
            if whole:  # only a disconnect can come now: no deadline
                return await receive()
            if declared.isdigit() and int(declared) > limit:
                kind, refused = BODY_TOO_LARGE, self._too_large(limit, fix)
                raise _BodyRefused
            try:
                with anyio.fail_after(deadline - anyio.current_time()):
                    message = await receive()
            except TimeoutError:
                kind, refused = BODY_TIMEOUT, self._too_slow(received, declared)
                raise _BodyRefused from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                whole = not message.get("more_body", False)
                if received > limit:
                    kind, refused = BODY_TOO_LARGE, self._too_large(limit, fix)
                    raise _BodyRefused
            return message

        async def refuse() -> None:
            nonlocal answered
            if not answered:
                answered = True
                assert refused is not None
                await send_problem(send, kind, refused, scope.get("path"))

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused is not None and not started:
                await refuse()
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, guarded_receive, guarded_send)
        except Exception:
            if refused is None or started:
                raise
            await refuse()

    @staticmethod
    def _too_large(limit: int, fix: str) -> str:
        return f"the body is larger than {limit} bytes: send a smaller request ({fix})"

    def _too_slow(self, received: int, declared: bytes) -> str:
        of = f" of the {int(declared)} its Content-Length declares" if declared.isdigit() else ""
        return (
            f"the body did not arrive within {self.body_timeout_s:g} s of the request's headers "
            f"(EETC_BODY_TIMEOUT_S; {received} bytes came{of}): send the whole body at once"
        )


class ConcurrencyLimitMiddleware:
    """Pure ASGI: at most `limit` HTTP requests in progress in this process (None: no limit),
    reading their bodies included; one more is answered 503 `…/busy` with Retry-After, unread.

    The `exempt` paths (liveness) are always served, so that a full house is not taken for a
    dead process.
    """

    def __init__(
        self, app: ASGIApp, limit: int | None, exempt: frozenset[str] = frozenset({"/health"})
    ) -> None:
        self.app = app
        self.limit = limit
        self.exempt = exempt
        self._in_progress = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or self.limit is None or scope["path"] in self.exempt:
            await self.app(scope, receive, send)
            return
        if self._in_progress >= self.limit:
            detail = (
                f"all {self.limit} request slots of this worker are taken "
                f"(EETC_LIMIT_CONCURRENCY): retry after {BUSY_RETRY_S} s"
            )
            retry = [(b"retry-after", str(BUSY_RETRY_S).encode())]
            await send_problem(send, BUSY, detail, scope.get("path"), retry)
            return
        self._in_progress += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self._in_progress -= 1
