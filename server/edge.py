"""The HTTP edge: pure ASGI middlewares that turn abuse away before any body is read.

In order from the outside (docs/api.md, "Limits and the edge"):

* :class:`ForwardedFor` takes the client address from ``X-Forwarded-For`` only when the peer is one
  of ``trusted_proxies`` (default none: the peer's own address is the client's, whatever it sends);
* :class:`SecurityHeaders` puts ``Content-Security-Policy`` (with ``frame-ancestors 'self'``),
  ``X-Frame-Options``, ``X-Content-Type-Options`` and ``Referrer-Policy`` on every response;
* :class:`Hsts` adds ``Strict-Transport-Security`` when the server runs over TLS;
* :class:`BodyLimit` answers 413 to a ``Content-Length`` over the cap without reading anything, and
  stops a chunked body at the cap while it streams;
* :class:`OriginCheck` refuses (403) state-changing requests and WebSocket upgrades from a foreign
  ``Origin``/``Referer``, and cookie-authenticated ones that carry neither; the e-stop is exempt;
* :class:`LoginGate` answers 429 to a login from a locked-out address without parsing it;
* :class:`AuthGate` answers 401 to ``/api/`` requests without a known token before the route parses
  the body (a recent sign-in in memory, else one indexed lookup in a worker thread).

:func:`redact_secrets_in_logs` keeps tokens and tickets in query strings out of uvicorn's logs.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import urlsplit

from starlette.exceptions import HTTPException
from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.auth import COOKIE_NAME
from server.db.engine import Database
from server.deps import bearer_token, lookup_limiter, request_token, token_is_known
from server.login_throttle import LoginThrottle, retry_after_header, too_many_detail

STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
LOGIN_PATH = "/api/auth/login"
PUBLIC_API_PATHS = frozenset({"/api/health", "/api/vocabulary", LOGIN_PATH})
UPLOAD_PATH = re.compile(r"/api/sessions/[^/]+/ground-truth")
# An e-stop only takes torque away: it is never refused for its origin (docs/api.md).
ESTOP_PATH = re.compile(r"/api/sessions/[^/]+/estop")
HSTS_VALUE = b"max-age=31536000"
# The dashboard has no inline script (webui/index.html loads two files): scripts only from the
# server itself. Inline styles are allowed (a few elements are styled from script). The 3D view's
# page (viser's client, proxied under /viser/) is built with inline scripts and WebAssembly, so it
# gets those for itself; nothing may frame either but a page of this server (clickjacking).
_CSP_COMMON = "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'self'"
CSP_DASHBOARD = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
    f"connect-src 'self'; frame-src 'self'; worker-src 'self' blob:; {_CSP_COMMON}"
)
CSP_LEG_VIEW = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
    f"connect-src 'self' data: blob:; worker-src 'self' blob:; {_CSP_COMMON}"
)
LEG_VIEW_PREFIX = "/viser/"


async def _reject_http(
    scope: Scope, receive: Receive, send: Send, status_code: int, detail: str, headers: dict[str, str] | None = None
) -> None:
    await JSONResponse({"detail": detail}, status_code, headers=headers)(scope, receive, send)


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` when a streamed body passes the cap; routes turn it into a 413."""

    def __init__(self, limit_bytes: int) -> None:
        super().__init__(413, f"request body over the limit of {limit_bytes} bytes")


class BodyLimit:
    """413 for bodies over ``max_bytes`` (``upload_max_bytes`` on the ground-truth upload)."""

    def __init__(self, app: ASGIApp, max_bytes: int, upload_max_bytes: int) -> None:
        self.app, self.max_bytes, self.upload_max_bytes = app, max_bytes, upload_max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        # The e-stop is never refused for its body: its route reads at most 4 KiB of it, after stopping.
        if scope["type"] != "http" or ESTOP_PATH.fullmatch(scope["path"]):
            await self.app(scope, receive, send)
            return
        limit = self.upload_max_bytes if UPLOAD_PATH.fullmatch(scope["path"]) else self.max_bytes
        declared = HTTPConnection(scope).headers.get("content-length")
        if declared is not None:
            if not declared.isdigit():
                await _reject_http(scope, receive, send, 400, f"invalid Content-Length {declared[:40]!r}")
                return
            if int(declared) > limit:
                await _reject_http(scope, receive, send, 413, BodyTooLarge(limit).detail)
                return
        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge as exc:  # a consumer outside FastAPI's body parsing let it through
            if started:
                raise
            await _reject_http(scope, receive, send, 413, exc.detail)


def request_origin(connection: HTTPConnection) -> str | None:
    """``scheme://host[:port]`` of the Origin header, else of the Referer; None when neither is sent."""
    origin = connection.headers.get("origin")
    if origin is not None:
        return origin.strip().lower()
    referer = connection.headers.get("referer")
    if referer:
        parts = urlsplit(referer)
        return f"{parts.scheme}://{parts.netloc}".lower() if parts.scheme and parts.netloc else "null"
    return None


class OriginCheck:
    """403 for cross-origin state changes and WebSocket upgrades (CSRF and cross-site WebSocket).

    Same origin means the Origin's host[:port] equals the Host header; ``allowed_origins`` adds
    others. Without Origin and Referer, a request signed by a bearer header (a script, not a
    browser) passes, one signed by the session cookie alone does not."""

    def __init__(self, app: ASGIApp, allowed_origins: Iterable[str] = ()) -> None:
        self.app = app
        self.allowed = frozenset(o.rstrip("/").lower() for o in allowed_origins)

    def problem(self, scope: Scope) -> str | None:
        connection = HTTPConnection(scope)
        origin = request_origin(connection)
        if origin is None:
            if bearer_token(connection) is None and connection.cookies.get(COOKIE_NAME):
                return "a request signed by the session cookie must carry an Origin or Referer header"
            return None
        if origin in self.allowed:
            return None
        host = connection.headers.get("host", "").lower()
        if host and urlsplit(origin).netloc == host:
            return None
        return f"cross-origin request from {origin[:100]!r} refused"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        checked = scope["type"] == "websocket" or (
            scope["type"] == "http" and scope["method"] in STATE_CHANGING and not ESTOP_PATH.fullmatch(scope["path"])
        )
        problem = self.problem(scope) if checked else None
        if problem is None:
            await self.app(scope, receive, send)
        elif scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": problem[:120]})  # HTTP 403
        else:
            await _reject_http(scope, receive, send, 403, problem)


class AuthGate:
    """401 for ``/api/`` requests (but login and health) without a known token, before the body."""

    def __init__(self, app: ASGIApp, database: Database) -> None:
        self.app, self.database = app, database

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"].startswith("/api/") and scope["path"] not in PUBLIC_API_PATHS:
            token = request_token(HTTPConnection(scope))
            if not token or not await token_is_known(self.database, token, lookup_limiter(scope["app"].state)):
                await _reject_http(
                    scope,
                    receive,
                    send,
                    401,
                    "not signed in or session expired",
                    headers={"WWW-Authenticate": "Bearer"},
                )
                return
        await self.app(scope, receive, send)


class LoginGate:
    """429 for a login from a locked-out client address, before FastAPI parses anything: a flood
    of guesses costs one dictionary lookup each (the per-account check stays in the route)."""

    def __init__(self, app: ASGIApp, throttle: LoginThrottle) -> None:
        self.app, self.throttle = app, throttle

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"] == LOGIN_PATH and scope["method"] == "POST":
            client = scope.get("client")
            wait_s = self.throttle.retry_after_s([self.throttle.address_key(client[0] if client else None)])
            if wait_s > 0:
                await _reject_http(
                    scope,
                    receive,
                    send,
                    429,
                    too_many_detail(wait_s),
                    headers={"Retry-After": retry_after_header(wait_s)},
                )
                return
        await self.app(scope, receive, send)


class ForwardedFor:
    """The client address from ``X-Forwarded-For`` (and the scheme from ``X-Forwarded-Proto``),
    only for a request whose peer is in ``trusted_proxies``; uvicorn's own proxy-header handling
    is off (``server.commands``), so with the default (none) a forged header changes nothing: the
    login throttle counts the real peer."""

    def __init__(self, app: ASGIApp, trusted_proxies: Iterable[str]) -> None:
        from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

        trusted = list(trusted_proxies)
        # uvicorn types its middleware with its own ASGI aliases; the protocol is the same.
        proxied: Any = ProxyHeadersMiddleware(app, trusted_hosts=trusted) if trusted else None  # type: ignore[arg-type]
        self.app: ASGIApp = proxied or app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await self.app(scope, receive, send)


class ResponseHeaders:
    """Appends fixed headers to every HTTP response, refusals of the edge included."""

    def __init__(self, app: ASGIApp, headers_for: Callable[[Scope], list[tuple[bytes, bytes]]]) -> None:
        self.app = app
        self._headers_for = headers_for

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        added = self._headers_for(scope)

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *added]}
            await send(message)

        await self.app(scope, receive, with_headers)


class SecurityHeaders(ResponseHeaders):
    """CSP with ``frame-ancestors 'self'``, ``X-Frame-Options: SAMEORIGIN``, ``nosniff`` and a
    same-origin referrer; the 3D view gets its own script policy (``CSP_LEG_VIEW``)."""

    def __init__(self, app: ASGIApp) -> None:
        super().__init__(app, self._security_headers)

    @staticmethod
    def _security_headers(scope: Scope) -> list[tuple[bytes, bytes]]:
        policy = CSP_LEG_VIEW if scope["path"].startswith(LEG_VIEW_PREFIX) else CSP_DASHBOARD
        return [
            (b"content-security-policy", policy.encode()),
            (b"x-frame-options", b"SAMEORIGIN"),
            (b"x-content-type-options", b"nosniff"),
            (b"referrer-policy", b"same-origin"),
        ]


class Hsts(ResponseHeaders):
    """``Strict-Transport-Security`` on every response (only installed under TLS)."""

    def __init__(self, app: ASGIApp) -> None:
        super().__init__(app, lambda _scope: [(b"strict-transport-security", HSTS_VALUE)])


_SECRET_QUERY = re.compile(r"((?:^|[?&;])(?:access_token|token|ticket)=)[^&#\s\"]*", re.IGNORECASE)


def redact(text: str) -> str:
    """``…?token=abc&x=1`` → ``…?token=[redacted]&x=1`` (also ``ticket`` and ``access_token``)."""
    return _SECRET_QUERY.sub(r"\1[redacted]", text)


class RedactSecrets(logging.Filter):
    """Rewrites string arguments and messages of log records through :func:`redact`."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def redact_secrets_in_logs(loggers: Iterable[str] = ("uvicorn.access", "uvicorn.error")) -> None:
    """Install :class:`RedactSecrets` on uvicorn's loggers (idempotent)."""
    for name in loggers:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())
