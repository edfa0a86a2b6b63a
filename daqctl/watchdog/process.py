"""``daqctl watchdog``: wait for the end of the driving process, then zero every card it drove.

Spawned (a pipe on standard input) or standalone (``--listen``, a TCP connection), one session logic: the end of
its input is the driving process's death. It then zeros each card through the owner's link (every card of a rig
of several at once, so a dead link to one does not hold up the others) and records it in each card's state
file: the disk comes after the zero, never before. How: docs/internals/watchdog.md."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import socketserver
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from daqctl.drivers.card_state import CardState, card_key
from daqctl.errors import DaqctlError
from daqctl.terminal.logqueue import queued
from daqctl.watchdog.protocol import Arm, encode, read_command
from daqctl.watchdog.zeroing import Outcome, Target, target_for

log = logging.getLogger("daqctl.watchdog")

#: How long recording the zero (or the latch) may wait for the card's state file, s.
STATE_TIMEOUT_S = 2.0
#: Linux, spawned: how often an armed watchdog also looks at its driver in ``/proc``, s.
PROC_POLL_S = 0.005
#: After zeroing a driver seen dying, how long to wait for it to be gone (its pipe closed) and zero again, s.
GONE_WAIT_S = 10.0
#: ``SigPnd``/``ShdPnd`` bit of SIGKILL (signal 9).
_SIGKILL_BIT = 1 << 8


def dying(pid: int) -> bool:
    """Linux: whether process ``pid`` is certain to die or gone: a SIGKILL pending, exiting, or no longer there.

    Why besides the pipe: the kernel closes a killed process's files only once every one of its
    threads has been scheduled to exit and its memory is torn down; for a service of dozens of
    threads on a loaded machine that is hundreds of milliseconds, while the SIGKILL itself is
    pending (and cannot be caught) from the moment it is sent. Elsewhere (no ``/proc``), or when
    it cannot be read, ``False``: the pipe alone tells.
    """
    try:
        with open(f"/proc/{pid}/status", "rb") as f:
            status = f.read()
    except FileNotFoundError:
        return sys.platform.startswith("linux")
    except OSError:
        return False
    for line in status.splitlines():
        key, _, value = line.partition(b":")
        if key == b"State" and value.strip()[:1] in (b"Z", b"X"):
            return True
        if key in (b"SigPnd", b"ShdPnd"):
            try:
                if int(value.strip(), 16) & _SIGKILL_BIT:
                    return True
            except ValueError:
                return False
    return False


class Lines(Protocol):
    """Where commands arrive: standard input, or a socket's file."""

    def readline(self, size: int = -1, /) -> bytes:
        """One line, ``b""`` at the end."""
        ...


class Session:
    """One driving process: its commands until its end, then the zero if it was armed.

    Args:
        reader: Where the commands arrive (its end of file is the death of the driving process).
        send: Writes one answer.
        where: Who is at the other end (the log).
        make_target: Builds the card to zero from an ``arm`` (tests may pass another link).
    """

    def __init__(
        self,
        reader: Lines,
        send: Callable[[dict[str, Any]], None],
        *,
        where: str,
        make_target: Callable[[Arm], Target] = target_for,
    ) -> None:
        self.reader = reader
        self.send = send
        self.where = where
        self.make_target = make_target
        #: The cards armed for (one, or every card of a rig of several), and their targets, in that order.
        self.arms: list[Arm] = []
        self.targets: list[Target] = []
        self._lock = threading.Lock()
        self._ended = False

    @property
    def arm(self) -> Arm | None:
        """The first card armed for (the master), or ``None``."""
        return self.arms[0] if self.arms else None

    @property
    def armed(self) -> bool:
        """Whether a death now would zero a card."""
        return bool(self.targets)

    def run(self, *, driver_dying: Callable[[int], bool] | None = None) -> str:
        """Serve commands until the end of input; returns ``idle``, ``zeroed``, ``gone`` or ``failed``.

        ``driver_dying``: also asked, every :data:`PROC_POLL_S` while armed, whether the driving
        process (the arm's pid) is certain to die; the end comes then, if before the pipe's.
        """
        ended = threading.Event()

        def read() -> None:
            for line in iter(self.reader.readline, b""):
                if not line.endswith(b"\n"):
                    break  # a line cut short: its writer died mid-write
                self._command(line)
            ended.set()

        if driver_dying is None:
            read()
            return self._after_end()
        threading.Thread(target=read, name="watchdog-commands", daemon=True).start()
        while not ended.wait(PROC_POLL_S):
            arm = self.arm
            if arm is not None and self.armed and driver_dying(arm.pid):
                log.warning("%s (pid %d) has a SIGKILL pending or is exiting", arm.program, arm.pid)
                return self._after_end(until_gone=lambda: ended.wait(GONE_WAIT_S))
        return self._after_end()

    def _reply(self, message: dict[str, Any]) -> None:
        try:
            self.send(message)
        except OSError:
            log.debug("could not answer %s", self.where, exc_info=True)

    def _command(self, line: bytes) -> None:
        with self._lock:
            if not self._ended:
                self._command_locked(line)

    def _command_locked(self, line: bytes) -> None:
        try:
            cmd = read_command(line)
        except DaqctlError as e:
            self._reply({"error": e.message})
            return
        if cmd.ping is not None:
            self._reply({"pong": cmd.ping, "armed": self.armed})
        elif cmd.disarm:
            self._drop_target()
            self.arms = []
            log.info("disarmed by %s: its outputs are its own to zero", self.where)
            self._reply({"disarmed": True})
        else:
            self._drop_target()
            self.arms = []
            arms = cmd.arms()
            targets: list[Target] = []
            for arm in arms:  # all or none: one card it cannot reach, and it guards none
                try:
                    target = self.make_target(arm)
                    targets.append(target)
                    target.prepare()
                except Exception as e:
                    log.error("cannot arm for %s on %s: %s", arm.device, arm.grpc or "local NI-DAQmx", e)
                    for t in targets:
                        t.close()
                    self._reply({"error": f"cannot reach {arm.device} on {arm.grpc or 'local NI-DAQmx'}: {e}"})
                    return
            self.arms, self.targets = arms, targets
            for arm in arms:
                log.info(
                    "armed: %s (pid %d) drives %s on %s as %r",
                    arm.program,
                    arm.pid,
                    arm.device,
                    arm.grpc or "local NI-DAQmx",
                    arm.owner,
                )
            owners = [a.owner for a in arms]
            self._reply({"armed": owners[0] if cmd.arm is not None else owners})

    def _drop_target(self) -> None:
        targets, self.targets = self.targets, []
        for target in targets:
            target.close()

    def _after_end(self, *, until_gone: Callable[[], bool] | None = None) -> str:
        """Zero the card if armed. ``until_gone``: the driver was seen dying, not yet gone; wait
        for it (``True`` once gone) and zero once more, for an RPC it sent before its death may
        reach the server after the first zero (a write, a start)."""
        with self._lock:
            self._ended = True  # what is still in the pipe after the end changes nothing
            return self._after_end_locked(until_gone)

    def _after_end_locked(self, until_gone: Callable[[], bool] | None) -> str:
        arms, targets = list(self.arms), list(self.targets)
        if not arms or not targets:
            log.info("%s closed its end, disarmed: nothing to do", self.where)
            return "idle"
        t_end = time.time()
        first = arms[0]
        log.warning(
            "%s (pid %d) is gone while driving %s (its end seen at %.3f): aborting its generation, writing 0 V",
            first.program,
            first.pid,
            ", ".join(a.device for a in arms),
            t_end,
        )
        try:
            outcomes = _zero_every_card(arms, targets)
            if until_gone is not None and any(r[0] == "zeroed" for r in outcomes.values()):
                for arm in arms:
                    o, t, _ = outcomes[arm.device]
                    if o == "zeroed":
                        log.warning(
                            "%s: every channel at 0 V, %.1f ms after %s's death was seen",
                            arm.device,
                            (t - t_end) * 1000.0,
                            self.where,
                        )
                if until_gone():
                    # Once it is gone nothing of it can land after this one ("gone": its next owner
                    # has reclaimed the card since, and zeroed it; the first zero stands).
                    again = _zero_every_card(arms, targets)
                    for device, result in again.items():
                        if result[0] == "zeroed" and outcomes[device][0] == "zeroed":
                            outcomes[device] = result
                else:
                    log.error("%s (pid %d) is not gone after %g s", first.program, first.pid, GONE_WAIT_S)
        finally:
            self._drop_target()
        failed = [a for a in arms if outcomes[a.device][0] == "failed"]
        for arm in arms:
            outcome, t_zero, why = outcomes[arm.device]
            state = CardState(card_key(arm.device, arm.grpc), Path(arm.lock_dir))
            if outcome == "failed":
                reason = (
                    f"watchdog: 0 V could not be written to {arm.device} after {arm.program} (pid {arm.pid}) "
                    f"died: {why}"
                )
                log.error("%s; the outputs are unknown: switch the converters off", reason)
                with contextlib.suppress(Exception):
                    state.set_estop(reason, timeout_s=STATE_TIMEOUT_S)
                if arm is not first:
                    # The rig's own state is the master's (its heat, latch, corners): the next owner of
                    # the rig reads that one, so the latch is there too.
                    rig_state = CardState(card_key(first.device, first.grpc), Path(first.lock_dir))
                    with contextlib.suppress(Exception):
                        rig_state.set_estop(reason, timeout_s=STATE_TIMEOUT_S)
                continue
            if outcome == "gone":
                log.warning("%s was taken by another owner before the watchdog: its open zeroed it", arm.device)
                continue
            log.warning(
                "%s: every channel at 0 V, %.1f ms after %s's end was seen",
                arm.device,
                (t_zero - t_end) * 1000.0,
                self.where,
            )
            try:
                state.record_zeroed(t_zero, by="watchdog", timeout_s=STATE_TIMEOUT_S)
            except Exception as e:  # the zero stands; the next owner then counts the heat until its own open
                log.error("could not record the 0 V in %s: %s", state.path, e)
        if failed:
            return "failed"
        return "gone" if all(outcomes[a.device][0] == "gone" for a in arms) else "zeroed"


def _zero_every_card(arms: list[Arm], targets: list[Target]) -> dict[str, tuple[str, float, str]]:
    """Abort and zero every card at once (one thread a card; a lone card in this thread).

    A card whose link is dead waits out its own deadlines (a couple of RPCs, seconds) without holding
    up the others' zeros. Returns each card's outcome (``zeroed``, ``gone`` or ``failed``), when it
    was known, and why it failed (empty otherwise).
    """
    results: dict[str, tuple[str, float, str]] = {}

    def zero(arm: Arm, target: Target) -> None:
        try:
            outcome: Outcome = target.zero()
            results[arm.device] = (outcome, time.time(), "")
        except Exception as e:
            results[arm.device] = ("failed", time.time(), str(e))

    if len(arms) == 1:
        zero(arms[0], targets[0])
    else:
        threads = [
            threading.Thread(target=zero, args=(a, t), name=f"watchdog-zero-{a.device}", daemon=True)
            for a, t in zip(arms, targets, strict=True)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()  # each target's RPCs have their own deadlines
    return results


def _ignore_signals(session: Callable[[], bool]) -> None:
    """SIGINT ignored; SIGTERM ignored while ``session()`` says armed, else it ends the process."""

    def on_term(signum: int, frame: Any) -> None:
        if session():
            log.warning("SIGTERM while armed: staying until the driving process is gone")
            return
        raise SystemExit(0)

    with contextlib.suppress(ValueError, OSError):  # not the main thread, or no such signal here
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, on_term)


def run_spawned() -> int:
    """Spawned mode: one session on standard input/output; exits when it is done."""
    out = sys.stdout.buffer
    lock = threading.Lock()

    def send(message: dict[str, Any]) -> None:
        with lock:
            out.write(encode(message))
            out.flush()

    parent = os.getppid()
    session = Session(sys.stdin.buffer, send, where=f"the driving process (parent pid {parent})")
    _ignore_signals(lambda: session.armed)
    send({"ready": {"pid": os.getpid()}})
    # Only its own parent, the process holding the pipe, is looked at in /proc.
    outcome = session.run(driver_dying=lambda pid: pid == parent and dying(pid))
    return 1 if outcome == "failed" else 0


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        peer = f"{self.client_address[0]}:{self.client_address[1]}"
        lock = threading.Lock()

        def send(message: dict[str, Any]) -> None:
            with lock:
                self.wfile.write(encode(message))
                self.wfile.flush()

        session = Session(self.rfile, send, where=f"the driving process at {peer}")
        _SESSIONS.add(session)
        try:
            send({"ready": {"pid": os.getpid()}})
            session.run()
        finally:
            _SESSIONS.discard(session)


_SESSIONS: set[Session] = set()


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


def run_listening(address: str) -> int:
    """Standalone mode: a session per connection on ``address`` (``host:port``); serves until stopped."""
    host, _, port = address.rpartition(":")
    with _Server((host.strip("[]") or "127.0.0.1", int(port)), _Handler) as server:
        _ignore_signals(lambda: any(s.armed for s in _SESSIONS))
        log.warning("listening on %s:%d", *server.server_address[:2])
        server.serve_forever(poll_interval=0.5)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``daqctl watchdog [--listen HOST:PORT]``."""
    p = argparse.ArgumentParser(prog="daqctl watchdog", description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_arguments(p)
    return run(p.parse_args(argv))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``daqctl watchdog`` flags (the CLI adds them to its subcommand)."""
    p.add_argument(
        "--listen",
        metavar="HOST:PORT",
        help="run on its own (systemd, a Windows service): a driving process connects here; keeps serving",
    )
    p.add_argument("--log-level", dest="log_level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def run(args: argparse.Namespace) -> int:
    """Run in the mode the flags ask for; logs go to standard error, one line each.

    Through a queue (:func:`daqctl.terminal.logqueue.queued`): the line that says the driving
    process is gone is written beside the zero, never before it on a stderr that may be stalled.
    """
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"daqctl watchdog[{os.getpid()}] %(levelname)s %(message)s"))
    log.addHandler(queued(handler))
    log.setLevel(args.log_level)
    log.propagate = False
    if args.listen:
        return run_listening(args.listen)
    return run_spawned()


if __name__ == "__main__":
    sys.exit(main())
