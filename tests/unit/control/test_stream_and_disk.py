"""The DAQ thread never waits on the disk: a journal held by another writer cannot starve the card.

The journal here is the service's own (:class:`daqctl.service.journal.Journal`, SQLite, fsync'd,
10 s busy timeout), and the lock on it is a real SQLite write lock taken by another connection,
as another process (a CLI run with ``--state-dir``, a backup) would take it. It is taken at the
moment the save after ``start()`` reaches the journal: the save that used to run on the DAQ
thread with only the prefilled chunks on the card.
"""

from __future__ import annotations

import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest

from daqctl.backends import build_controller, build_simulator
from daqctl.errors import DaqError
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.service import checks
from daqctl.service.journal import Journal, JournalHeatStore
from daqctl.sim_backend.grpc_server.probe import read_probe

RIG = Path(__file__).resolve().parents[3] / "deploy" / "rigs" / "daa-2x2.toml"
#: How long the other writer holds the journal (the journal's own busy timeout).
LOCK_S = 10.0


class JournalLockedOnStart:
    """The journal's heat store, unchanged, except that another connection takes the journal's
    write lock for :data:`LOCK_S` just as the save after the start reaches it."""

    def __init__(self, journal: Journal, path: Path) -> None:
        self.store = JournalHeatStore(journal)
        self.path = path
        self.calls = 0
        self.stored: list[dict[str, Any]] = []
        self.locked = threading.Event()
        self.released = threading.Event()
        self._locker = threading.Thread(target=self._hold, name="test-other-writer", daemon=True)

    def _hold(self) -> None:
        db = sqlite3.connect(str(self.path), isolation_level=None, timeout=10.0)
        try:
            db.execute("BEGIN EXCLUSIVE")
            self.locked.set()
            time.sleep(LOCK_S)
            db.execute("ROLLBACK")
        finally:
            db.close()
            self.released.set()

    def load(self) -> dict[str, Any] | None:
        return self.store.load()

    def save(self, document: dict[str, Any]) -> None:
        self.calls += 1
        if self.calls == 2:  # 1: before the play (required); 2: right after start()
            self._locker.start()
            assert self.locked.wait(10.0)
        self.store.save(document)
        self.stored.append(document)


@pytest.fixture
def journal(tmp_path: Path) -> Iterator[Journal]:
    j = Journal(tmp_path / "journal.sqlite3")
    yield j
    j.close()


def _train(seconds: float) -> dict[str, Any]:
    """5 A on A1.x, 96 ms on, 104 ms off: the issue's 100 ms on/off train as the interlocks allow it
    (the converter's lag tail counts: a 100 ms pulse at 5 A carries current for 103.1 ms)."""
    pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": 5.0, "width_ms": 96}
    return {"name": "train", "items": [pulse, {"type": "wait", "ms": 104}] * round(seconds / 0.2)}


@pytest.mark.slow
@pytest.mark.serial
def test_the_save_after_start_never_holds_the_daq_thread(rig_2x2: Rig, journal: Journal, tmp_path: Path) -> None:
    store = JournalLockedOnStart(journal, tmp_path / "journal.sqlite3")
    controller = build_simulator(rig_2x2, physics=False)  # virtual time: the play itself takes no wall time
    with controller:
        controller.attach_heat_store(store)
        t0 = time.monotonic()
        summary = controller.run(parse_sequence(_train(1.0)))
        run_s = time.monotonic() - t0
        assert summary.outcome == "completed"
        assert store.locked.wait(10.0)  # the save after the start met the other writer's lock ...
        assert run_s < LOCK_S / 2, f"the run waited {run_s:.1f} s on the journal"  # ... and the run did not wait
        checks.snapshot(controller)  # what the service's check workers read: the writer is not state
    # The close waited for the writer: the last document stored is the final state (not the
    # crash bound of the sequence while it played), stored once the other writer let go.
    assert store.released.is_set()
    assert store.stored and store.stored[-1]["playing"] is None


@pytest.fixture
def rt_server(tmp_path: Path) -> Iterator[tuple[str, grpc.Channel]]:
    """``daqctl sim-grpc-server --sim-speed 1`` in a process of its own (the card only, no physics).

    Real time: a stream not fed in time underflows, as on the card. A process of its own, so that
    the server's half of every 4 MiB write does not share this process's interpreter lock with
    the client's half on a loaded machine (what is tested is the client's DAQ thread).
    """
    text = RIG.read_text(encoding="utf-8")
    rig = tmp_path / "card-only.toml"
    rig.write_text(text[: text.index("\n[physics]")] + "\n", encoding="utf-8")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    argv = [sys.executable, "-m", "daqctl.cli.main", "sim-grpc-server", "--rig", str(rig), "--port", str(port)]
    proc = subprocess.Popen([*argv, "--sim-speed", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    try:
        deadline = time.monotonic() + 120.0
        while True:
            assert proc.poll() is None, "sim-grpc-server exited"
            try:
                read_probe(channel, timeout_s=2.0)
                break
            except DaqError:
                assert time.monotonic() < deadline, "sim-grpc-server did not answer"
                time.sleep(0.2)
        yield f"127.0.0.1:{port}", channel
    finally:
        channel.close()
        proc.kill()
        proc.wait(10)


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.serial
def test_a_journal_locked_for_10_s_during_a_streamed_generation_never_underflows_it(
    rig_2x2: Rig, rt_server: tuple[str, grpc.Channel], journal: Journal, tmp_path: Path
) -> None:
    address, channel = rt_server
    store = JournalLockedOnStart(journal, tmp_path / "journal.sqlite3")
    controller = build_controller(rig_2x2, "nidaqmx", grpc=address, program="daqctl serve")
    seq = parse_sequence(_train(12.0))  # 12 s: streamed, and the lock outlasts the prefilled samples
    with controller:
        controller.attach_heat_store(store)
        summary = controller.run(seq)
        # An underflow is a DaqError (daq.underflow): "completed" is the card's own count, every sample.
        assert summary.outcome == "completed" and summary.samples_per_channel > 1_000_000
    assert store.locked.is_set() and store.released.is_set()
    probe = read_probe(channel)
    assert all(v == 0.0 for v in probe["outputs_v"].values())
    # The card went from 0 V to driven and back once per pulse, and never held a pulse's current.
    assert sum(1 for _, at_zero in probe["zero_changes"] if not at_zero) == len(seq.items) // 2
    assert probe["sessions"] == [] and probe["reservations"] == {}  # the clean close gave everything back
