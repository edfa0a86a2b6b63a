"""The dead-man watchdog: a real ``daqctl watchdog`` process, a real ``nidaqmx`` client, the simulated device server.

The device server runs here in real time (its card plays on its own clock, underflows when
not fed, and never zeros by itself); the driving processes are real ``daqctl run`` processes
killed with SIGKILL, so no handler of theirs runs. When a test here says the card is at 0 V
after such a kill, the watchdog is what made it so.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from daqctl.backends import build_controller
from daqctl.drivers.card_state import CardState, card_key
from daqctl.errors import DaqError
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.grpc_server import SimGrpcServer

ROOT = Path(__file__).resolve().parents[3]
RIG = ROOT / "deploy" / "rigs" / "daa-2x2.toml"


@pytest.fixture(autouse=True)
def _server_as_found(rt_server: SimGrpcServer) -> Iterator[None]:
    """Each test starts with no faults, and what a killed client left is cleared after it."""
    rt_server.faults.clear()
    yield
    for t in rt_server.sessions.reset():
        t.abort()


def _turns(seconds: float) -> dict[str, Any]:
    """5 A on A1.x and A2.x in turns, 96 ms each (the width limit, lag tail included): no instant has
    every channel at 0 A, so no chunk boundary can fall on 0 V; wherever a dead client's stream
    stops, the card holds 5 A."""
    items = [{"type": "pulse", "coils": [c], "current_a": 5.0, "width_ms": 96} for c in ("A1.x", "A2.x")]
    return {"name": "turns", "items": items * round(seconds / 0.192)}


def _wait_until(cond: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)


def _run_cli(srv: SimGrpcServer, seq: Path, **env: str) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "daqctl.cli.main", "run", str(seq), "--rig", str(RIG), "--backend", "nidaqmx"]
    return subprocess.Popen(
        [*argv, "--grpc", srv.address],
        env={**os.environ, "PYTHONPATH": str(ROOT), **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _zeroed_at(srv: SimGrpcServer, after: float) -> float | None:
    """When the card's outputs last reached 0 V on every channel, by its own record (``None``: not at 0 V).

    Before ``after`` (they were at 0 V already and never left it since): ``after`` itself.
    """
    changes = srv.card.zero_change_log()
    if not changes or not changes[-1][1]:
        return None
    return max(changes[-1][0], after)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_killed_driving_process_leaves_the_card_at_0_V_through_its_watchdog(
    rt_server: SimGrpcServer, rig_2x2: Rig, tmp_path: Path
) -> None:
    seq = tmp_path / "turns.json"
    seq.write_text(json.dumps(_turns(30.0)))  # streamed: the card has seconds of samples when the client dies
    p = _run_cli(rt_server, seq)
    try:
        _wait_until(lambda: not rt_server.card.all_zero() or p.poll() is not None, 120, "the run to play")
        assert p.poll() is None, p.communicate()
        time.sleep(0.3)
        owner_sessions = {t.name for t in rt_server.sessions.tasks()}
        t_kill = time.time()
        p.send_signal(signal.SIGKILL)  # no handler, no atexit: only the watchdog is left to act
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
        _, err = p.communicate(timeout=30)
    time.sleep(1.0)
    assert rt_server.card.all_zero(), (rt_server.card.output_levels(), err.decode())
    zeroed = _zeroed_at(rt_server, t_kill)
    assert zeroed is not None and zeroed - t_kill < 1.0
    # It wrote through the dead owner's own sessions and cleared none: the next owner reclaims them.
    assert {t.name for t in rt_server.sessions.tasks()} == owner_sessions
    assert all(t.state() != "running" for t in rt_server.sessions.tasks())
    # ... and it recorded when the outputs reached 0 V, for the next owner's heat restore.
    recorded = CardState(card_key("Dev1", rt_server.address)).last_zeroed()
    assert recorded is not None and recorded[1] == "watchdog"
    assert t_kill <= recorded[0] <= time.time()
    assert b"is gone while driving Dev1" in err and b"every channel at 0 V" in err


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_standalone_watchdog_zeros_after_its_client_is_killed_and_keeps_serving(
    rt_server: SimGrpcServer, tmp_path: Path
) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{s.getsockname()[1]}"
    standalone = subprocess.Popen(
        [sys.executable, "-m", "daqctl.watchdog", "--listen", address],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stderr=subprocess.PIPE,
    )
    try:
        from daqctl.watchdog.guard import Watchdog

        def listening() -> bool:
            try:
                Watchdog.connect(address, timeout_s=1.0).close()
                return True
            except DaqError:
                return False

        _wait_until(lambda: listening() or standalone.poll() is not None, 60, "the standalone watchdog to listen")
        seq = tmp_path / "turns.json"
        seq.write_text(json.dumps(_turns(30.0)))
        p = _run_cli(rt_server, seq, DAQCTL_WATCHDOG=address)
        try:
            _wait_until(lambda: not rt_server.card.all_zero() or p.poll() is not None, 120, "the run to play")
            assert p.poll() is None, p.communicate()
            time.sleep(0.3)
            t_kill = time.time()
            p.send_signal(signal.SIGKILL)
            p.wait(10)
        finally:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=30)
        time.sleep(1.0)
        assert rt_server.card.all_zero(), rt_server.card.output_levels()
        zeroed = _zeroed_at(rt_server, t_kill)
        assert zeroed is not None and zeroed - t_kill < 1.0
        assert standalone.poll() is None and listening()  # it keeps serving the next client
    finally:
        standalone.kill()
        _, err = standalone.communicate(timeout=30)
    assert b"is gone while driving Dev1" in err and b"every channel at 0 V" in err


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_clean_run_disarms_its_watchdog_which_leaves_the_card_alone(rt_server: SimGrpcServer, tmp_path: Path) -> None:
    seq = tmp_path / "short.json"
    seq.write_text(json.dumps(_turns(0.4)))
    before = CardState(card_key("Dev1", rt_server.address)).last_zeroed()
    p = _run_cli(rt_server, seq)
    _, err = p.communicate(timeout=110)
    assert p.returncode == 0, err.decode()
    assert b"watchdog" not in err  # disarmed after the clean close: nothing to do, nothing said
    assert CardState(card_key("Dev1", rt_server.address)).last_zeroed() == before
    assert [t.name for t in rt_server.sessions.tasks()] == []


@pytest.mark.timeout(180)
def test_without_a_live_watchdog_nothing_is_played_and_the_estop_still_zeros(
    rt_server: SimGrpcServer, rig_2x2: Rig
) -> None:
    from daqctl.watchdog import Watchdog

    controller = build_controller(rig_2x2, "nidaqmx", grpc=rt_server.address, program="daqctl serve")
    with controller:
        wd = controller.watchdog
        assert isinstance(wd, Watchdog) and wd.proc is not None
        assert wd.status()["state"] == "armed"
        wd.proc.send_signal(signal.SIGKILL)
        _wait_until(lambda: wd.status()["state"] == "down", 10, "the watchdog to be seen gone")
        rt_server.card.clear_recording()
        with pytest.raises(DaqError) as refused:
            controller.run(parse_sequence(_turns(0.4)))
        assert refused.value.code == "watchdog.down"
        assert "no live dead-man watchdog" in refused.value.message and "e-stop works" in refused.value.message
        assert rt_server.card.recorded()[0].size == 0  # not one sample reached the card
        outcome = controller.estop("test: the watchdog is gone")
        assert outcome.outputs == "zero" and controller.interlocks.estop_latched
    assert rt_server.card.all_zero()


@pytest.mark.timeout(180)
def test_a_watchdog_that_dies_while_a_sequence_plays_aborts_it_and_fails_it(
    rt_server: SimGrpcServer, rig_2x2: Rig
) -> None:
    from daqctl.watchdog import Watchdog

    controller = build_controller(rig_2x2, "nidaqmx", grpc=rt_server.address, program="daqctl serve")
    errors: list[BaseException] = []

    def play() -> None:
        try:
            controller.run(parse_sequence(_turns(20.0)))
        except BaseException as e:
            errors.append(e)

    with controller:
        wd = controller.watchdog
        assert isinstance(wd, Watchdog) and wd.proc is not None
        t = threading.Thread(target=play)
        t.start()
        _wait_until(lambda: not rt_server.card.all_zero() or not t.is_alive(), 60, "the sequence to play")
        wd.proc.send_signal(signal.SIGKILL)
        t.join(30)
        assert not t.is_alive()
        assert rt_server.card.all_zero()  # the driver's own abort, zero confirmed
        assert controller.outputs == "zero"
    assert len(errors) == 1 and isinstance(errors[0], DaqError), errors
    assert errors[0].code == "watchdog.down" and "died while this sequence played" in errors[0].message


def test_the_watchdog_refuses_lines_it_cannot_read_one_way_and_changes_nothing() -> None:
    from daqctl.watchdog.process import Session

    lines = [
        b'{"ping": 1, "ping": 2}\n',  # a duplicate key
        b'{"ping": 1, "disarm": true}\n',  # two commands
        b'{"arm": {"device": "Dev1"}}\n',  # an arm without what it needs
        b'{"pong": 1}\n',  # not a command
        b'{"ping": 7}\n',
    ]
    replies: list[dict[str, Any]] = []
    session = Session(io.BytesIO(b"".join(lines)), replies.append, where="a test")
    assert session.run() == "idle"
    assert [sorted(r) for r in replies] == [["error"]] * 4 + [["armed", "pong"]]
    assert "twice" in replies[0]["error"] and "exactly one" in replies[1]["error"]
    assert "arm.owner" in replies[2]["error"] and "pong" in replies[3]["error"]
    assert replies[4] == {"pong": 7, "armed": False}
