"""One owner of a card at a time, whichever link it uses: who owns it, and the local lock that proves it.

The evidence, strongest first: the OS lock on a file per card (:class:`DeviceLock`), NI's reservation and the
session names across machines, the service's journal (:class:`OwnerJournal`), and NI-DAQmx's reservation of the
channels. A provably gone owner's sessions are reclaimed; any other is refused unless taken over.
How: docs/internals/drivers.md."""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import sys
import tempfile
import threading
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Protocol

from daqctl.errors import DaqError

#: Environment variable naming the directory of the per-card lock files.
LOCK_DIR_ENV = "DAQCTL_LOCK_DIR"


class CardInUse(DaqError):
    """Another owner holds the card; nothing was written to it."""


def _safe(text: str) -> str:
    """Letters, digits and dashes only: NI-DAQmx task names allow those, spaces and inner underscores."""
    return re.sub(r"[^A-Za-z0-9-]+", "-", text).strip("-") or "x"


@dataclass(frozen=True)
class Owner:
    """Who drives a card: host, program, rig, process, a random part; ``id`` names it everywhere."""

    id: str
    host: str
    program: str
    rig: str
    pid: int
    since: str

    @classmethod
    def new(cls, *, program: str, rig: str) -> Owner:
        """This process, as an owner (a new random part each time: two opens never share an id)."""
        host = socket.gethostname() or "host"
        pid = os.getpid()
        nonce = uuid.uuid4().hex[:8]
        oid = f"{_safe(host)} {_safe(rig)} p{pid} {nonce}"
        since = datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")
        return cls(id=oid, host=host, program=program, rig=rig, pid=pid, since=since)

    def describe(self) -> str:
        """For a person: ``daqctl serve on labpc (rig daa-2x2, pid 1234) since …``."""
        return f"{self.program} on {self.host} (rig {self.rig}, pid {self.pid}) since {self.since}"

    def to_json(self) -> str:
        """The record as one JSON line."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Owner | None:
        """A record written by :meth:`to_json`, or ``None`` if it is not one."""
        try:
            d = json.loads(text)
            return cls(
                id=str(d["id"]),
                host=str(d["host"]),
                program=str(d["program"]),
                rig=str(d["rig"]),
                pid=int(d["pid"]),
                since=str(d["since"]),
            )
        except (ValueError, KeyError, TypeError):
            return None


class OwnerJournal(Protocol):
    """Where a long-lived owner (the service) keeps the owner id it used, across its own crashes."""

    def nidaqmx_owner(self, device_key: str) -> str | None:
        """The owner id recorded for ``device_key``, if any."""
        ...

    def set_nidaqmx_owner(self, device_key: str, owner_id: str | None) -> None:
        """Record (``None``: forget) the owner id for ``device_key``; committed before it returns."""
        ...


def lock_dir() -> Path:
    """Where the per-card lock files live, shared by every user of this machine.

    ``$DAQCTL_LOCK_DIR`` if set; else ``%PROGRAMDATA%\\daqctl\\locks`` on Windows (the
    per-user temp folder would hide one user's lock from another) and
    ``<tmp>/daqctl-locks`` elsewhere.
    """
    env = os.environ.get(LOCK_DIR_ENV)
    if env:
        return Path(env)
    if sys.platform == "win32":
        return Path(os.environ.get("PROGRAMDATA", tempfile.gettempdir())) / "daqctl" / "locks"
    return Path(tempfile.gettempdir()) / "daqctl-locks"


class DeviceLock:
    """The OS lock on one file per card, and the owner record beside it.

    Args:
        key: Names the card whatever the link (:func:`~daqctl.drivers.card_state.card_key`), e.g. ``labpc/Dev1``.
        directory: Lock directory (default :func:`lock_dir`).
    """

    def __init__(self, key: str, directory: Path | None = None) -> None:
        from filelock import FileLock

        self.key = key
        self.directory = directory or lock_dir()
        stem = _safe(key)
        self.path = self.directory / f"{stem}.lock"
        self.record_path = self.directory / f"{stem}.owner.json"
        self._lock = FileLock(str(self.path), timeout=0, mode=0o666)
        #: The owner the record named when the lock was taken: provably gone.
        self.previous: Owner | None = None

    def acquire(self, owner: Owner) -> None:
        """Take the lock now or refuse; then record ``owner`` beside it.

        Raises:
            CardInUse: another live process on this machine holds it (named when it recorded itself).
            DaqError: the lock directory cannot be used (``daq.lock``).
        """
        from filelock import Timeout

        try:
            self.directory.mkdir(parents=True, exist_ok=True, mode=0o1777)
            self._lock.acquire(timeout=0)
        except Timeout:
            holder = self._read()
            who = holder.describe() if holder is not None else "another process on this machine"
            raise CardInUse(f"in use by {who}", code="daq.in_use") from None
        except OSError as e:
            raise DaqError(
                f"cannot take the lock file {self.path}: {e.strerror or e} (set {LOCK_DIR_ENV} to a shared, "
                "writable directory)",
                code="daq.lock",
            ) from None
        self.previous = self._read()
        try:
            tmp = self.record_path.with_suffix(".tmp")
            tmp.write_text(owner.to_json(), encoding="utf-8")
            os.replace(tmp, self.record_path)
        except OSError:
            self.release(forget=False)
            raise

    def release(self, *, forget: bool = True) -> None:
        """Drop the lock; ``forget``: also the record (a clean exit leaves nothing to reclaim)."""
        if forget:
            with contextlib.suppress(OSError):
                self.record_path.unlink(missing_ok=True)
        if self._lock.is_locked:
            self._lock.release(force=True)

    def _read(self) -> Owner | None:
        try:
            return Owner.from_json(self.record_path.read_text(encoding="utf-8"))
        except OSError:
            return None


class CardLocks:
    """The locks of every card of a rig, taken together: all or none.

    The first card of the set to open takes every card's lock at once (its own owner each); a card
    held elsewhere releases what was taken and refuses the set naming that card, before any card is
    touched. The others then find theirs taken. When a card gives its lock back while others have
    not claimed theirs (an open of the set failed part way), those are given back too.

    Args:
        keys: Each card's device name and lock key (:func:`~daqctl.drivers.card_state.card_key`), master first.
        directory: The lock directory (default :func:`lock_dir`).
    """

    def __init__(self, keys: list[tuple[str, str]], directory: Path | None = None) -> None:
        self.keys = list(keys)
        self.directory = directory
        self._held: dict[str, tuple[Owner, DeviceLock]] = {}
        self._claimed: set[str] = set()
        self._mutex = threading.Lock()

    def take(self, device: str, new_owner: Callable[[], Owner]) -> tuple[Owner, DeviceLock]:
        """``device``'s owner and lock, every card's lock being taken first if none is held.

        Raises:
            CardInUse: a card's lock is held by another live process (named); none is held after.
            DaqError: the lock directory cannot be used (``daq.lock``).
        """
        with self._mutex:
            if device not in self._held:
                # None held: every card's, all or none. Others held (this card alone was closed and
                # opens again): its own.
                keys = [(d, k) for d, k in self.keys if d == device] if self._held else self.keys
                taken: dict[str, tuple[Owner, DeviceLock]] = {}
                try:
                    for dev, key in keys:
                        owner, lock = new_owner(), DeviceLock(key, self.directory)
                        try:
                            lock.acquire(owner)
                        except CardInUse as e:
                            names = ", ".join(d for d, _ in self.keys)
                            raise CardInUse(
                                f"card {dev} is {e.message}; none of the rig's cards ({names}) was taken",
                                code=e.code,
                            ) from None
                        taken[dev] = (owner, lock)
                except BaseException:
                    for _, lock in taken.values():
                        lock.release(forget=True)
                    raise
                self._held.update(taken)
            self._claimed.add(device)
            return self._held[device]

    def given_back(self, device: str) -> None:
        """``device``'s driver released its lock; the unclaimed ones go too (the set did not open whole)."""
        with self._mutex:
            self._claimed.discard(device)
            self._held.pop(device, None)
            for dev in [d for d in self._held if d not in self._claimed]:
                self._held.pop(dev)[1].release(forget=True)
