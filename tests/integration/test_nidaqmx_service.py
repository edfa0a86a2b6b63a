"""``daqctl serve --backend nidaqmx --grpc`` against a separate ``daqctl sim-grpc-server`` process.

Three real processes on 127.0.0.1: the simulated device server (real time, no
physics), the service, and, where a test needs one, a second client. The
simulated server never zeros anything by itself, so what ``daqctl sim-probe``
shows is what the clients did.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.integration.conftest import (
    DeviceServer,
    LiveServer,
    daqctl_cli,
    wait_until,
)
from tests.proxy import FreezingProxy

ROOT = Path(__file__).resolve().parents[2]
STARTUP_S = 60.0


_cli = daqctl_cli


@dataclass
class Service(LiveServer):
    """``daqctl serve --backend nidaqmx --grpc`` in its own process; ``start`` again keeps the state directory."""

    rig: Path = Path()
    grpc: str = ""
    lock_dir: Path = Path()

    def start(self) -> LiveServer:
        # Before the environment is built: the first start too must use this lock directory (and the
        # card's state file beside it), never the machine's own.
        self.env_extra["DAQCTL_LOCK_DIR"] = str(self.lock_dir)
        return super().start()

    def command(self) -> list[str]:
        args = ["serve", "--rig", str(self.rig), "--backend", "nidaqmx", "--grpc", self.grpc]
        return _cli(*args, "--host", "127.0.0.1", "--port", str(self.port), "--state-dir", str(self.state_dir))


@pytest.fixture
def service(rig_file: Path, device_server: DeviceServer, tmp_path: Path) -> Iterator[Service]:
    svc = Service(tmp_path / "state", 1.0, rig=rig_file, grpc=device_server.address, lock_dir=tmp_path / "locks")
    yield svc
    svc.stop()
    # Leave the device server as found: whatever this test's clients left is reclaimed by a clean run.
    subprocess.run(
        _cli("doctor", "--rig", str(rig_file), "--grpc", device_server.address),
        env={**os.environ, "DAQCTL_LOCK_DIR": str(svc.lock_dir)},
        capture_output=True,
        timeout=60,
    )


def _always_on(seconds: float) -> dict[str, Any]:
    """1 A pulses, x coils then y coils, 50 ms each: every sample but the last has current on four channels.

    Wherever the stream is cut, the card is left generating a non-zero value (a mid-pulse hold).
    """
    x = ["A1.x", "A2.x", "A3.x", "A4.x"]
    y = ["A1.y", "A2.y", "A3.y", "A4.y"]
    items = []
    for _ in range(int(seconds / 0.1)):
        items.append({"type": "pulse", "coils": x, "current_a": 1.0, "width_ms": 50})
        items.append({"type": "pulse", "coils": y, "current_a": 1.0, "width_ms": 50})
    return {"name": "always-on", "items": items}


def _live(svc: Service, device_server: DeviceServer, job_id: str) -> bool:
    with svc.client() as c:
        if c.status().running_job != job_id:
            return False
    return any(v != 0.0 for v in device_server.probe()["outputs_v"].values())


@pytest.mark.timeout(180)
def test_kill_9_leaves_the_card_held_and_the_restart_zeros_it_through_the_reclaimed_session(
    service: Service, device_server: DeviceServer, tmp_path: Path
) -> None:
    service.start()
    with service.client() as c:
        job = c.submit(_always_on(12.0)).id  # 12 s: streamed (longer than one finite buffer)
    wait_until(lambda: _live(service, device_server, job), 20, "the job to play on the card")
    time.sleep(0.5)
    # The service and its dead-man watchdog both die (what an OS hang does; the card's own
    # chassis, or the device server's PC, lives on): nobody zeros the card. The watchdog is
    # stopped first, so that neither learns of the other's death.
    with service.http(None) as h:
        watchdog = h.get("/api/v1/health").json()["watchdog"]
    assert watchdog["state"] == "armed", watchdog
    os.kill(watchdog["pid"], signal.SIGSTOP)
    service.kill9()  # no handler runs
    os.kill(watchdog["pid"], signal.SIGKILL)
    # The stream runs dry on the server; the card holds the last value it played, non-zero.
    wait_until(
        lambda: all(s["state"] != "running" for s in device_server.probe()["sessions"]), 10, "the stream to run dry"
    )
    held = device_server.probe_cli()
    assert any(v != 0.0 for v in held["outputs_v"].values()), held
    old_sessions = {s["name"] for s in held["sessions"]}
    assert len(old_sessions) == 3 and held["reservations"]
    # Restart as after a reboot that wiped the lock directory: only the service's journal proves
    # the old sessions were its own.
    service.lock_dir = tmp_path / "locks-after-reboot"
    t0 = time.monotonic()
    service.start()
    deadline = t0 + 5.0
    while time.monotonic() < deadline and any(v != 0.0 for v in device_server.probe()["outputs_v"].values()):
        time.sleep(0.05)
    after = device_server.probe_cli()
    assert all(v == 0.0 for v in after["outputs_v"].values()), after
    assert not old_sessions & {s["name"] for s in after["sessions"]} - {"daqctl Dev1 owner"}
    with service.client() as c:
        assert c.get_job(job).state == "interrupted"
    assert "daq.reclaim" in [e.get("event") for e in service.log_events()]


@pytest.mark.timeout(180)
def test_a_job_aborted_by_another_client_fails_it_never_succeeds(
    service: Service, device_server: DeviceServer, rig_file: Path, tmp_path: Path
) -> None:
    service.start()
    with service.client() as c:
        job = c.submit(_always_on(30.0)).id  # long: the take-over surely lands while it plays
        wait_until(lambda: _live(service, device_server, job), 20, "the job to play on the card")
        # Another PC (another lock directory) takes the card over while the job plays.
        seq = tmp_path / "short.json"
        seq.write_text(json.dumps({"items": [{"type": "wait", "ms": 10}]}))
        env = {**os.environ, "DAQCTL_LOCK_DIR": str(tmp_path / "other-pc")}
        run = _cli("run", str(seq), "--rig", str(rig_file), "--backend", "nidaqmx", "--grpc", device_server.address)
        taken = subprocess.run([*run, "--take-over"], capture_output=True, text=True, timeout=60, env=env)
        assert taken.returncode == 0, taken.stderr
        final = c.wait(job, timeout=30)
    assert final.state == "failed"
    assert final.error is not None and final.error.code in ("daq.aborted_elsewhere", "daq.session_lost"), final.error
    assert "taking over card Dev1" in taken.stderr and "daqctl serve" in taken.stderr  # logged, naming whom
    assert all(v == 0.0 for v in device_server.probe()["outputs_v"].values())


@pytest.mark.timeout(180)
def test_a_server_that_stops_answering_the_estop_returns_and_reports_the_outputs_unknown(
    rig_file: Path, device_server: DeviceServer, tmp_path: Path
) -> None:
    """The device server accepts the connection, then never answers (a half-open link, a hung server).

    The e-stop answers within its own deadline and says the outputs are unknown (the card really
    is still generating); the driver's deadlines then turn the hung abort, zero and wait into
    ``DeviceLost`` in bounded time, so the job ends (failed) instead of hanging for ever, and
    nothing ever claims 0 V.
    """
    proxy = FreezingProxy(device_server.address)
    svc = Service(tmp_path / "state", 1.0, rig=rig_file, grpc=proxy.address, lock_dir=tmp_path / "locks")
    try:
        svc.start()
        with svc.client() as c:
            job = c.submit(_always_on(30.0)).id
            wait_until(lambda: _live(svc, device_server, job), 20, "the job to play on the card")
            proxy.freeze()
            # An idle baseline of the same request on this loaded machine, to bound the e-stop relatively.
            t0 = time.monotonic()
            c.status()
            baseline_s = time.monotonic() - t0
            t0 = time.monotonic()
            answer = c.estop("test: the device server hangs")
            estop_s = time.monotonic() - t0
            assert answer.latched and answer.outputs == "unknown", answer
            assert estop_s < 0.5 + 2.0 + 10 * baseline_s  # estop_zero_wait_s, plus HTTP on a loaded machine
            # The driver's deadlines end the hung calls: the job fails, the outputs stay unknown.
            t1 = time.monotonic()
            final = c.wait(job, timeout=30)
            ended_s = time.monotonic() - t1
            assert final.state == "failed", final
            assert ended_s < 20.0  # abort 2 s + zero 2 s, the wait's slice 1 + 2 s, then its own abort and zero
            status = c.status()
            assert status.outputs == "unknown" and status.estop_latched
        held = device_server.probe()["outputs_v"]  # straight to the server, around the frozen proxy
        assert any(v != 0.0 for v in held.values())  # unknown was the truth: nobody zeroed the card
    finally:
        svc.kill9()
        proxy.close()
        subprocess.run(  # the card is still held by the frozen service's sessions: reclaim and zero them
            _cli("doctor", "--rig", str(rig_file), "--grpc", device_server.address),
            env={**os.environ, "DAQCTL_LOCK_DIR": str(svc.lock_dir)},
            capture_output=True,
            timeout=60,
        )


@pytest.mark.timeout(240)
def test_the_estop_latch_travels_with_the_card(service: Service, rig_file: Path, device_server: DeviceServer) -> None:
    from daqctl.drivers.card_state import CardState, card_key
    from daqctl.rig.config import load_rig

    card = CardState(card_key(load_rig(rig_file).daq.device, device_server.address), directory=service.lock_dir)
    # This test's lock directory is new to the device server, which may still hold an earlier
    # test's sessions: as on a PC whose lock directory was wiped, the service takes the card over.
    service.env_extra["DAQCTL_GRPC_TAKE_OVER"] = "true"
    service.start()
    with service.client() as c:
        assert c.estop("pressed on the service").outputs == "zero"
        wait_until(lambda: card.estop_reason() == "pressed on the service", 10, "the latch in the card's state")
        c.reset()
        wait_until(lambda: card.estop_reason() is None, 10, "the reset in the card's state")
    service.stop()
    card.set_estop("pressed in the CLI")  # another owner of the card latched it meanwhile
    service.start()
    with service.client() as c:
        st = c.status()
        assert st.estop_latched and st.estop_reason == "pressed in the CLI"
        c.reset()
    wait_until(lambda: card.estop_reason() is None, 10, "the reset in the card's state")
