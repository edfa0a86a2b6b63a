"""One rig, one e-stop: on four simulated cards the e-stop zeroes every card, and says zero only when all four are."""

from __future__ import annotations

from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.control import RigController
from daqctl.drivers.card_set import CardSet
from daqctl.errors import OutputsUnknown
from daqctl.rig.config import Rig
from daqctl.sim_backend.simcards import SimCard
from tests.unit.control.test_estop import run_in_thread, wait_for

DEVICES = ("Dev1", "Dev2", "Dev3", "Dev4")
#: A long pulse on one coil of each card (A1 on Dev1 … A13 on Dev4), then a wait: what plays when the e-stop comes.
ONE_COIL_A_CARD: dict[str, Any] = {
    "pulse_ms": 20,
    "items": [
        {"type": "pulse", "coils": ["A1.x", "A5.x", "A9.x", "A13.x"], "current_a": 1.0, "width_ms": 90},
        {"type": "wait", "ms": 400},
    ],
}


def cards(c: RigController) -> CardSet:
    assert isinstance(c.driver, CardSet)
    return c.driver


def sim(c: RigController, device: str) -> SimCard:
    d = cards(c).card(device).driver
    assert isinstance(d, SimCard)
    return d


def every_card_driven(c: RigController) -> bool:
    return c.outputs == "driven" and not any(sim(c, d).all_zero() for d in DEVICES)


def test_an_estop_during_a_four_card_job_leaves_every_card_at_0_v(rig_4x4: Rig) -> None:
    c = build_simulator(rig_4x4, physics=False, speed=1.0)
    with c:
        th, out = run_in_thread(c, ONE_COIL_A_CARD)
        wait_for(lambda: every_card_driven(c), 5, "the pulse to play on every card")
        stopped = c.estop("door open")
        th.join(5)
        assert stopped.outputs == "zero" and stopped.zero_error is None
        assert out and getattr(out[0], "outcome", None) == "aborted"
        assert all(sim(c, d).all_zero() for d in DEVICES) and c.outputs == "zero"
        status = c.status()
        assert status["outputs"] == "zero"
        assert [(s["device"], s["role"], s["outputs"]) for s in status["cards"]] == [
            ("Dev1", "master", "zero"),
            ("Dev2", "slave", "zero"),
            ("Dev3", "slave", "zero"),
            ("Dev4", "slave", "zero"),
        ]
        c.reset_estop()
        assert not c.interlocks.estop_latched


def test_a_zero_that_fails_on_one_card_leaves_the_outputs_unknown_naming_that_card(rig_4x4: Rig) -> None:
    c = build_simulator(rig_4x4, physics=False, speed=1.0)
    with c:
        th, _ = run_in_thread(c, ONE_COIL_A_CARD)
        wait_for(lambda: every_card_driven(c), 5, "the pulse to play on every card")
        sim(c, "Dev3").fail_zeros(True)
        stopped = c.estop("door open")
        th.join(5)
        assert stopped.outputs == "unknown" and "Dev3" in (stopped.zero_error or "")
        assert "Dev1" not in (stopped.zero_error or "")
        # the other three took 0 V; Dev3 holds the pulse it was playing
        assert [sim(c, d).all_zero() for d in DEVICES] == [True, True, False, True]
        status = c.status()
        assert status["outputs"] == "unknown"
        assert {s["device"]: s["outputs"] for s in status["cards"]} == {
            "Dev1": "zero",
            "Dev2": "zero",
            "Dev3": "unknown",
            "Dev4": "zero",
        }
        with pytest.raises(OutputsUnknown):
            c.reset_estop()
        sim(c, "Dev3").fail_zeros(False)
        assert c.request_zero().result(5)
        c.reset_estop()
        assert c.outputs == "zero" and all(sim(c, d).all_zero() for d in DEVICES)
