"""API keys: made here, stored hashed (``api_keys``), looked up by their public id.

A key reads ``dlk_<id>_<secret>``: ``id`` is 12 hex digits (public: it names the key in
``keys list``, ``keys revoke`` and the logs), ``secret`` 32 random bytes (256 bits, URL-safe
base64). The table keeps the id and the sha256 of the whole key, never the key: a fast hash is
enough for a random secret this long (no password to guess), and the comparison is constant-time.
A key is shown once, when it is created.

:class:`KeyStore` authenticates keys for a process, with a small cache (``api_key_cache_s``):
a revoked key stops working within that many seconds on every replica.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Row, bindparam, func, select
from sqlalchemy.orm import Session, sessionmaker

from service.access import Principal, invalid_key
from service.errors import InvalidInput, NotFound
from service.storage.drifters import check_drifter_id
from service.storage.tables import ApiKey, KeyRole
from service.storage.types import utcnow

PREFIX = "dlk"
_KEY_RE = re.compile(rf"^{PREFIX}_([0-9a-f]{{12}})_([A-Za-z0-9_-]{{43}})$")
_DUMMY_DIGEST = hashlib.sha256(b"no such key").hexdigest()


class KeyNotFound(NotFound):
    slug, title = "key-not-found", "Unknown API key"


@dataclass(frozen=True)
class NewKey:
    """A key just created: the record and the key itself (shown once)."""

    record: ApiKey
    key: str


def digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def key_id_of(key: str) -> str | None:
    """The public id of a well-formed key, ``None`` for anything else."""
    m = _KEY_RE.match(key)
    return m.group(1) if m else None


def new_key() -> tuple[str, str]:
    """A fresh ``(key id, key)``."""
    key_id = secrets.token_hex(6)
    return key_id, f"{PREFIX}_{key_id}_{secrets.token_urlsafe(32)}"


def create_key(
    session: Session, role: KeyRole | str, *, drifter_id: str | None = None, name: str | None = None
) -> NewKey:
    """Create and store a key of ``role`` (a drifter key needs ``drifter_id``, the others none)."""
    role = KeyRole(role)
    if role == KeyRole.drifter:
        if not drifter_id:
            raise InvalidInput("a drifter key needs the drifter id it may upload for (--drifter ID)")
        check_drifter_id(drifter_id)
    elif drifter_id is not None:
        raise InvalidInput(f"only drifter keys are bound to a drifter, not {role.value} keys")
    if name is not None and len(name) > 200:
        raise InvalidInput("the key's name is longer than 200 characters")
    key_id, key = new_key()
    record = ApiKey(id=key_id, key_sha256=digest(key), role=role, drifter_id=drifter_id, name=name, created_at=utcnow())
    session.add(record)
    session.commit()
    return NewKey(record, key)


def list_keys(session: Session, *, include_revoked: bool = False) -> list[ApiKey]:
    stmt = select(ApiKey).order_by(ApiKey.created_at, ApiKey.id)
    if not include_revoked:
        stmt = stmt.where(ApiKey.revoked_at.is_(None))
    rows = list(session.scalars(stmt))
    session.commit()
    return rows


def revoke_key(session: Session, key_id: str) -> ApiKey:
    """Revoke the key with public id ``key_id`` (revoking twice keeps the first time)."""
    record = session.get(ApiKey, key_id)
    if record is None:
        session.rollback()
        raise KeyNotFound(f"no API key with id {key_id!r}")
    if record.revoked_at is None:
        record.revoked_at = utcnow()
    session.commit()
    return record


def count_keys(session: Session) -> int:
    """Keys ever created (revoked ones included)."""
    n = session.scalar(select(func.count()).select_from(ApiKey)) or 0
    session.commit()
    return n


def find_key(session: Session, key: str) -> ApiKey | None:
    """The stored record of ``key``'s id (``None`` for a malformed key, without asking the
    database, or an unknown id). Ends the session's transaction."""
    key_id = key_id_of(key)
    record = session.get(ApiKey, key_id, populate_existing=True) if key_id else None
    session.commit()
    return record


#: the columns :func:`check_key` reads of the key with id ``key_id`` (what :class:`KeyStore` asks)
_FIND_KEY = select(ApiKey.id, ApiKey.key_sha256, ApiKey.role, ApiKey.drifter_id, ApiKey.revoked_at).where(
    ApiKey.id == bindparam("key_id")
)


def check_key(record: ApiKey | Row[Any] | None, key: str) -> Principal:
    """The principal of ``key`` given the record of its id; :class:`~service.errors.Unauthorized`
    if there is none, the secret differs (constant-time) or the key was revoked."""
    stored = record.key_sha256 if record is not None else _DUMMY_DIGEST
    if not hmac.compare_digest(stored, digest(key)) or record is None:
        raise invalid_key()
    if record.revoked_at is not None:
        raise invalid_key("the API key was revoked")
    return Principal(key_id=record.id, role=KeyRole(record.role), drifter_id=record.drifter_id)


def authenticate(session: Session, key: str) -> Principal:
    """The principal of ``key``; :class:`~service.errors.Unauthorized` if it is malformed,
    unknown or revoked. Ends the session's transaction."""
    return check_key(find_key(session, key), key)


class _Expiring:
    """At most ``size`` keys, each remembered with a value until its expiry (LRU). Thread-safe."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._lock = threading.Lock()
        self._items: OrderedDict[str, tuple[float, object]] = OrderedDict()

    def get(self, key: str) -> object | None:
        with self._lock:
            hit = self._items.get(key)
            if hit is None:
                return None
            if hit[0] < time.monotonic():
                del self._items[key]
                return None
            self._items.move_to_end(key)
            return hit[1]

    def put(self, key: str, value: object, ttl_s: float) -> None:
        with self._lock:
            self._items[key] = (time.monotonic() + ttl_s, value)
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


class KeyStore:
    """Authenticates keys against the database, remembering valid ones for ``ttl_s`` seconds
    (0 s: ask the database every time) and key ids the database does not know for
    ``unknown_ttl_s`` (a stream of requests with one unknown key costs one lookup), at most
    ``size`` of each. Thread-safe; its sessions only read (on SQLite they never take the write
    lock)."""

    def __init__(
        self, sessions: sessionmaker[Session], *, ttl_s: float = 5.0, unknown_ttl_s: float = 10.0, size: int = 10_000
    ) -> None:
        self.sessions = sessions
        self._engine = sessions.kw["bind"]
        self.ttl_s = ttl_s
        self.unknown_ttl_s = unknown_ttl_s
        self._valid = _Expiring(size)
        self._unknown = _Expiring(size)

    def cached(self, key: str) -> Principal | None:
        """The principal of a key authenticated less than ``ttl_s`` ago, else ``None``;
        :class:`~service.errors.Unauthorized` for a malformed key or one whose id was unknown
        less than ``unknown_ttl_s`` ago (no database lookup for either)."""
        key_id = key_id_of(key)
        if key_id is None or self._unknown.get(key_id) is not None:
            raise invalid_key()
        if self.ttl_s <= 0:
            return None
        hit = self._valid.get(digest(key))
        return hit if isinstance(hit, Principal) else None

    def authenticate(self, key: str) -> Principal:
        """Blocking (a database lookup on a cache miss)."""
        hit = self.cached(key)
        if hit is not None:
            return hit
        key_id = key_id_of(key)
        with self._engine.connect() as conn:  # a Core read: no session or ORM object per lookup
            record = conn.execute(_FIND_KEY, {"key_id": key_id}).one_or_none() if key_id else None
            conn.rollback()
        if record is None and self.unknown_ttl_s > 0:
            self._unknown.put(key_id_of(key) or "", True, self.unknown_ttl_s)
        principal = check_key(record, key)
        if self.ttl_s > 0:
            self._valid.put(digest(key), principal, self.ttl_s)
        return principal

    def forget(self) -> None:
        self._valid.clear()
        self._unknown.clear()


def bootstrap_admin_key(session: Session) -> NewKey | None:
    """The first admin key, if no key was ever created (so revoking every key never brings a
    new one back); ``None`` otherwise."""
    if count_keys(session):
        return None
    return create_key(session, KeyRole.admin, name="bootstrap admin key (first start)")
