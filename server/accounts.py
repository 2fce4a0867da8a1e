"""Users and API tokens. Only a SHA-256 of each token is stored: tokens are 256-bit random strings,
so a slow password hash would add nothing but latency to every request."""

from __future__ import annotations

import hashlib
import re
import secrets
from datetime import timedelta

from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.server.models import LoginSession, User, utcnow
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")


class AccountError(LidarbenchError):
    pass


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_token() -> str:
    return "lb_" + secrets.token_urlsafe(32)


def add_user(session: Session, name: str, admin: bool = False) -> tuple[User, str]:
    """Create a user; returns it with its token (shown once, never stored)."""
    if not NAME_RE.match(name):
        raise AccountError(f"user name {name!r} must be 1-80 letters, digits, '_', '.' or '-'")
    if session.scalar(select(User).where(User.name == name)) is not None:
        raise AccountError(f"user {name!r} already exists; use `lidarbench user token {name}` for a new token")
    token = new_token()
    user = User(name=name, token_hash=hash_token(token), is_admin=admin)
    session.add(user)
    session.commit()
    return user, token


def rotate_token(session: Session, name: str) -> str:
    """Replace a user's token (the old one stops working, and so do the user's browser logins)."""
    user = session.scalar(select(User).where(User.name == name))
    if user is None:
        raise AccountError(f"no user {name!r}")
    token = new_token()
    user.token_hash = hash_token(token)
    session.execute(delete(LoginSession).where(LoginSession.user_id == user.id))
    session.commit()
    return token


def user_for_token(session: Session, token: str) -> User | None:
    return session.scalar(select(User).where(User.token_hash == hash_token(token.strip())))


def start_session(session: Session, user: User, hours: float) -> str:
    """A new browser login for `user`; returns the cookie value (only its hash is stored)."""
    now = utcnow()
    session.execute(delete(LoginSession).where(LoginSession.expires_at < now))  # expired logins of everyone
    cookie = secrets.token_urlsafe(32)
    session.add(LoginSession(id_hash=hash_token(cookie), user_id=user.id, created_at=now,
                             expires_at=now + timedelta(hours=hours)))
    session.commit()
    return cookie


def user_for_session(session: Session, cookie: str) -> User | None:
    row = session.get(LoginSession, hash_token(cookie))
    if row is None or row.expires_at < utcnow():
        return None
    return session.get(User, row.user_id)


def end_session(session: Session, cookie: str) -> None:
    session.execute(delete(LoginSession).where(LoginSession.id_hash == hash_token(cookie)))
    session.commit()
