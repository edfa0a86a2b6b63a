"""The e-stop's zero: abort and 0 V on a thread of its own, and what it achieved.

Lock-free for the caller and free of I/O: the only lock guards the bookkeeping of the zero under
way (never a hardware call), so an e-stop never waits for the DAQ thread, a lock it holds or a
hardware call that hangs. See docs/internals/control.md.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

from daqctl.control.player import Outputs, OutputState, StartGate, zero_outputs
from daqctl.drivers.base import AnalogOutput

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EStopOutcome:
    """What an e-stop achieved within the time it may take.

    Attributes:
        outputs: ``zero`` when the abort and the 0 V write succeeded in time; ``unknown`` when
            the zero failed, is still running (a hung hardware call) or a start was in flight.
        zeroed_s: Seconds from the call to the confirmed 0 V (``None`` unless ``zero``).
        zero_error: Why the outputs are not known to be zero, if they are not.
    """

    outputs: Outputs
    zeroed_s: float | None
    zero_error: str | None = None


class Zeroing:
    """Aborts and writes 0 V on a daemon thread per request, sharing the zero already under way.

    Args:
        driver: The card.
        outputs: What the outputs are known to be (the zero records its outcome there).
        current_gate: The start gate of the sequence being prepared or played, if any; read
            (one attribute read) on the zero's thread, when it runs.
    """

    def __init__(
        self, driver: AnalogOutput, outputs: OutputState, current_gate: Callable[[], StartGate | None]
    ) -> None:
        self._driver = driver
        self._outputs = outputs
        self._current_gate = current_gate
        self._lock = threading.Lock()
        self._zeroing: Future[bool] | None = None
        #: Seconds from the last e-stop confirmed at 0 V to that 0 V (``None`` before one).
        self.last_estop_to_zero_s: float | None = None

    def request(self) -> Future[bool]:
        """Abort and write 0 V on a thread of its own; the future says whether the 0 V write succeeded.

        A zero already under way is shared rather than queued behind: a hung hardware call
        holds one thread, not every e-stop after it. The thread is a daemon, so a call that
        never returns cannot keep the process from exiting.
        """
        with self._lock:
            fut = self._zeroing
            if fut is not None and not fut.done():
                return fut
            fut = Future()
            fut.set_running_or_notify_cancel()
            self._zeroing = fut
            self._outputs.failed()  # "unknown" from the request until the zero says otherwise
        threading.Thread(target=self._zero_into, args=(fut,), name="daqctl-estop-zero", daemon=True).start()
        return fut

    def _zero_into(self, fut: Future[bool]) -> None:
        try:
            gate = self._current_gate()
            ok = gate.abort(self._driver) if gate is not None else zero_outputs(self._driver, self._outputs)
        except BaseException as e:  # zero_outputs does not raise for the hardware; anything else is reported
            self._outputs.failed()
            fut.set_exception(e)
            return
        fut.set_result(ok)

    def wait(self, fut: Future[bool], t0: float, *, wait_s: float, reason: Callable[[], str | None]) -> EStopOutcome:
        """Wait at most ``wait_s`` for a zero started at ``t0`` (perf_counter) and say what it achieved."""
        try:
            fut.result(timeout=wait_s)
        except TimeoutError:
            pass
        except Exception:  # reported by outcome
            log.debug("zero raised", exc_info=True)
        return self.outcome(fut, t0, wait_s=wait_s, reason=reason)

    def outcome(self, fut: Future[bool], t0: float, *, wait_s: float, reason: Callable[[], str | None]) -> EStopOutcome:
        """What a zero started at ``t0`` (perf_counter) achieved, done or not after ``wait_s``.

        ``reason``: the e-stop's latched reason, read for the log line only.
        """
        if not fut.done():
            log.error("e-stop: the zero did not return within %.3f s: outputs unknown", wait_s)
            return EStopOutcome("unknown", None, f"the abort/zero did not return within {wait_s:g} s")
        err = fut.exception()
        if err is not None:
            return EStopOutcome("unknown", None, f"{type(err).__name__}: {err}")
        wrote = fut.result()
        state = self._outputs.state
        if wrote and state == "zero":
            dt = time.perf_counter() - t0
            self.last_estop_to_zero_s = dt
            log.warning("e-stop latched (%s): outputs zeroed in %.6f s", reason(), dt)
            return EStopOutcome("zero", dt)
        why = (
            "0 V was written, but a start was still in flight (it is aborted when it returns)"
            if wrote
            else "the 0 V write failed"
        )
        log.error("e-stop latched (%s): outputs %s (%s)", reason(), state, why)
        return EStopOutcome("unknown", None, why)
