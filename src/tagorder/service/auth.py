"""API tokens: random, shown once, stored as SHA-256, each with one scope.

Scopes are ordered: ``upload`` (send surveys) < ``staff`` (also acknowledge and resolve
alerts) < ``admin`` (also load catalogues). Reading needs no token; every write does:
no token (or an unknown one) is 401, a scope too low is 403.
"""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from tagorder.service.models import Token

SCOPES: tuple[str, ...] = ("upload", "staff", "admin")
PREFIX = "tgo_"


def hash_token(token: str) -> str:
    """The stored form of ``token``: its SHA-256, hex."""
    return hashlib.sha256(token.encode()).hexdigest()


def create_token(session: Session, *, name: str, scope: str) -> str:
    """Store a new token of ``scope`` and return it (the only time it is seen)."""
    if scope not in SCOPES:
        raise ValueError(f"scope must be one of {', '.join(SCOPES)}, got {scope!r}")
    if not name.strip():
        raise ValueError("a token needs a name")
    token = PREFIX + secrets.token_urlsafe(32)
    session.add(Token(name=name, scope=scope, token_sha256=hash_token(token)))
    session.flush()
    return token


def lookup(session: Session, token: str) -> Token | None:
    """The live token row for ``token``, or None."""
    row = session.scalar(select(Token).where(Token.token_sha256 == hash_token(token)))
    return None if row is None or row.revoked else row


def allows(have: str, need: str) -> bool:
    """Whether a token of scope ``have`` may do what needs ``need``."""
    return SCOPES.index(have) >= SCOPES.index(need)
