"""Every CLI run on a real card starts from the card's own state: its coils' heat, its e-stop latch, its corners.

The card is the simulated PCI-6733 behind the simulated NI-DAQmx gRPC server on 127.0.0.1,
driven by the real ``nidaqmx`` client through ``daqctl run --backend nidaqmx --grpc``; the
card's state file lives in this test's own lock directory (tests/conftest.py), as it would
beside the card's lock on the lab PC.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from daqctl.cli.main import EXIT_ESTOP, EXIT_INPUT, EXIT_INTERLOCK, main
from daqctl.drivers.card_state import CardState, card_key
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer
from tests.conftest import descendants, wait_until

ROOT = Path(__file__).resolve().parents[3]
RIG = ROOT / "deploy" / "rigs" / "daa-2x2.toml"

#: 7 A on A1.x for 3 s, duty about 50 % (96 ms on / 104 ms off: with the converter's lag tail each
#: pulse stays inside the 100 ms width limit).
HOT_TRAIN: dict[str, Any] = {
    "name": "hot train",
    "items": [
        item
        for _ in range(15)
        for item in ({"type": "pulse", "coils": ["A1.x"], "current_a": 7, "width_ms": 96}, {"type": "wait", "ms": 104})
    ],
}
#: The 2×2 rig's coils cool with τ = 5 s: whether a second run "right after" is refused would hang on
#: how fast this machine starts it (≈ 2 s of slack). Cooling with τ = 60 s, the heat the first run
#: leaves (≈ 69 of 100 A²s) refuses the same train again for ≈ 48 s, whatever the machine's load.
SLOW_COOLING = "cooling_tau_s = 60.0"
STEP: dict[str, Any] = {"items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "return_a": 7}]}
ONE_PULSE: dict[str, Any] = {"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 5, "width_ms": 50}]}


def _always_on(seconds: float, current_a: float) -> dict[str, Any]:
    """x coils then y coils, 50 ms each: wherever the stream is cut, four channels are left driven."""
    x = ["A1.x", "A2.x", "A3.x", "A4.x"]
    y = ["A1.y", "A2.y", "A3.y", "A4.y"]
    items = []
    for _ in range(int(seconds / 0.1)):
        items.append({"type": "pulse", "coils": x, "current_a": current_a, "width_ms": 50})
        items.append({"type": "pulse", "coils": y, "current_a": current_a, "width_ms": 50})
    return {"name": "always-on", "items": items}


def _doc(tmp_path: Path, name: str, doc: dict[str, Any]) -> str:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return str(path)


def _run(seq: str, address: str, *extra: str, rig: Path = RIG) -> list[str]:
    return ["run", seq, "--rig", str(rig), "--backend", "nidaqmx", "--grpc", address, *extra]


@pytest.mark.slow
def test_two_back_to_back_cli_runs_of_a_hot_train_the_second_is_refused_by_i2t(
    server: SimGrpcServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = RIG.read_text(encoding="utf-8")
    assert "cooling_tau_s = 5.0" in text
    rig = tmp_path / "daa-2x2.toml"
    rig.write_text(text.replace("cooling_tau_s = 5.0", SLOW_COOLING), encoding="utf-8")
    seq = _doc(tmp_path, "hot", HOT_TRAIN)
    argv = _run(seq, server.address, rig=rig)
    assert main([*argv, "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["outcome"] == "completed"
    # from cold: 15 × 0.1 s × 49 A² ≈ 73.5 A²s, less what 3 s of cooling at τ = 60 s takes off
    assert first["i2t_headroom"]["A1.x"] == pytest.approx(0.31, abs=0.02)
    played = len(server.card.recorded()[0])
    assert played == first["samples_per_channel"]
    # Right after, another process: it starts from the card's heat, not from cold coils.
    assert main(argv) == EXIT_INTERLOCK
    err = capsys.readouterr().err
    assert "coil A1.x I²t" in err and "exceeds its budget" in err
    assert len(server.card.recorded()[0]) == played  # not a sample of the second run reached the card
    assert server.card.all_zero()


@pytest.mark.slow
def test_a_cli_run_is_refused_while_the_services_estop_is_latched_on_the_card_until_reset(
    server: SimGrpcServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # What the service writes into the card's state file when its e-stop latches (and leaves when it dies).
    card = CardState(card_key("Dev1", server.address))
    card.set_estop("operator e-stop")
    seq = _doc(tmp_path, "one", ONE_PULSE)
    server.card.clear_recording()
    assert main(_run(seq, server.address)) == EXIT_ESTOP
    err = capsys.readouterr().err
    assert "emergency stop latched: operator e-stop" in err
    assert "daqctl reset-estop" in err
    assert server.card.recorded()[0].size == 0 and server.card.all_zero()  # nothing played
    assert card.estop_reason() == "operator e-stop"  # a refused run does not clear it
    # No service lives: the CLI user resets it (the open takes the card's lock and writes 0 V first).
    assert main(["reset-estop", "--rig", str(RIG), "--backend", "nidaqmx", "--grpc", server.address]) == 0
    assert "reset (it was latched: operator e-stop); outputs at 0 V" in capsys.readouterr().out
    assert card.estop_reason() is None
    assert main(_run(seq, server.address)) == 0
    assert server.card.recorded()[0].size > 0


@pytest.mark.slow
def test_reset_estop_is_refused_while_an_owner_holds_the_card(
    server: SimGrpcServer, rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    from daqctl.backends import build_controller

    card = CardState(card_key("Dev1", server.address))
    card.set_estop("operator e-stop")
    with build_controller(rig, "nidaqmx", grpc=server.address, program="daqctl serve"):
        code = main(["reset-estop", "--rig", str(RIG), "--backend", "nidaqmx", "--grpc", server.address])
    assert code == 4
    assert "card Dev1 is in use by daqctl serve" in capsys.readouterr().err
    assert card.estop_reason() == "operator e-stop"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_after_a_kill_9_mid_stream_the_cli_knows_the_corners_are_unknown_and_the_held_level_heated_the_coils(
    rt_server: SimGrpcServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 3.5 A, x then y coils 50 ms each for 15 s: streamed; each coil at 50 % duty stays inside its
    # budget while it plays (≈ 81 of 100 A²s at its end, cooling with τ = 60 s), but held at 3.5 A it
    # gains 12.25 A²s every second. τ = 60 s (a copy of the rig): what the last refusal reads must not
    # hang on how fast this machine runs the CLI in between (with the rig's τ = 5 s the held heat
    # fell under the budget within a second of the zero).
    rig = tmp_path / "daa-2x2.toml"
    rig.write_text(RIG.read_text(encoding="utf-8").replace("cooling_tau_s = 5.0", SLOW_COOLING), encoding="utf-8")
    seq = _doc(tmp_path, "always-on", _always_on(15.0, 3.5))
    argv = [sys.executable, "-m", "daqctl.cli.main", *_run(seq, rt_server.address, rig=rig)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        assert wait_until(lambda: not rt_server.card.all_zero(), 60.0), "the run never reached the card"
        live_at = time.monotonic()  # the generation started before this
        time.sleep(0.5)
        # The run and its dead-man watchdog both die (what an OS hang does): no handler, no atexit,
        # no watchdog: nobody zeros, nobody records the corners. The watchdog is stopped first, so
        # that it does not learn of the run's death.
        watchdogs = descendants(p.pid)
        assert watchdogs, "the CLI run on a real card has no watchdog"
        for w in watchdogs:
            os.kill(w, signal.SIGSTOP)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        for w in watchdogs:
            os.kill(w, signal.SIGKILL)
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)
    # The stream runs dry and the card holds the level it stopped on.
    assert wait_until(lambda: all(t.state() != "running" for t in rt_server.sessions.tasks()), 10.0)
    assert not rt_server.card.all_zero()
    # Let 14 s pass since the start, so the held level has surely raised the coils above their
    # budget: the restore takes the crash at the sequence's start (the worse end), each coil held
    # at 3.5 A from cold, 12.25·60·(1 − e^(−14/60)) = 152 A²s > 100, still over it 25 s after the zero.
    time.sleep(max(0.0, live_at + 14.0 - time.monotonic()))
    step = _doc(tmp_path, "step", STEP)
    assert main(_run(step, rt_server.address, rig=rig)) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "is not known (as after a crash)" in err
    assert rt_server.card.all_zero()  # the open reclaimed the dead run's sessions and wrote 0 V
    one = _doc(tmp_path, "one", ONE_PULSE)
    assert main(_run(one, rt_server.address, rig=rig)) == EXIT_INTERLOCK
    assert "coil A1.x I²t" in capsys.readouterr().err
    for t in rt_server.sessions.reset():  # what the killed run left (its record session) goes with the test
        t.abort()
