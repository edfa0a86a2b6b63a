"""The heat's writer: a save off the DAQ thread returns at once, saves land in the order given, and
the save before a play waits (bounded) for the earlier ones, or refuses the play.

The store is the service's journal; another writer holding it is a first save held until released.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from daqctl.control import _heat_book
from daqctl.control._heat_book import Clocks, HeatWriter
from daqctl.errors import DaqctlError
from daqctl.rig.config import Rig
from daqctl.safety.interlocks import HeatState, Interlocks
from daqctl.service.journal import Journal, JournalHeatStore


class HeldJournal(JournalHeatStore):
    """The journal's heat store; its first save waits until :attr:`release` is set (another writer holds it)."""

    def __init__(self, journal: Journal) -> None:
        super().__init__(journal)
        self.release = threading.Event()
        self.stored: list[float] = []  # each stored document's ``saved_at``, in the order stored

    def save(self, document: dict[str, Any]) -> None:
        if not self.stored:
            assert self.release.wait(10.0)
        super().save(document)
        self.stored.append(document["saved_at"])


@pytest.fixture
def journal(tmp_path: Path) -> Iterator[Journal]:
    j = Journal(tmp_path / "journal.sqlite3")
    yield j
    j.close()


def heat(rig: Rig) -> HeatState:
    return Interlocks(rig).heat()


def at(wall_s: float) -> Clocks:
    return Clocks(device_s=0.0, wall_s=wall_s, mono_s=wall_s)


def test_saves_off_the_daq_thread_return_at_once_and_land_in_the_order_given(rig_2x2: Rig, journal: Journal) -> None:
    store = HeldJournal(journal)
    writer = HeatWriter(rig_2x2)
    writer.attach(store)
    t0 = time.monotonic()
    for wall_s in (1.0, 2.0, 3.0):
        writer.save(heat(rig_2x2), at(wall_s), required=False)
    assert time.monotonic() - t0 < 1.0  # the first is held on the disk; none of them waited for it
    assert not writer.drain(0.05) and store.stored == []  # still held: the drain says so, bounded
    store.release.set()
    assert writer.drain(10.0)
    assert store.stored == [1.0, 2.0, 3.0]
    assert store.load() is not None and store.load()["saved_at"] == 3.0  # the last given is what stays


def test_the_save_before_a_play_waits_for_the_earlier_saves_then_stores_its_own(rig_2x2: Rig, journal: Journal) -> None:
    store = HeldJournal(journal)
    writer = HeatWriter(rig_2x2)
    writer.attach(store)
    writer.save(heat(rig_2x2), at(1.0), required=False)
    threading.Timer(0.2, store.release.set).start()
    writer.save(heat(rig_2x2), at(2.0), required=True)  # returns once it is stored, after the earlier one
    assert store.stored == [1.0, 2.0]


def test_the_save_before_a_play_refuses_it_when_an_earlier_save_stays_held(
    rig_2x2: Rig, journal: Journal, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(_heat_book, "HEAT_DRAIN_S", 0.2)
    store = HeldJournal(journal)
    writer = HeatWriter(rig_2x2)
    writer.attach(store)
    writer.save(heat(rig_2x2), at(1.0), required=False)
    with pytest.raises(DaqctlError) as refused:
        writer.save(heat(rig_2x2), at(2.0), required=True)
    assert refused.value.code == "heat.store" and "nothing was played" in refused.value.message
    store.release.set()
    assert writer.drain(10.0) and store.stored == [1.0]  # the refused play's bound was never stored


def test_a_writer_without_a_store_stores_nothing(rig_2x2: Rig) -> None:
    writer = HeatWriter(rig_2x2)
    writer.save(heat(rig_2x2), at(1.0), required=True)
    assert writer.drain(0.0) and writer.store is None
