"""The per-card state file: one key per card whatever the link, values that outlive the writer."""

from __future__ import annotations

import os
import sqlite3
import stat
import sys
import time
from pathlib import Path

import pytest

from daqctl.drivers.card_state import CardState, card_key, this_host


def test_one_key_per_card_whatever_the_local_link() -> None:
    local = card_key("Dev1")
    assert local == f"{this_host()}/Dev1"
    for address in ("127.0.0.1:31763", "localhost:31763", "[::1]:31763", f"{this_host()}:1"):
        assert card_key("Dev1", address) == local, address
    assert card_key("Dev1", "labpc-2:31763") == "labpc-2/Dev1"
    assert card_key("Dev2", "127.0.0.1:31763") != local


def test_values_outlive_the_writer_and_none_removes(tmp_path: Path) -> None:
    a = CardState(card_key("Dev1"), tmp_path)
    assert a.estop_reason() is None and a.corners() is None and a.last_zeroed() is None
    a.set_estop("operator")
    a.set_corners({"A1": "x+y+"})
    a.record_zeroed(123.5, by="watchdog")
    b = CardState(card_key("Dev1", "127.0.0.1:1"), tmp_path)
    assert b.estop_reason() == "operator"
    assert b.corners() == {"A1": "x+y+"}
    assert b.last_zeroed() == (123.5, "watchdog")
    b.set_estop(None)
    b.set_corners(None)
    assert a.estop_reason() is None and a.corners() is None


def test_a_held_file_fails_within_the_bound_instead_of_waiting(tmp_path: Path) -> None:
    state = CardState("h/Dev1", tmp_path)
    state.set_estop(None)
    holder = sqlite3.connect(state.path, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")
    try:
        t0 = time.monotonic()
        with pytest.raises(sqlite3.OperationalError):
            state.set_estop("stop", timeout_s=0.05)
        assert time.monotonic() - t0 < 1.0
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    state.set_estop("stop", timeout_s=0.05)
    assert state.estop_reason() == "stop"


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permission bits")
def test_the_file_is_writable_by_every_user_of_the_pc(tmp_path: Path) -> None:
    old = os.umask(0o022)  # a user's usual umask: files are created 0644
    try:
        CardState("h/Dev1", tmp_path).set_estop("stop")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "h-Dev1.card.sqlite").stat().st_mode)
    assert mode == 0o666, oct(mode)  # the CLI of another user (or the service's) can write it too
