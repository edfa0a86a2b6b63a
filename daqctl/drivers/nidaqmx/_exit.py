"""Process exit: zero every open driver at interpreter exit and on SIGTERM/SIGINT.

A driver registers itself once open (with ``exit_handlers``); the handlers are installed
once per process, and the signals' previous handlers still run after the zero.
"""

from __future__ import annotations

import atexit
import logging
import signal
import threading
import weakref
from types import FrameType
from typing import Any, Protocol

log = logging.getLogger("daqctl.drivers.nidaqmx.driver")  # the driver's records, whoever writes them


class Zeroable(Protocol):
    """An open driver, as the exit handlers see it."""

    #: The card's DAQmx device name.
    device: str

    def abort(self) -> None:
        """Abort any generation and write 0 V to every channel."""
        ...


_open_drivers: weakref.WeakSet[Zeroable] = weakref.WeakSet()
_handlers_lock = threading.Lock()
_handlers_installed = False
_previous_handlers: dict[int, Any] = {}


def register(driver: Zeroable) -> None:
    """Zero ``driver`` at exit and on SIGTERM/SIGINT until :func:`unregister`."""
    global _handlers_installed
    _open_drivers.add(driver)
    with _handlers_lock:
        if _handlers_installed:
            return
        _handlers_installed = True
        atexit.register(zero_all_drivers)
        if threading.current_thread() is not threading.main_thread():
            log.warning("driver opened outside the main thread: no SIGTERM/SIGINT handler installed (atexit only)")
            return
        for sig in (signal.SIGTERM, signal.SIGINT):
            _previous_handlers[sig] = signal.getsignal(sig)
            signal.signal(sig, _on_signal)


def unregister(driver: Zeroable) -> None:
    """Forget ``driver`` (closed)."""
    _open_drivers.discard(driver)


def zero_all_drivers() -> None:
    """Abort and zero every open driver (atexit, signals); never raises."""
    for driver in list(_open_drivers):
        try:
            driver.abort()
        except Exception:  # at exit there is no one left to tell but the log
            log.exception("could not zero %s at exit", driver.device)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    log.warning("signal %d: zeroing every open DAQ output", signum)
    zero_all_drivers()
    previous = _previous_handlers.get(signum)
    if callable(previous):
        previous(signum, frame)  # e.g. Python's SIGINT handler raises KeyboardInterrupt
    elif previous == signal.SIG_IGN:
        return
    else:
        raise SystemExit(128 + signum)
