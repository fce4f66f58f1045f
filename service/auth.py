"""Access control: who is calling (a :class:`Principal`, from an API key) and what it may do.

Roles (``api_keys.role``):

* ``drifter`` — bound to one drifter id; may only upload logs for that drifter;
* ``operator`` — reads tracks, drifters, logs, models and jobs;
* ``admin`` — everything: uploads for any drifter, registering models, queuing rebuilds.

Keys travel as ``Authorization: Bearer <key>`` over HTTP and as the attachment or the
``api_key`` field of an envelope over zenoh. No key, a malformed one, an unknown or a revoked one
is :class:`~service.errors.Unauthorized` (401, with ``WWW-Authenticate``); a valid key without the
role, or a drifter key used for another drifter, is :class:`~service.errors.Forbidden` (403).

Only the paths in :data:`PUBLIC_PATHS` (and the dashboard's files under ``/static/``) are open:
they hold no fleet data. Every other request is authenticated by :class:`AuthMiddleware` before
its body is read; each route then authorizes the caller's role with
:func:`service.deps.require`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection
from dataclasses import dataclass

import anyio
from starlette.types import ASGIApp, Receive, Scope, Send

from service.errors import Forbidden, Unauthorized, problem_response
from service.models import KeyRole

log = logging.getLogger(__name__)

#: open to anyone: liveness, readiness (probed by orchestrators without credentials; it tells
#: only whether the database answers and how many models are loaded), the API description
#: (the same document is committed to the repository) and the dashboard page (no data: every
#: call it makes carries the key entered on it)
PUBLIC_PATHS = frozenset({"/healthz", "/readyz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc", "/"})
PUBLIC_PREFIXES = ("/static/",)

#: who may upload a log (a drifter key only for its own drifter id)
UPLOAD_ROLES = (KeyRole.drifter, KeyRole.admin)
#: who may read the fleet, its tracks, the models and the jobs
READ_ROLES = (KeyRole.operator, KeyRole.admin)
#: who may change the model registry (register, rebuild)
ADMIN_ROLES = (KeyRole.admin,)

MAX_KEY_LENGTH = 256
REALM = "driftloc"


@dataclass(frozen=True)
class Principal:
    """An authenticated caller: the id of its key (public, safe to log), its role and, for a
    drifter key, its drifter id."""

    key_id: str
    role: KeyRole
    drifter_id: str | None = None


def is_public(path: str) -> bool:
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


def challenge(error: str | None = None, description: str | None = None) -> dict[str, str]:
    """The ``WWW-Authenticate`` header of a 401 (RFC 6750)."""
    parts = [f'realm="{REALM}"']
    if error:
        parts.append(f'error="{error}"')
    if description:
        parts.append(f'error_description="{description}"')
    return {"WWW-Authenticate": "Bearer " + ", ".join(parts)}


def missing_key() -> Unauthorized:
    return Unauthorized("an API key is required: send it as 'Authorization: Bearer <key>'", headers=challenge())


def invalid_key(why: str = "the API key is not valid (unknown, revoked or malformed)") -> Unauthorized:
    return Unauthorized(why, headers=challenge("invalid_token", "the API key is not valid"))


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


def authorize(principal: Principal, roles: Collection[KeyRole], *, drifter_id: str | None = None) -> None:
    """Allow ``principal`` if its role is one of ``roles`` and, for a drifter key, ``drifter_id``
    is its own; :class:`Forbidden` otherwise."""
    if principal.role not in roles:
        allowed = " or ".join(f"{_a(r)} key" for r in roles)
        refused = Forbidden(f"{_a(principal.role)} key may not do this: it needs {allowed}")
    elif principal.role == KeyRole.drifter and drifter_id != principal.drifter_id:
        refused = Forbidden(f"this drifter key belongs to drifter {principal.drifter_id!r}, not {drifter_id!r}")
    else:
        return
    log.info("key %s (%s) refused: %s", principal.key_id, principal.role.value, refused.detail)
    raise refused


def _a(role: KeyRole) -> str:
    return f"{'an' if role.value[0] in 'aeiou' else 'a'} {role.value}"


Authenticate = Callable[[str], Principal]


class AuthMiddleware:
    """Authenticates every request to a non-public path before anything else happens to it (its
    body is not read, its size not looked at): 401 problem details without a valid key, else the
    :class:`Principal` in ``request.state.principal`` for the routes to authorize.

    ``authenticate`` maps a key to its principal (raising :class:`Unauthorized`); ``cached``
    answers from memory (``None`` on a miss) so that most requests need no thread hop.
    """

    def __init__(self, app: ASGIApp, authenticate: Authenticate, cached: Callable[[str], Principal | None]) -> None:
        self.app = app
        self.authenticate = authenticate
        self.cached = cached

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or is_public(scope["path"]):
            await self.app(scope, receive, send)
            return
        header = next((v for k, v in scope.get("headers", ()) if k == b"authorization"), None)
        try:
            token = bearer_token(header.decode("latin-1") if header is not None else None)
            principal = self.cached(token) or await anyio.to_thread.run_sync(self.authenticate, token)
        except Exception as exc:  # Unauthorized, or the database is away (503)
            if isinstance(exc, Unauthorized):
                log.info("%s %s refused: %s", scope.get("method"), scope["path"], exc.detail)
            await problem_response(exc, scope["path"])(scope, receive, send)
            return
        scope.setdefault("state", {})["principal"] = principal
        await self.app(scope, receive, send)


__all__ = [
    "ADMIN_ROLES",
    "READ_ROLES",
    "UPLOAD_ROLES",
    "AuthMiddleware",
    "Forbidden",
    "Principal",
    "Unauthorized",
    "authorize",
    "bearer_token",
    "is_public",
]
