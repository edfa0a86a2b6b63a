"""The e-stop latch: set without waiting on any lock, first reason kept, cleared only by a reset."""

from __future__ import annotations

import threading

import pytest

from daqctl.errors import EStopLatched
from daqctl.rig.config import Rig
from daqctl.safety._estop import EStopLatch
from daqctl.safety.interlocks import Interlocks
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence


def test_latching_never_waits_for_the_lock_a_check_may_hold() -> None:
    lock = threading.Lock()
    latch = EStopLatch(reset_lock=lock)
    with lock:  # as if a check's bookkeeping held it
        latcher = threading.Thread(target=latch.latch, args=("button",))
        latcher.start()
        latcher.join(timeout=5.0)
        assert not latcher.is_alive()
        assert latch.latched and latch.reason == "button"
        with pytest.raises(EStopLatched) as e:
            latch.require_clear()
    assert e.value.code == "interlock.estop"
    assert "button" in e.value.problems[0].message


def test_the_first_reason_is_kept_until_a_reset() -> None:
    latch = EStopLatch(reset_lock=threading.Lock())
    latch.require_clear()
    latch.latch("watchdog")
    latch.latch("button")
    assert latch.reason == "watchdog"
    latch.reset()
    assert not latch.latched and latch.reason is None
    latch.require_clear()


def test_a_latched_stop_refuses_a_check_but_not_a_validation(rig_2x2: Rig) -> None:
    il = Interlocks(rig_2x2)
    compiled = compile_sequence(rig_2x2, parse_sequence({"items": [{"type": "wait", "ms": 1}]}))
    il.latch_estop("button")
    with pytest.raises(EStopLatched):
        il.check(compiled, 0.0)
    assert not il.check(compiled, 0.0, validation_only=True).playable
    il.reset_estop()
    assert il.check(compiled, 0.0).playable
