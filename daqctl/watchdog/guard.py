"""The driving process's end of its dead-man watchdog: spawn it, arm it, disarm it, ask it.

No live, armed watchdog, nothing is played; the e-stop never asks it anything. It runs in a session or process
group of its own, so a Ctrl-C does not take it along. How: docs/internals/watchdog.md."""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import IO, Any

from daqctl.drivers.ownership import lock_dir
from daqctl.errors import DaqctlError, DaqError
from daqctl.watchdog.protocol import encode, read_reply

log = logging.getLogger(__name__)

#: How long a spawned watchdog may take to say ``ready`` (it imports nidaqmx and grpc), s.
READY_TIMEOUT_S = 60.0
#: How long arming may take (connect, attach the owner's sessions), s.
ARM_TIMEOUT_S = 20.0
#: How long a ping or a disarm may take before the watchdog counts as down, s.
REPLY_TIMEOUT_S = 5.0
#: How long a disarmed watchdog may take to exit after its input closes, s.
EXIT_WAIT_S = 5.0


class WatchdogDown(DaqError):
    """No live, armed dead-man watchdog: nothing is played (the e-stop works without it)."""


def _refusal(why: str) -> WatchdogDown:
    return WatchdogDown(
        f"no live dead-man watchdog ({why}): nothing is played until one guards the card; the e-stop works "
        "without it. Check `daqctl doctor`; a standalone one runs as `daqctl watchdog --listen HOST:PORT`",
        code="watchdog.down",
    )


class Watchdog:
    """A connection to one dead-man watchdog (spawned child or standalone server).

    Build it with :meth:`spawn` or :meth:`connect`.
    """

    def __init__(
        self,
        send: Callable[[bytes], None],
        stream: IO[bytes],
        close: Callable[[], None],
        *,
        describe: str,
        proc: subprocess.Popen[bytes] | None = None,
    ) -> None:
        self._send = send
        self._close = close
        self.describe = describe
        self.proc = proc
        self.pid: int | None = proc.pid if proc is not None else None
        self._replies: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._armed_owner: str | None = None
        self._down: str | None = None
        self._pings = 0
        self._closing = False
        #: Called with why, on the reader thread, when the watchdog is found gone (not after :meth:`close`).
        self.on_down: Callable[[str], None] | None = None
        self._reader = threading.Thread(target=self._read, args=(stream,), name="daqctl-watchdog-reader", daemon=True)
        self._reader.start()

    # ---- building ------------------------------------------------------------------------

    @classmethod
    def spawn(cls, *, log_level: str = "WARNING", python: str = sys.executable) -> Watchdog:
        """Start ``daqctl watchdog`` as a child on a pipe; it says ``ready`` once it has imported nidaqmx."""
        kwargs: dict[str, Any] = {}
        if os.name == "nt":
            kwargs["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP  # type: ignore[attr-defined]  # Windows only
        else:
            kwargs["start_new_session"] = True
        proc = subprocess.Popen(
            [python, "-m", "daqctl.watchdog", "--log-level", log_level],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            close_fds=True,
            **kwargs,
        )
        assert proc.stdin is not None and proc.stdout is not None
        stdin = proc.stdin

        def send(data: bytes) -> None:
            stdin.write(data)
            stdin.flush()

        return cls(send, proc.stdout, stdin.close, describe=f"daqctl watchdog (pid {proc.pid})", proc=proc)

    @classmethod
    def connect(cls, address: str, *, timeout_s: float = 5.0) -> Watchdog:
        """Connect to a standalone ``daqctl watchdog --listen`` at ``host:port``.

        Raises:
            WatchdogDown: nothing answers there.
        """
        host, _, port = address.rpartition(":")
        try:
            sock = socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=timeout_s)
        except (OSError, ValueError) as e:
            raise _refusal(f"none listening at {address}: {e}") from None
        sock.settimeout(None)
        stream = sock.makefile("rb")

        def close() -> None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_WR)
            sock.close()

        return cls(sock.sendall, stream, close, describe=f"daqctl watchdog at {address}")

    # ---- the conversation ------------------------------------------------------------------

    def _read(self, stream: IO[bytes]) -> None:
        for line in iter(stream.readline, b""):
            try:
                reply = read_reply(line)
            except DaqctlError as e:
                log.error("%s said something unreadable: %s", self.describe, e)
                continue
            if "ready" in reply and not self._ready.is_set():
                self._ready.set()
                continue
            self._replies.put(reply)
        with contextlib.suppress(OSError):
            stream.close()
        code = self.proc.poll() if self.proc is not None else None
        self._down = self._down or (f"{self.describe} exited" + (f" with status {code}" if code is not None else ""))
        self._armed_owner = None
        self._replies.put(None)
        self._ready.set()  # whoever waits for it learns the end instead
        if not self._closing:
            log.error("%s is gone: nothing is played until one runs", self.describe)
            callback = self.on_down
            if callback is not None:
                try:
                    callback(self._down)
                except Exception:
                    log.exception("the watchdog's on_down callback failed")

    def _next(self, timeout_s: float, what: str) -> dict[str, Any]:
        try:
            reply = self._replies.get(timeout=timeout_s)
        except queue.Empty:
            self._down = self._down or f"{self.describe} did not answer {what} within {timeout_s:g} s"
            raise _refusal(self._down) from None
        if reply is None:
            self._replies.put(None)  # the end stays visible to the next caller
            raise _refusal(self._down or f"{self.describe} is gone")
        return reply

    def _request(self, message: dict[str, Any], what: str, timeout_s: float) -> dict[str, Any]:
        with self._lock:
            if self._down is not None:
                raise _refusal(self._down)
            if not self._ready.wait(READY_TIMEOUT_S):
                self._down = f"{self.describe} did not start within {READY_TIMEOUT_S:g} s"
            if self._down is not None:
                raise _refusal(self._down)
            try:
                self._send(encode(message))
            except OSError as e:
                self._down = f"{self.describe}: its pipe is broken ({e})"
                raise _refusal(self._down) from None
            reply = self._next(timeout_s, what)
        if "error" in reply:
            raise DaqError(f"{self.describe}: {reply['error']}", code="watchdog.refused")
        return reply

    def arm(self, driver: Any) -> None:
        """Tell the watchdog who drives which card through which link.

        ``driver``: an open NidaqmxDriver, or a card set of them (its ``cards``): then every card is
        armed in one command, all or none, and one death zeros them all.

        Raises:
            WatchdogDown: it is gone or did not answer. DaqError: it could not reach the card's sessions.
        """
        drivers = card_drivers(driver)
        arms = [arm_of(d) for d in drivers]
        owners = [a["owner"] for a in arms]
        if len(arms) == 1:
            reply = self._request({"arm": arms[0]}, "arm", ARM_TIMEOUT_S)
            armed_ok = reply.get("armed") == owners[0]
        else:
            reply = self._request({"arm_cards": arms}, "arm", ARM_TIMEOUT_S)
            armed_ok = reply.get("armed") == owners
        if not armed_ok:
            raise DaqError(f"{self.describe} answered the arm with {reply}", code="watchdog.arm")
        self._armed_owner = owners[0]
        log.info("%s guards %s as %r", self.describe, ", ".join(d.device for d in drivers), owners)

    def disarm(self) -> None:
        """The outputs are confirmed at 0 V and the card is given back: a death from now on is no emergency."""
        if self._armed_owner is None:
            return
        self._request({"disarm": True}, "disarm", REPLY_TIMEOUT_S)
        self._armed_owner = None

    def require_live(self) -> None:
        """Raise unless the watchdog answers now (bounded) and is armed.

        Raises:
            WatchdogDown: gone, hung, or never armed.
        """
        if self._down is not None:
            raise _refusal(self._down)
        if self._armed_owner is None:
            raise _refusal(f"{self.describe} is not armed for this card")
        self._pings += 1
        reply = self._request({"ping": self._pings}, "a ping", REPLY_TIMEOUT_S)
        if reply.get("pong") != self._pings or reply.get("armed") is not True:
            raise _refusal(f"{self.describe} answered {reply}")

    def status(self) -> dict[str, Any]:
        """What is known without asking (``/health``; never blocks): ``state``, ``pid``, ``detail``."""
        if self._down is None and self.proc is not None and self.proc.poll() is not None:
            self._down = f"{self.describe} exited with status {self.proc.returncode}"
        if self._down is not None:
            state, detail = "down", self._down
        elif self._armed_owner is not None:
            state, detail = "armed", f"{self.describe} zeros the card if this process dies"
        else:
            state, detail = "starting", f"{self.describe} is not armed yet"
        return {"state": state, "pid": self.pid, "detail": detail}

    def close(self) -> None:
        """Close our end (a disarmed watchdog then exits; an armed one zeros the card) and reap a child."""
        self._closing = True
        try:
            self._close()
        except OSError:
            log.debug("closing the watchdog's pipe", exc_info=True)
        if self.proc is not None:
            deadline = time.monotonic() + EXIT_WAIT_S
            while self.proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
        self._reader.join(timeout=EXIT_WAIT_S)


def card_drivers(driver: Any) -> list[Any]:
    """The NI drivers behind ``driver``: each card of a card set (its ``cards``), or ``driver`` itself."""
    cards = getattr(driver, "cards", None)
    if isinstance(cards, tuple | list):
        return [c.driver for c in cards]
    return [driver]


def arm_of(driver: Any) -> dict[str, Any]:
    """The ``arm`` of one open NidaqmxDriver: its card, its owner, its link."""
    owner = driver.owner
    if owner is None:
        raise DaqError(f"the driver of {driver.device} is not open: nothing to guard", code="watchdog.arm")
    link = driver.link
    tls = None
    if link is not None and link.tls is not None:
        t = link.tls
        tls = {"ca": str(t.ca_path), "cert": t.cert_path and str(t.cert_path), "key": t.key_path and str(t.key_path)}
    caps = driver.capabilities
    return {
        "device": driver.device,
        "owner": owner.id,
        "grpc": link.address if link is not None else None,
        "tls": tls,
        "channels": list(caps.channels),
        "min_v": caps.min_v,
        "max_v": caps.max_v,
        "lock_dir": str(driver.lock_directory or lock_dir()),
        "lock_key": driver.device_key,
        "pid": os.getpid(),
        "program": driver.program,
    }


class Unavailable:
    """Stands in for a watchdog that could not be started or reached: every play is refused, with why."""

    def __init__(self, why: str) -> None:
        self.why = why
        self.on_down: Callable[[str], None] | None = None

    def arm(self, driver: Any) -> None:
        """Nothing to arm."""

    def disarm(self) -> None:
        """Nothing to disarm."""

    def require_live(self) -> None:
        """Always refuses."""
        raise _refusal(self.why)

    def status(self) -> dict[str, Any]:
        """Down, with why."""
        return {"state": "down", "pid": None, "detail": self.why}

    def close(self) -> None:
        """Nothing to close."""


#: Where a CLI command or the service finds its watchdog: ``spawn`` (default) or a standalone one's ``host:port``.
WATCHDOG_ENV = "DAQCTL_WATCHDOG"


def start_watchdog(where: str | None = None) -> Watchdog | Unavailable:
    """The watchdog ``where`` (default ``$DAQCTL_WATCHDOG``, else ``spawn``) says; never raises.

    ``spawn``: a child of this process; ``host:port``: a standalone ``daqctl watchdog --listen``.
    """
    where = where or os.environ.get(WATCHDOG_ENV) or "spawn"
    try:
        if where == "spawn":
            return Watchdog.spawn()
        return Watchdog.connect(where)
    except (OSError, DaqctlError) as e:
        why = e.message if isinstance(e, DaqctlError) else f"cannot start daqctl watchdog: {e}"
        log.error("%s: every play on the card is refused", why)
        return Unavailable(why)


def check(driver: Any, where: str | None = None) -> tuple[bool, str]:
    """``daqctl doctor``: start the watchdog the service would use, arm it on ``driver`` (open; a card set: every
    card), ask it, disarm it.

    Returns:
        Whether it works, and one line saying what was found.
    """
    watchdog = start_watchdog(where)
    try:
        watchdog.arm(driver)
        watchdog.require_live()
        watchdog.disarm()
    except DaqctlError as e:
        return False, f"{e.message}"
    finally:
        watchdog.close()
    drivers = card_drivers(driver)
    link = drivers[0].link.address if drivers[0].link is not None else "the local NI-DAQmx library"
    who = watchdog.describe if isinstance(watchdog, Watchdog) else "the watchdog"
    devices = ", ".join(f"{d.device}'s" for d in drivers)
    return True, f"{who} armed on {devices} sessions through {link}, answered, disarmed"
