"""The coils' heat outlives the process: stored in the journal's SQLite file, restored cooled by the wall time."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.cli.main import main
from daqctl.control.controller import RigController
from daqctl.drivers.card_state import CardState
from daqctl.errors import InterlockTripped
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.service.journal import Journal, JournalHeatStore
from tests.conftest import RIGS

#: 15 pulses of 8 A, 96 ms on / 104 ms off on A1.x (each flows 99.3 ms with the converter's lag
#: tail, under the 100 ms limit): 3 s, duty 0.5, I²t ≈ 69 of 100 A²s (τ 5 s).
HEAVY: dict[str, Any] = {
    "items": [
        item
        for _ in range(15)
        for item in ({"type": "pulse", "coils": ["A1.x"], "current_a": 8, "width_ms": 96}, {"type": "wait", "ms": 104})
    ]
}


class RecordingStore(JournalHeatStore):
    """The journal's store, keeping every document saved (the first is what a kill -9 mid-play leaves)."""

    def __init__(self, journal: Journal) -> None:
        super().__init__(journal)
        self.saved: list[dict[str, Any]] = []

    def save(self, document: dict[str, Any]) -> None:
        self.saved.append(document)
        super().save(document)


@pytest.fixture
def journal(tmp_path: Path) -> Any:
    j = Journal(tmp_path / "journal.sqlite3")
    yield j
    j.close()


def _wall(monkeypatch: pytest.MonkeyPatch, t: float, *, jump_s: float = 0.0) -> None:
    """Time is ``t`` on the wall clock; the machine's monotonic clock moved as much (less ``jump_s``).

    ``jump_s``: how far the wall clock was set forward, which the monotonic clock never sees.
    """
    monkeypatch.setattr("daqctl.control.controller.time.time", lambda: t)
    monkeypatch.setattr("daqctl.control.controller._monotonic", lambda: t - 900_000.0 - jump_s, raising=False)


def test_heat_is_restored_cooled_by_the_time_that_passed(
    rig_2x2: Rig, journal: Journal, monkeypatch: pytest.MonkeyPatch
) -> None:
    _wall(monkeypatch, 1_000_000.0)
    first = build_simulator(rig_2x2, physics=False)
    with first:
        first.attach_heat_store(JournalHeatStore(journal))
        p1 = 100 * (1 - first.run(parse_sequence(HEAVY)).i2t_headroom["A1.x"])  # its peak, at the last pulse's end
        hot = first.interlocks.i2t_now(first.driver.clock_s())["A1.x"]
    assert 60 < hot < 80
    # A new process: its device clock starts again at 0; 10 s of wall time have passed.
    _wall(monkeypatch, 1_000_010.0)
    second = build_simulator(rig_2x2, physics=False)
    with second:
        second.attach_heat_store(JournalHeatStore(journal))
        restored = second.interlocks.i2t_now(second.driver.clock_s())["A1.x"]
        assert restored == pytest.approx(hot * 2.718281828459045 ** (-10 / 5.0), rel=1e-9)
        assert second.status()["i2t_headroom"]["A1.x"] == pytest.approx(1 - restored / 100, abs=1e-6)
        # the next dose starts from the restored heat, not from cold coils
        again = second.run(parse_sequence(HEAVY))
        assert 100 * (1 - again.i2t_headroom["A1.x"]) == pytest.approx(
            p1 + restored * 2.718281828459045 ** (-2.896 / 5)
        )  # 14 periods + 96 ms


def test_a_crash_while_playing_leaves_the_sequence_counted(
    rig_2x2: Rig, journal: Journal, monkeypatch: pytest.MonkeyPatch
) -> None:
    _wall(monkeypatch, 2_000_000.0)
    store = RecordingStore(journal)
    c = build_simulator(rig_2x2, physics=False)
    with c:
        c.attach_heat_store(store)
        c.run(parse_sequence(HEAVY))
    # saved before the first sample (a bound with slack), at the start (exact), after the end
    assert [d["playing"] is not None for d in store.saved] == [True, True, False]
    assert store.saved[1]["playing"]["end"] == pytest.approx(2_000_000.0 + 3.00001)
    # What a kill -9 at any moment of the play leaves: the document saved at the start.
    journal_text = json.dumps(store.saved[1])
    JournalHeatStore(journal).save(json.loads(journal_text))
    for wall in (2_000_001.0, 2_000_003.0):  # mid-sequence, or as it would have ended
        _wall(monkeypatch, wall)
        after = build_simulator(rig_2x2, physics=False)
        with after:
            after.attach_heat_store(JournalHeatStore(journal))
            # the heat of the whole sequence is counted: the same dose again is refused...
            with pytest.raises(InterlockTripped, match=r"coil A1\.x I²t"):
                after.run(parse_sequence(HEAVY))
    # ...as it would be had the sequence completed; on cold coils it passes
    cold = build_simulator(rig_2x2, physics=False)
    with cold:
        cold.run(parse_sequence(HEAVY))
        with pytest.raises(InterlockTripped, match=r"coil A1\.x I²t"):
            cold.run(parse_sequence(HEAVY))


def test_an_unreadable_store_is_taken_as_every_coil_at_its_budget(rig_2x2: Rig, journal: Journal) -> None:
    with journal._tx():
        journal._put(JournalHeatStore.KEY, "{not json")
    c = build_simulator(rig_2x2, physics=False)
    with c:
        c.attach_heat_store(JournalHeatStore(journal))
        assert all(v == pytest.approx(0.0, abs=1e-9) for v in c.status()["i2t_headroom"].values())
        with pytest.raises(InterlockTripped, match="I²t"):
            c.run(parse_sequence({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 10}]}))


def test_cli_run_and_validate_share_the_heat_of_a_state_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = str(RIGS / "daa-2x2.toml")
    heavy = tmp_path / "heavy.json"
    heavy.write_text(json.dumps(HEAVY))
    state = tmp_path / "state"
    assert main(["validate", str(heavy), "--rig", rig, "--state-dir", str(state)]) == 0
    assert main(["run", str(heavy), "--rig", rig, "--state-dir", str(state), "--json"]) == 0
    capsys.readouterr()
    # the same dose again, right after: refused from the stored heat, valid from cold coils
    assert main(["validate", str(heavy), "--rig", rig, "--state-dir", str(state)]) == 3
    assert "coil A1.x I²t" in capsys.readouterr().err
    assert main(["validate", str(heavy), "--rig", rig]) == 0
    assert (state / "journal.sqlite3").exists()


def test_a_sequence_that_starts_after_its_check_is_committed_as_it_played(rig_2x2: Rig) -> None:
    # The check assumes the sequence starts at once; the card may start it later (writes, a slow
    # start), and the coil cools meanwhile: what is committed is the state of the actual start.
    from daqctl.safety.interlocks import Interlocks
    from daqctl.sequences.compiler import compile_sequence

    heavy = compile_sequence(rig_2x2, parse_sequence(HEAVY))
    il = Interlocks(rig_2x2)
    il.commit(il.check(heavy, 0.0), 0.0, heavy.summary.duration_s, completed=True)
    t = heavy.summary.duration_s
    light = compile_sequence(rig_2x2, parse_sequence({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 5}]}))
    late = il.check(light, t)  # checked at t, started 2 s later
    exact = Interlocks(rig_2x2)
    exact.restore(il.heat(), t)
    il.commit(late, t + 2.0, t + 2.0 + light.summary.duration_s, completed=True)
    on_time = exact.check(light, t + 2.0)
    assert il.heat().coils["A1.x"].i2t_a2s == pytest.approx(on_time.i2t_end["A1.x"], rel=1e-12)


# ---- the card outlives the process: what it held after a crash, whose heat, which clock ----------


def _card_controller(rig: Rig, card: CardState) -> RigController:
    """A controller whose card keeps its own state file (the simulated card stands in for the PCI-6733)."""
    from daqctl.sim_backend.simdaq import SimDaq, pci6733_capabilities

    return RigController(rig, SimDaq(pci6733_capabilities(rig.daq)), card=card)


def _left_by_a_kill_mid_play(rig: Rig, card: CardState, wall_s: float) -> tuple[float, float]:
    """Store what a kill -9 while HEAVY plays leaves on the card (the document saved at its start).

    Returns A1.x's accumulator bound and its highest level (8 A, as the card's DAC quantises it).
    """
    from daqctl.safety.heat import encode
    from daqctl.safety.interlocks import Interlocks
    from daqctl.sequences.compiler import compile_sequence

    il = Interlocks(rig)
    checked = il.check(compile_sequence(rig, parse_sequence(HEAVY)), 0.0)
    playing = il.heat_while_playing(checked, 0.0)
    card.put(CardState.HEAT, encode(playing.shifted(wall_s), rig, wall_s))
    card.set_corners(None)
    assert playing.playing is not None
    level = checked.compiled.summary.peak_current_a["A1.x"]
    assert level == pytest.approx(8.0, abs=1e-3)
    return playing.playing.i2t_a2s["A1.x"], level


@pytest.mark.parametrize("zeroed_after_s", [20.0, None])
def test_after_a_crash_mid_play_each_coil_held_its_highest_level_until_the_recorded_zero(
    rig_2x2: Rig, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, zeroed_after_s: float | None
) -> None:
    from daqctl.safety.interlocks import cool

    t0 = 3_000_000.0
    card = CardState("lab/Dev1", tmp_path)
    peak, level = _left_by_a_kill_mid_play(rig_2x2, card, t0)
    card.record_zeroed(t0 - 50.0, by="watchdog")  # a zero from before the play proves nothing about it
    if zeroed_after_s is not None:
        card.record_zeroed(t0 + zeroed_after_s, by="watchdog")  # the watchdog's 0 V, 20 s after the start
    _wall(monkeypatch, t0 + 21.0)
    c = _card_controller(rig_2x2, card)
    with c:  # the open reads the card's state
        h = c.interlocks.i2t_now(c.driver.clock_s())["A1.x"]
        # A1.x carried 8 A (HEAVY's level) from a crash anywhere in the sequence (0 … 3 s) until the
        # zero (or, with none recorded, until now), then idled: the worst of the two ends.
        zero_s = 20.0 if zeroed_after_s is not None else 21.0
        held = [cool(cool(peak, zero_s - crash, level, 5.0), 21.0 - zero_s, 0.0, 5.0) for crash in (0.0, 3.0)]
        expected = max(held)
        assert h == pytest.approx(expected, rel=1e-6)
        assert h > 100.0  # over the budget: 8 A held for many τ tends to 8²·5 = 320 A²s
        with pytest.raises(InterlockTripped, match=r"coil A1\.x I²t"):
            c.run(parse_sequence({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 2, "width_ms": 10}]}))


def test_heat_another_rig_stored_gives_every_coil_the_hottest_coil_it_names(
    rig_2x2: Rig, journal: Journal, monkeypatch: pytest.MonkeyPatch
) -> None:
    t0 = 4_000_000.0
    _wall(monkeypatch, t0)
    coils = {"A1.x": {"i2t_a2s": 0.0, "at": t0, "pulses": []}, "B7.x": {"i2t_a2s": 95.0, "at": t0, "pulses": []}}
    JournalHeatStore(journal).save({"version": 1, "rig": "conveyor-other", "saved_at": t0, "coils": coils})
    c = build_simulator(rig_2x2, physics=False)
    with c:
        c.attach_heat_store(JournalHeatStore(journal))
        heat = c.interlocks.i2t_now(c.driver.clock_s())
        assert heat and all(v == pytest.approx(95.0, rel=1e-9) for v in heat.values()), heat
        with pytest.raises(InterlockTripped, match=r"coil A1\.x I²t"):  # 95·e^(−0.1/5) + 10²·0.096 > 100 A²s
            c.run(parse_sequence({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 10, "width_ms": 96}]}))


def test_a_wall_clock_set_forward_does_not_cool_the_coils(
    rig_2x2: Rig, journal: Journal, monkeypatch: pytest.MonkeyPatch
) -> None:
    t0 = 5_000_000.0
    _wall(monkeypatch, t0)
    first = build_simulator(rig_2x2, physics=False)
    with first:
        first.attach_heat_store(JournalHeatStore(journal))
        first.run(parse_sequence(HEAVY))
        hot = first.interlocks.i2t_now(first.driver.clock_s())["A1.x"]
    # 1 s later, but the wall clock was set an hour forward meanwhile (NTP, a user): the
    # machine's monotonic clock says 1 s.
    _wall(monkeypatch, t0 + 3601.0, jump_s=3600.0)
    second = build_simulator(rig_2x2, physics=False)
    with second:
        second.attach_heat_store(JournalHeatStore(journal))
        restored = second.interlocks.i2t_now(second.driver.clock_s())["A1.x"]
    assert restored == pytest.approx(hot * 2.718281828459045 ** (-1 / 5.0), rel=1e-9)


def test_a_fault_latch_is_the_cards_until_an_operator_resets_it(rig_2x2: Rig, tmp_path: Path) -> None:
    from daqctl.errors import DeviceLost, EStopLatched
    from daqctl.sim_backend.simdaq import Fault

    card = CardState("lab/Dev1", tmp_path)
    pulse = parse_sequence({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 2, "width_ms": 10}]})
    c = _card_controller(rig_2x2, card)
    with c:
        c.driver.inject_fault(Fault.DEVICE_LOST, at_sample=100)  # type: ignore[attr-defined]
        with pytest.raises(DeviceLost):
            c.run(pulse)
    reason = card.estop_reason()
    assert reason is not None and reason.startswith("device lost")
    again = _card_controller(rig_2x2, card)  # the next owner of the card: latched from the start
    with again:
        with pytest.raises(EStopLatched, match="device lost"):
            again.run(pulse)
        again.reset_estop()  # outputs confirmed at 0 V by the open
        assert card.estop_reason() is None
    with _card_controller(rig_2x2, card) as third:
        assert third.run(pulse).outcome == "completed"
