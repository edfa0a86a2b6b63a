"""The controller's fail-safe e-stop on the simulated card, failing as the hardware can.

The card holds its last value when a zero fails, and a start RPC can hang holding the
driver's lock; the e-stop must latch anyway, never wait for either, and say ``unknown``
whenever it could not confirm 0 V. Faults that mean the rig is not what we think it is
(device lost, converter fault, a failed zero) latch it too.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.cli import main as cli
from daqctl.control.controller import RigController
from daqctl.errors import DaqError, DaqTimeout, OutputsUnknown
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.simdaq import Fault, SimDaq
from tests.conftest import RIGS, ROOT, step_seq


def card(c: RigController) -> SimDaq:
    assert isinstance(c.driver, SimDaq)
    return c.driver


def run_in_thread(c: RigController, doc: dict[str, Any]) -> tuple[threading.Thread, list[Any]]:
    out: list[Any] = []

    def target() -> None:
        try:
            out.append(c.run(parse_sequence(doc)))
        except Exception as e:  # handed to the test
            out.append(e)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, out


def wait_for(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.002)


def test_estop_returns_while_the_daq_thread_is_blocked_in_start(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, speed=1.0)
    release = threading.Event()
    with c:
        card(c).hold_next_start(release, timeout_s=10.0)
        th, out = run_in_thread(c, step_seq("x", 3, 1, repeat=5))
        assert card(c).start_entered.wait(5), "the DAQ thread did not enter start()"
        try:
            t0 = time.perf_counter()
            stopped = c.estop("start hangs", wait_s=0.3)
            took = time.perf_counter() - t0
        finally:
            release.set()
        assert took < 1.0, f"the e-stop waited {took:.3f} s for the start"
        assert c.interlocks.estop_latched
        # the e-stop's own abort and 0 V got through, but the start was still on its way to the card
        assert stopped.outputs == "unknown" and stopped.zeroed_s is None and stopped.zero_error
        th.join(5)
        assert out[0].outcome == "aborted"
        # the start that landed after the abort was aborted in turn: nothing was played
        assert c.outputs == "zero" and card(c).all_zero()
        assert card(c).samples_generated() == 0


def test_estop_with_zeroing_failing_latches_and_reset_waits_for_a_zero(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, speed=1.0)
    with c:
        th, _ = run_in_thread(c, step_seq("x", 3, 1, repeat=20))
        wait_for(lambda: c.outputs == "driven" and not card(c).all_zero(), 5, "a pulse to play")
        card(c).fail_zeros(True)
        stopped = c.estop("door open")
        th.join(5)
        assert c.interlocks.estop_latched and c.interlocks.estop_reason == "door open"
        assert stopped.outputs == "unknown" and "0 V write failed" in (stopped.zero_error or "")
        assert c.outputs == "unknown" and not card(c).all_zero()  # the card holds the pulse it was playing
        with pytest.raises(OutputsUnknown):
            c.reset_estop()
        assert not c.request_zero().result(5)  # still failing: still unknown, still latched
        with pytest.raises(OutputsUnknown):
            c.reset_estop()
        assert c.interlocks.estop_latched
        card(c).fail_zeros(False)
        assert c.request_zero().result(5)
        c.reset_estop()
        assert not c.interlocks.estop_latched and c.outputs == "zero" and card(c).all_zero()


def test_a_failed_zero_after_an_error_latches_the_estop(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False)
    with c:
        card(c).inject_fault(Fault.WRITE_ERROR)
        card(c).fail_zeros(True)
        with pytest.raises(DaqError, match="simulated write error"):  # the first error is the one reported
            c.run(parse_sequence(step_seq("x", 3, 1)))
        assert c.outputs == "unknown"
        assert c.interlocks.estop_latched and "outputs not confirmed at 0 V" in (c.interlocks.estop_reason or "")
        card(c).fail_zeros(False)


def test_a_fault_whose_zero_succeeded_does_not_latch(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False)
    with c:
        card(c).inject_fault(Fault.TIMEOUT, at_sample=3000)
        with pytest.raises(DaqTimeout):
            c.run(parse_sequence(step_seq("x", 3, 1)))
        assert c.outputs == "zero" and not c.interlocks.estop_latched
        # The stall cut A1's return pulse short: its corner is unknown until a home.
        assert c.corners["A1"] == "x?y-"
        again = step_seq("x", 3, 1)
        again["items"].insert(0, {"type": "home", "corner": "x-y-"})
        assert c.run(parse_sequence(again)).outcome == "completed"


@pytest.mark.parametrize("zeros_fail", [False, True], ids=["zero-works", "zero-fails"])
def test_ctrl_c_says_outputs_zeroed_only_when_they_were(
    rig_2x2: Rig, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], zeros_fail: bool
) -> None:
    c = build_simulator(rig_2x2, physics=False)

    def ctrl_c_mid_sequence(t_s: float, rate_hz: float, channels: tuple[str, ...], block: Any) -> None:
        if t_s > 0.02:  # as SIGINT would surface in the main thread while the card plays
            card(c).fail_zeros(zeros_fail)
            raise KeyboardInterrupt

    card(c).add_listener(ctrl_c_mid_sequence)
    # the CLI plays on this simulated card
    monkeypatch.setattr("daqctl.cli.sequences._build", lambda args, rig, realtime: c)
    code = cli.main(["run", str(ROOT / "examples/sequences/steps-2x2.json"), "--rig", str(RIGS / "daa-2x2.toml")])
    err = capsys.readouterr().err
    if zeros_fail:
        assert code != 0 and "outputs zeroed" not in err and "could NOT be confirmed at 0 V" in err
        card(c).fail_zeros(False)
    else:
        assert code == 130 and "interrupted: outputs zeroed" in err
        assert card(c).all_zero()
