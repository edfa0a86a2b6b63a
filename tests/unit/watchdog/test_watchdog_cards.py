"""The dead-man watchdog of a rig of several cards: one arm for every card, every card zeroed on the end.

The watchdog's own session logic and its real targets (nidaqmx's gRPC interpreter, the owner's
own sessions) against the simulated server of daa-4x4's four cards, in real time: a card set
of NI drivers plays, the driving side's pipe ends, and the watchdog alone aborts and zeros
each card, recording each card's 0 V in that card's state file.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daqctl.drivers.base import Timing
from daqctl.drivers.card_set import CardSet
from daqctl.drivers.card_state import CardState, card_key
from daqctl.drivers.nidaqmx.driver import nidaqmx_cards
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer, start_server
from daqctl.watchdog.guard import arm_of
from daqctl.watchdog.process import Session
from tests.conftest import RIGS, ROOT, wait_until

DEVICES = ("Dev1", "Dev2", "Dev3", "Dev4")
RATE = 10_000.0
RIG_4X4 = RIGS / "daa-4x4.toml"


@pytest.fixture(scope="module")
def four_rt(rig_4x4: Rig) -> Iterator[SimGrpcServer]:
    srv = start_server(rig_4x4, speed=1.0, physics=False)
    yield srv
    srv.stop()


@pytest.fixture(autouse=True)
def _as_found(four_rt: SimGrpcServer) -> Iterator[None]:
    four_rt.faults.clear()
    yield
    for t in four_rt.sessions.reset():
        t.abort()


def _playing_set(srv: SimGrpcServer, rig: Rig, tmp_path: Path) -> CardSet:
    """Every card of daa-4x4 playing 1 V on every channel for 5 s (its last sample 0 V), started in order."""
    drivers = nidaqmx_cards(
        rig.daq, grpc_address=srv.address, exit_handlers=False, rig_name=rig.name, lock_directory=tmp_path
    )
    cards = CardSet(rig.daq, lambda role: drivers[role.device])
    cards.open()
    n = int(5 * RATE)
    v = np.full((len(rig.daq.channels), n), 1.0)
    v[:, -1] = 0.0
    cards.configure(Timing(tuple(rig.daq.channels), RATE, n))
    cards.write(v)
    cards.start()
    assert wait_until(lambda: all(not c.all_zero() for c in srv.cards.values()), 5.0)
    return cards


def _end_of(cards: CardSet) -> Session:
    """The watchdog's session as the driving process leaves it: armed for every card, then its end of file."""
    line = json.dumps({"arm_cards": [arm_of(c.driver) for c in cards.cards]}).encode() + b"\n"
    replies: list[dict[str, object]] = []
    session = Session(io.BytesIO(line), replies.append, where="a test")
    session.replies = replies  # type: ignore[attr-defined]  # read by the tests
    return session


@pytest.mark.slow
def test_the_end_of_the_driving_process_zeros_every_card_and_each_card_records_it(
    four_rt: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    cards = _playing_set(four_rt, rig_4x4, tmp_path)
    try:
        session = _end_of(cards)
        assert session.run() == "zeroed"
        owners = [c.driver.owner.id for c in cards.cards]  # type: ignore[attr-defined]
        assert session.replies == [{"armed": owners}]  # type: ignore[attr-defined]
        assert all(c.all_zero() for c in four_rt.cards.values())  # the watchdog's writes, nothing else's
        assert all(t.state() != "running" for t in four_rt.sessions.tasks())
        for dev in DEVICES:
            recorded = CardState(card_key(dev, four_rt.address), tmp_path).last_zeroed()
            assert recorded is not None and recorded[1] == "watchdog", dev
    finally:
        cards.close()


@pytest.mark.slow
def test_a_card_whose_zero_fails_is_latched_in_its_own_state_and_the_others_are_zeroed(
    four_rt: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    cards = _playing_set(four_rt, rig_4x4, tmp_path)
    try:
        session = _end_of(cards)
        four_rt.faults.fail_zero_writes(1)  # whichever card's zero comes first
        assert session.run() == "failed"
        states = {dev: CardState(card_key(dev, four_rt.address), tmp_path) for dev in DEVICES}
        failed = [dev for dev in DEVICES if not four_rt.cards[dev].all_zero()]
        assert len(failed) == 1, failed  # its outputs are unknown: not claimed at 0 V
        card = failed[0]
        reason = f"0 V could not be written to {card}"
        assert reason in str(states[card].estop_reason())
        # ... and latched in the rig's state, the master's, which the rig's next owner reads.
        assert reason in str(states["Dev1"].estop_reason())
        for dev in DEVICES:
            if dev != card:
                assert states[dev].last_zeroed() is not None
                if dev != "Dev1":
                    assert states[dev].estop_reason() is None
    finally:
        cards.close()


def _turns_on_every_card(seconds: float) -> dict[str, Any]:
    """5 A on one coil of each card at once, two sets in turns (96 ms each): no instant has a card at 0 A."""
    sets = (["A1.x", "A5.x", "A9.x", "A13.x"], ["A2.x", "A6.x", "A10.x", "A14.x"])
    items = [{"type": "pulse", "coils": coils, "current_a": 5.0, "width_ms": 96} for coils in sets]
    return {"name": "turns-4", "items": items * round(seconds / 0.192)}


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_killed_run_of_four_cards_leaves_every_card_at_0_V_through_its_one_watchdog(
    four_rt: SimGrpcServer, tmp_path: Path
) -> None:
    seq = tmp_path / "turns.json"
    seq.write_text(json.dumps(_turns_on_every_card(30.0)))
    argv = [sys.executable, "-m", "daqctl.cli.main", "run", str(seq), "--rig", str(RIG_4X4), "--backend", "nidaqmx"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "DAQCTL_LOCK_DIR": str(tmp_path)}
    p = subprocess.Popen([*argv, "--grpc", four_rt.address], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        every_card_driven = lambda: all(not c.all_zero() for c in four_rt.cards.values())  # noqa: E731
        assert wait_until(lambda: every_card_driven() or p.poll() is not None, 120.0)
        assert p.poll() is None, p.communicate()
        t_kill = time.time()
        p.send_signal(signal.SIGKILL)  # no handler of its own runs: only the watchdog is left
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
        _, err = p.communicate(timeout=30)
    assert wait_until(lambda: all(c.all_zero() for c in four_rt.cards.values()), 5.0), err.decode()
    for dev in DEVICES:
        recorded = CardState(card_key(dev, four_rt.address), tmp_path).last_zeroed()
        assert recorded is not None and recorded[1] == "watchdog", (dev, err.decode())
        assert t_kill <= recorded[0] <= time.time()
        assert f"{dev}: every channel at 0 V".encode() in err
