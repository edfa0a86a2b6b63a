"""Bearer tokens with roles, compared in constant time.

Why hash before comparing: :func:`hmac.compare_digest` is constant-time only for
inputs of equal length, so both sides are reduced to SHA-256 digests first, and
every configured token is compared (no early exit) so the time taken does not
tell which token, or whether any, was close.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from pathlib import Path

from daqctl.errors import ConfigError
from daqctl.service.errors import Forbidden, Unauthenticated
from daqctl.service.models import Role

#: Shortest token accepted anywhere (configured, ``DAQCTL_API_TOKEN``, the generated file), characters.
MIN_TOKEN_LENGTH = 16

#: What each role may do: a camera reads and posts positions (nothing else); an operator may do it all.
_GRANTS: dict[str, frozenset[str]] = {
    "viewer": frozenset({"viewer"}),
    "camera": frozenset({"viewer", "camera"}),
    "operator": frozenset({"viewer", "camera", "operator"}),
}


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's name (for the journal and the logs) and its role."""

    name: str
    role: Role

    def require(self, role: Role) -> None:
        """Raise :class:`Forbidden` unless this principal has ``role`` (operator includes the others)."""
        if role not in _GRANTS[self.role]:
            raise Forbidden(f"this needs the {role} role; token {self.name!r} is a {self.role}", code="auth.forbidden")


@dataclass(frozen=True)
class TokenEntry:
    """One configured token (its secret kept only as a digest)."""

    name: str
    role: Role
    digest: bytes


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).digest()


class TokenAuth:
    """The configured tokens.

    Args:
        tokens: ``(name, role, secret)`` triples.
    """

    def __init__(self, tokens: list[tuple[str, Role, str]]) -> None:
        self._entries = [TokenEntry(name, role, _digest(secret)) for name, role, secret in tokens if secret]

    def __len__(self) -> int:
        return len(self._entries)

    def authenticate(self, token: str | None) -> Principal:
        """The principal of a bearer token.

        Raises:
            Unauthenticated: no token, or it matches none.
        """
        if not token:
            raise Unauthenticated("a bearer token is required (Authorization: Bearer <token>)", code="auth.missing")
        given = _digest(token)
        found: TokenEntry | None = None
        for entry in self._entries:
            if hmac.compare_digest(given, entry.digest) and found is None:
                found = entry
        if found is None:
            raise Unauthenticated("the bearer token is not valid", code="auth.invalid")
        return Principal(found.name, found.role)


def load_or_create_token(path: Path) -> str:
    """The operator token kept in ``path`` (mode 0600), created on first use.

    Why: the README's one command must start a usable service with no set-up, yet
    never without authentication; the token is generated once per state directory
    and the log says where it is.
    """
    try:
        text = path.read_text(encoding="utf-8").strip()
        if text:
            if len(text) < MIN_TOKEN_LENGTH:
                raise ConfigError(
                    f"{path}: the token in it is shorter than {MIN_TOKEN_LENGTH} characters; write a longer "
                    "one, or delete the file to have one generated",
                    code="config.token",
                )
            return text
    except FileNotFoundError:
        pass
    token = secrets.token_urlsafe(32)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.touch(mode=0o600)
    tmp.chmod(0o600)
    tmp.write_text(token + "\n", encoding="utf-8")
    tmp.replace(path)
    return token
