"""Bearer tokens and roles: who a token is, what each role may do, and the operator token kept on disk."""

from __future__ import annotations

import stat
import sys
from pathlib import Path

import pytest

from daqctl.errors import ConfigError
from daqctl.service.auth import MIN_TOKEN_LENGTH, Principal, TokenAuth, load_or_create_token
from daqctl.service.errors import Forbidden, Unauthenticated
from daqctl.service.models import Role

TOKENS: list[tuple[str, Role, str]] = [
    ("screen", "viewer", "viewer-token-0123456789"),
    ("camera-1", "camera", "camera-token-0123456789"),
    ("lab", "operator", "operator-token-0123456789"),
]


@pytest.fixture
def auth() -> TokenAuth:
    return TokenAuth(TOKENS)


@pytest.mark.parametrize(("name", "role", "secret"), TOKENS)
def test_each_token_is_the_principal_it_was_configured_as(auth: TokenAuth, name: str, role: Role, secret: str) -> None:
    assert auth.authenticate(secret) == Principal(name, role)


@pytest.mark.parametrize(
    ("token", "code"),
    [
        (None, "auth.missing"),
        ("", "auth.missing"),
        ("operator-token-012345678", "auth.invalid"),  # one character short
        ("operator-token-0123456789 ", "auth.invalid"),  # one character long
        ("OPERATOR-TOKEN-0123456789", "auth.invalid"),
    ],
)
def test_no_token_or_one_that_matches_none_is_unauthenticated(auth: TokenAuth, token: str | None, code: str) -> None:
    with pytest.raises(Unauthenticated) as e:
        auth.authenticate(token)
    assert e.value.code == code


def test_an_entry_without_a_secret_is_no_token_at_all() -> None:
    auth = TokenAuth([("lab", "operator", "operator-token-0123456789"), ("nobody", "operator", "")])
    assert len(auth) == 1
    with pytest.raises(Unauthenticated):
        auth.authenticate("")


def test_the_same_secret_twice_is_the_first_entry() -> None:
    secret = "shared-token-0123456789"
    auth = TokenAuth([("first", "viewer", secret), ("second", "operator", secret)])
    assert auth.authenticate(secret) == Principal("first", "viewer")


#: What each role may do: a camera reads and posts positions; an operator may do it all.
GRANTS: dict[Role, set[Role]] = {
    "viewer": {"viewer"},
    "camera": {"viewer", "camera"},
    "operator": {"viewer", "camera", "operator"},
}


@pytest.mark.parametrize("held", sorted(GRANTS))
@pytest.mark.parametrize("needed", sorted(GRANTS))
def test_a_role_may_do_what_it_is_granted_and_nothing_else(held: Role, needed: Role) -> None:
    principal = Principal("someone", held)
    if needed in GRANTS[held]:
        principal.require(needed)
    else:
        with pytest.raises(Forbidden) as e:
            principal.require(needed)
        assert e.value.code == "auth.forbidden"
        assert needed in str(e.value) and "'someone'" in str(e.value)


def test_the_operator_token_is_created_once_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / "state" / "api-token"
    token = load_or_create_token(path)
    assert len(token) >= MIN_TOKEN_LENGTH
    assert path.read_text(encoding="utf-8") == token + "\n"
    assert load_or_create_token(path) == token  # the same token on every start
    assert not path.with_suffix(".tmp").exists()
    if sys.platform != "win32":
        assert stat.S_IMODE(path.stat().st_mode) == 0o600  # readable by its owner only
    assert load_or_create_token(tmp_path / "other") != token  # each state directory its own


def test_a_token_written_by_hand_is_used_and_a_short_one_refused(tmp_path: Path) -> None:
    path = tmp_path / "api-token"
    path.write_text("  a-token-chosen-by-hand-42\n", encoding="utf-8")
    assert load_or_create_token(path) == "a-token-chosen-by-hand-42"
    path.write_text("x" * (MIN_TOKEN_LENGTH - 1), encoding="utf-8")
    with pytest.raises(ConfigError) as e:
        load_or_create_token(path)
    assert e.value.code == "config.token"


def test_an_empty_token_file_gets_a_token(tmp_path: Path) -> None:
    path = tmp_path / "api-token"
    path.write_text("\n", encoding="utf-8")
    token = load_or_create_token(path)
    assert len(token) >= MIN_TOKEN_LENGTH and path.read_text(encoding="utf-8").strip() == token
