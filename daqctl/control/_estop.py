"""The e-stop: latched in memory, then abort and 0 V on a thread of its own; reset only once at 0 V.

The latch and the zero's request take no lock that a hardware call holds and do no I/O: the only
lock guards the bookkeeping of the zero under way, so an e-stop never waits for the DAQ thread, a
lock it holds or a hardware call that hangs. See docs/internals/control.md.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

from daqctl.control._card_keeper import CardKeeper
from daqctl.control.player import Outputs, OutputState, StartGate, zero_outputs
from daqctl.drivers.base import AnalogOutput
from daqctl.drivers.card_set import CardSet
from daqctl.errors import ConverterFault, DeviceLost, OutputsUnknown
from daqctl.safety import Interlocks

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


class EStop:
    """Every stop from any thread: a cancel, the e-stop's latch and its zero; the reset once at 0 V.

    Each zero requested runs on a daemon thread of its own, sharing the zero already under way.

    The interlocks (where the latch is) and the card's file are handed in per call: they are
    the controller's data, this holds only what touches the card.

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

    def latch(self, reason: str, interlocks: Interlocks) -> None:
        """Latch the e-stop and forbid the running sequence to start; no hardware call, never waits."""
        interlocks.latch_estop(reason)
        gate = self._current_gate()
        if gate is not None:
            gate.stop()

    def cancel(self) -> bool:
        """Abort the running sequence, if any (0 V on every channel). Returns whether one ran."""
        gate = self._current_gate()
        if gate is None:
            return False
        gate.abort(self._driver)
        return True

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

    def wait(self, fut: Future[bool], t0: float, *, wait_s: float, interlocks: Interlocks) -> EStopOutcome:
        """Wait at most ``wait_s`` for a zero started at ``t0`` (perf_counter) and say what it achieved."""
        try:
            fut.result(timeout=wait_s)
        except TimeoutError:
            pass
        except Exception:  # reported by outcome
            log.debug("zero raised", exc_info=True)
        return self.outcome(fut, t0, wait_s=wait_s, interlocks=interlocks)

    def outcome(self, fut: Future[bool], t0: float, *, wait_s: float, interlocks: Interlocks) -> EStopOutcome:
        """What a zero started at ``t0`` (perf_counter) achieved, done or not after ``wait_s``.

        ``interlocks``: where the latch's reason is read, for the log line only.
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
            log.warning("e-stop latched (%s): outputs zeroed in %.6f s", interlocks.estop_reason, dt)
            return EStopOutcome("zero", dt)
        why = (
            "0 V was written, but a start was still in flight (it is aborted when it returns)"
            if wrote
            else "the 0 V write failed"
        )
        if not wrote and isinstance(self._driver, CardSet) and self._driver.last_zero_error:
            why += f" on {self._driver.last_zero_error}"  # which card(s) hold their last values
        log.error("e-stop latched (%s): outputs %s (%s)", interlocks.estop_reason, state, why)
        return EStopOutcome("unknown", None, why)

    def reset(self, interlocks: Interlocks, card: CardKeeper) -> None:
        """Clear the latch, the card's first, only once the outputs are confirmed at 0 V.

        Raises:
            OutputsUnknown: the last zero failed or never came; the e-stop stays latched.
            DaqctlError: the card's state file cannot be written (``card.state``); it stays latched.
        """
        if self._outputs.state != "zero":
            raise OutputsUnknown(
                "the outputs are not confirmed at 0 V (the last zero failed or is still running); "
                "the e-stop stays latched until a zero succeeds",
                code="estop.outputs_unknown",
            )
        card.clear_latch()  # the card's first: a reset that cannot reach it leaves both latched
        interlocks.reset_estop()

    def latch_on_fault(self, error: BaseException, interlocks: Interlocks, card: CardKeeper) -> None:
        """A device lost, a converter fault or outputs left unknown latch the e-stop (in memory, then the card's)."""
        if isinstance(error, DeviceLost):
            reason = f"device lost: {error.message}"
        elif isinstance(error, ConverterFault):
            reason = f"converter fault: {error.message}"
        elif self._outputs.state != "zero":
            reason = f"outputs not confirmed at 0 V after: {error}"
        else:
            return
        log.error("e-stop latched by a fault: %s", reason)
        interlocks.latch_estop(reason)
        card.latch(interlocks.estop_reason or reason)  # the card's next owner starts latched too
