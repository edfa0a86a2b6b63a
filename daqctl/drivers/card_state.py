"""What a card carries from one owner to the next: coils' heat, e-stop latch, MPM corners, last 0 V.

Why: the card and its coils hold their outputs, heat and corners whichever process drives them, so they live in
one SQLite file per card beside its lock, read by every owner on open; no call waits long on a disk another
process holds. How: docs/internals/drivers.md."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from daqctl.drivers.ownership import _safe, lock_dir

#: Default bound on how long one call waits for another writer, s.
DEFAULT_TIMEOUT_S = 2.0
#: Addresses that name this machine: a gRPC link to them reaches a card in this PC.
_LOOPBACK = frozenset({"127.0.0.1", "localhost", "::1", "[::1]", "0.0.0.0"})


def this_host() -> str:
    """This machine's name, lower case (the host part of a local card's key)."""
    return (socket.gethostname() or "localhost").lower()


def card_key(device: str, grpc_address: str | None = None) -> str:
    """Names one card whatever the link: ``<host>/<device>``.

    The local library and a gRPC server on this machine (any loopback address) reach the same
    card, so both give this machine's name; a remote server gives its host as written.
    """
    host = this_host()
    if grpc_address:
        h = grpc_address.strip().lower()
        if h.startswith("["):
            h = h[1 : h.find("]")] if "]" in h else h[1:]
        elif h.count(":") == 1:
            h = h.split(":", 1)[0]
        if h not in _LOOPBACK and h != host:
            host = h
    return f"{host}/{device}"


class CardState:
    """The state file of one card.

    Args:
        key: :func:`card_key` of the card.
        directory: Where the lock files live (default :func:`lock_dir`).
    """

    HEAT = "heat"
    ESTOP = "estop"
    CORNERS = "corners"
    ZEROED = "zeroed"

    def __init__(self, key: str, directory: Path | None = None) -> None:
        self.key = key
        self.directory = directory or lock_dir()
        self.path = self.directory / f"{_safe(key)}.card.sqlite"

    @contextlib.contextmanager
    def _db(self, timeout_s: float) -> Iterator[sqlite3.Connection]:
        self.directory.mkdir(parents=True, exist_ok=True, mode=0o1777)
        if not self.path.exists():
            self._create_shared()
        db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
        try:
            db.execute("PRAGMA synchronous=FULL")
            db.execute("CREATE TABLE IF NOT EXISTS kv (key TEXT PRIMARY KEY, value TEXT NOT NULL, at REAL NOT NULL)")
            yield db
        finally:
            db.close()

    def _create_shared(self) -> None:
        """Create the file writable by every user, as the lock beside it is (the service's user, each CLI user).

        SQLite gives its rollback journal the database file's mode, so that is shared too.
        """
        with contextlib.suppress(FileExistsError):
            os.close(os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            with contextlib.suppress(OSError):  # the umask narrowed it; a file of another user's stays theirs
                os.chmod(self.path, 0o666)

    def get(self, name: str, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> Any:
        """The JSON value stored under ``name``, or ``None``.

        Raises:
            sqlite3.Error: the file cannot be read within ``timeout_s``.
        """
        with self._db(timeout_s) as db:
            row = db.execute("SELECT value FROM kv WHERE key = ?", (name,)).fetchone()
        if row is None:
            return None
        try:
            return json.loads(row[0])
        except ValueError:
            return {"unreadable": str(row[0])[:80]}

    def put(self, name: str, value: Any, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        """Store ``value`` (``None``: remove), committed and fsync'd when this returns.

        Raises:
            sqlite3.Error: another writer held the file for longer than ``timeout_s``.
        """
        with self._db(timeout_s) as db:
            if value is None:
                db.execute("DELETE FROM kv WHERE key = ?", (name,))
            else:
                text = json.dumps(value, sort_keys=True, allow_nan=False)
                db.execute(
                    "INSERT INTO kv (key, value, at) VALUES (?, ?, ?) "
                    "ON CONFLICT(key) DO UPDATE SET value = excluded.value, at = excluded.at",
                    (name, text, time.time()),
                )

    # ---- the typed faces -------------------------------------------------------------

    def estop_reason(self, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> str | None:
        """The latched e-stop's reason, or ``None`` when clear."""
        v = self.get(self.ESTOP, timeout_s=timeout_s)
        return None if v is None else str(v.get("reason", "e-stop") if isinstance(v, dict) else v)

    def set_estop(self, reason: str | None, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        """Latch (``reason``) or clear (``None``) the card's e-stop."""
        self.put(self.ESTOP, None if reason is None else {"reason": reason, "at": time.time()}, timeout_s=timeout_s)

    def corners(self, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> dict[str, str] | None:
        """The MPMs' corners last known, or ``None`` when unknown (never recorded, or lost in a crash).

        :meth:`corners_recorded` tells the two apart.
        """
        v = self.get(self.CORNERS, timeout_s=timeout_s)
        if not isinstance(v, dict) or not all(isinstance(k, str) and isinstance(c, str) for k, c in v.items()):
            return None
        return dict(v)

    def corners_recorded(self, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
        """Whether any owner recorded corners, known or unknown (a card never driven has none: the rig's hold)."""
        return self.get(self.CORNERS, timeout_s=timeout_s) is not None

    def set_corners(self, corners: dict[str, str] | None, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        """Record the corners (``None``: unknown, e.g. while a sequence is playing)."""
        self.put(self.CORNERS, corners if corners is not None else "unknown", timeout_s=timeout_s)

    def record_zeroed(self, at_wall_s: float, *, by: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        """Record that every channel of the card reached 0 V at ``at_wall_s`` (``by``: who wrote it)."""
        self.put(self.ZEROED, {"at": at_wall_s, "by": by}, timeout_s=timeout_s)

    def last_zeroed(self, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> tuple[float, str] | None:
        """When and by whom the outputs were last recorded at 0 V, or ``None``."""
        v = self.get(self.ZEROED, timeout_s=timeout_s)
        if not isinstance(v, dict) or not isinstance(v.get("at"), int | float):
            return None
        return float(v["at"]), str(v.get("by", "?"))
