"""Authentication of HTTP requests: the bearer key of every request to a non-public path is
checked before anything else happens to it (:class:`AuthMiddleware`). Who may do what is
:mod:`service.access`.

Only the paths in :data:`PUBLIC_PATHS` (and the dashboard's files under ``/static/``, the API
description's under ``/docs/assets/``) are open:
they hold no fleet data.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import anyio
from starlette.types import ASGIApp, Receive, Scope, Send

from service.access import Principal, challenge, invalid_key, missing_key
from service.api.problems import refuse
from service.api.ratelimit import FailureLimiter
from service.errors import Unauthorized
from service.storage.keys import key_id_of

#: the audit log of refused requests (the same logger as :mod:`service.access`)
log = logging.getLogger("service.auth")

#: open to anyone: liveness, readiness (probed by orchestrators without credentials; it tells
#: only whether the database answers and how many models are loaded), the API description
#: (the same document is committed to the repository) and the dashboard page (no data: every
#: call it makes carries the key entered on it)
PUBLIC_PATHS = frozenset({"/healthz", "/readyz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc", "/"})
PUBLIC_PREFIXES = ("/static/", "/docs/assets/")

MAX_KEY_LENGTH = 256


def is_public(path: str) -> bool:
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


def bearer_token(authorization: str | None) -> str:
    """The key of an ``Authorization: Bearer <key>`` header; :class:`Unauthorized` otherwise."""
    if authorization is None or not authorization.strip():
        raise missing_key()
    scheme, _, token = authorization.strip().partition(" ")
    if scheme.lower() != "bearer":
        raise Unauthorized(
            f"unsupported authorization scheme {scheme[:20]!r}: send 'Authorization: Bearer <key>'",
            headers=challenge("invalid_request", "use the Bearer scheme"),
        )
    token = token.strip()
    if not token:
        raise missing_key()
    if len(token) > MAX_KEY_LENGTH:
        raise invalid_key()
    return token


def presented_key_id(authorization: str | None) -> str | None:
    """The id of the well-formed key in an ``Authorization: Bearer`` header, else ``None``
    (nothing looked up)."""
    if authorization is None:
        return None
    scheme, _, token = authorization.strip().partition(" ")
    return key_id_of(token.strip()) if scheme.lower() == "bearer" else None


Authenticate = Callable[[str], Principal]


class AuthMiddleware:
    """Authenticates every request to a non-public path before anything else happens to it (its
    body is not read, its size not looked at): 401 problem details without a valid key, else the
    :class:`Principal` in ``request.state.principal`` for the routes to authorize.

    ``authenticate`` maps a key to its principal (raising :class:`Unauthorized`); ``cached``
    answers from memory (``None`` on a miss) so that most requests need no thread hop.
    """

    def __init__(
        self,
        app: ASGIApp,
        authenticate: Authenticate,
        cached: Callable[[str], Principal | None],
        failures: FailureLimiter | None = None,
    ) -> None:
        self.app = app
        self.authenticate = authenticate
        self.cached = cached
        self.failures = failures

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or is_public(scope["path"]):
            await self.app(scope, receive, send)
            return
        header = next((v for k, v in scope.get("headers", ()) if k == b"authorization"), None)
        authorization = header.decode("latin-1") if header is not None else None
        client = scope.get("client")  # behind a trusted proxy, the address it forwarded (uvicorn)
        address = client[0] if client else "unknown"
        counted = self.failures.client(address, presented_key_id(authorization)) if self.failures else address
        try:
            if self.failures is not None:
                self.failures.check(counted)  # 429 past the limit: no key lookup at all
            token = bearer_token(authorization)
            principal = self.cached(token) or await anyio.to_thread.run_sync(self.authenticate, token)
        except Exception as exc:  # Unauthorized, TooManyFailures, or the database is away (503)
            if isinstance(exc, Unauthorized):
                log.info("%s %s refused: %s", scope.get("method"), scope["path"], exc.detail)
                if self.failures is not None:
                    self.failures.failed(counted)
            await refuse(exc, scope, receive, send)
            return
        if self.failures is not None:
            self.failures.succeeded(principal.key_id)
        scope.setdefault("state", {})["principal"] = principal
        await self.app(scope, receive, send)
