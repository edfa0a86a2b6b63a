"""The player on the simulated card: one finite generation or a stream, and 0 V on every way out.

A short sequence is written whole, then started; a long one starts once the prefill is written
and the rest is streamed while it plays. Whatever stops it (a cancel or an e-stop's latch from
another thread, a chunk the card refuses, a KeyboardInterrupt) the card is aborted and given
0 V by the player itself, as the simulated card's own count of 0 V writes records, and the
outputs' state says ``zero`` only when that write succeeded.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from daqctl.control import player
from daqctl.control.player import PREFILL_CHUNKS, OutputState, StartGate, play
from daqctl.drivers.base import GenerationState, Timing, Volts
from daqctl.errors import DaqError
from daqctl.rig.config import Rig
from daqctl.safety.interlocks import CheckedSequence, Interlocks
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.simdaq import Fault, SimDaq, pci6733_capabilities


class LoggedCard(SimDaq):
    """The simulated card, logging each call that shapes a generation with the state it met."""

    def __init__(self, rig: Rig, *, speed: float = float("inf")) -> None:
        super().__init__(pci6733_capabilities(rig.daq), speed=speed, record=True)
        self.calls: list[tuple[str, GenerationState, int]] = []

    def configure(self, timing: Timing) -> None:
        self.calls.append(("configure", self.state, timing.samples_per_channel))
        super().configure(timing)

    def write(self, block: Volts) -> None:
        self.calls.append(("write", self.state, block.shape[1]))
        super().write(block)

    def start(self) -> None:
        self.calls.append(("start", self.state, 0))
        super().start()

    def abort(self) -> None:
        self.calls.append(("abort", self.state, 0))
        super().abort()

    def names(self) -> list[str]:
        return [name for name, _state, _n in self.calls]

    def written_before_start(self) -> int:
        return sum(n for name, state, n in self.calls if name == "write" and state is not GenerationState.RUNNING)

    def written_while_running(self) -> int:
        return sum(n for name, state, n in self.calls if name == "write" and state is GenerationState.RUNNING)


def pulses(count: int, *, wait_ms: float) -> dict[str, Any]:
    """``count`` 20 ms pulses of 3 A on A1.x, each followed by ``wait_ms`` at 0 A."""
    pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": 3.0, "width_ms": 20}
    return {"name": "player", "items": [pulse, {"type": "wait", "ms": wait_ms}] * count}


def checked(rig: Rig, doc: dict[str, Any]) -> CheckedSequence:
    compiled = compile_sequence(rig, parse_sequence(doc), rig.initial_corners())
    return Interlocks(rig).check(compiled, 0.0)


@pytest.fixture
def card(rig_2x2: Rig) -> LoggedCard:
    daq = LoggedCard(rig_2x2)
    daq.open()
    return daq


@pytest.fixture
def streamed_above(monkeypatch: pytest.MonkeyPatch) -> int:
    """Sequences longer than 100 000 samples per channel (1 s) are streamed."""
    monkeypatch.setattr(player, "FINITE_MAX_SAMPLES", 100_000)
    return 100_000


def test_a_short_sequence_is_one_finite_generation_written_whole_before_its_start(
    rig_2x2: Rig, card: LoggedCard
) -> None:
    seq = checked(rig_2x2, pulses(3, wait_ms=80))
    n = seq.compiled.samples_per_channel
    outputs = OutputState()
    result = play(card, seq, gate=StartGate(outputs))
    assert result.outcome == "completed" and result.samples_written == n
    assert card.timing is not None and not card.timing.streamed
    assert card.names().count("start") == 1 and card.names()[-1] == "start"  # every write came before it
    assert card.written_before_start() == n and card.written_while_running() == 0
    _, volts = card.recorded()
    assert volts.shape[1] == n and volts.max() > 0  # it played every sample, the pulses too
    assert (volts[:, -1] == 0.0).all() and card.all_zero()  # and it ends at 0 V
    assert outputs.state == "zero"


def test_a_long_sequence_starts_after_the_prefill_and_streams_the_rest_while_it_plays(
    rig_2x2: Rig, card: LoggedCard, streamed_above: int
) -> None:
    seq = checked(rig_2x2, pulses(12, wait_ms=230))  # 3 s: 300 000 samples per channel
    n = seq.compiled.samples_per_channel
    chunk = rig_2x2.daq.chunk_samples
    assert n > streamed_above
    outputs = OutputState()
    result = play(card, seq, gate=StartGate(outputs))
    assert result.outcome == "completed" and result.samples_written == n
    assert card.timing is not None and card.timing.streamed
    assert card.names().count("start") == 1
    assert PREFILL_CHUNKS * chunk <= card.written_before_start() < n  # the prefill, not the whole
    assert card.written_before_start() + card.written_while_running() == n
    assert all(k <= chunk for name, _s, k in card.calls if name == "write")  # chunk by chunk
    _, volts = card.recorded()
    assert volts.shape[1] == n and (volts[:, -1] == 0.0).all() and card.all_zero()
    assert outputs.state == "zero"


@pytest.mark.parametrize("how", ["cancel", "e-stop latch"])
def test_a_stop_from_another_thread_mid_stream_aborts_and_the_player_writes_0_v(
    rig_2x2: Rig, card: LoggedCard, streamed_above: int, how: str
) -> None:
    seq = checked(rig_2x2, pulses(12, wait_ms=230))
    n = seq.compiled.samples_per_channel
    outputs = OutputState()
    gate = StartGate(outputs)

    def stop_from_elsewhere(_t0_s: float) -> None:
        # cancel(): the gate aborts (0 V); an e-stop's latch only closes the gate, its zero comes apart
        if how == "cancel":
            stopper = threading.Thread(target=gate.abort, args=(card,))
        else:
            stopper = threading.Thread(target=gate.stop)
        stopper.start()
        stopper.join()

    zeros_before = card.zero_writes
    result = play(card, seq, gate=gate, on_start=stop_from_elsewhere)
    assert result.outcome == "aborted" and result.samples_written < n
    players_zero = 1 + (how == "cancel")  # the player's own zero, after the canceller's
    assert card.zero_writes == zeros_before + players_zero
    assert card.names()[-1] == "abort" and card.state is GenerationState.IDLE
    _, volts = card.recorded()
    assert volts.shape[1] < n  # it stopped before the end
    assert card.all_zero() and outputs.state == "zero"


def test_a_chunk_the_card_refuses_mid_stream_aborts_and_writes_0_v_before_the_error_goes_on(
    rig_2x2: Rig, card: LoggedCard, streamed_above: int
) -> None:
    seq = checked(rig_2x2, pulses(12, wait_ms=230))
    outputs = OutputState()
    zeros_before = card.zero_writes
    with pytest.raises(DaqError) as refused:
        play(card, seq, gate=StartGate(outputs), on_start=lambda _t0: card.inject_fault(Fault.WRITE_ERROR))
    assert refused.value.code == "daq.write"
    names = card.names()
    assert names.index("start") < len(names) - 2 and names[-2:] == ["write", "abort"]  # the refused chunk, then
    # the card's own zero after its failure, then the player's abort and its 0 V
    assert card.zero_writes == zeros_before + 2
    assert card.state is GenerationState.IDLE and card.all_zero()
    assert outputs.state == "zero"


def test_a_keyboard_interrupt_while_playing_aborts_the_running_card_and_leaves_it_at_0_v(rig_2x2: Rig) -> None:
    card = LoggedCard(rig_2x2, speed=1.0)  # real time: the card goes on playing unless it is aborted
    card.open()
    seq = checked(rig_2x2, pulses(3, wait_ms=80))
    outputs = OutputState()

    def interrupted(_t0_s: float) -> None:
        raise KeyboardInterrupt

    zeros_before = card.zero_writes
    with pytest.raises(KeyboardInterrupt):
        play(card, seq, gate=StartGate(outputs), on_start=interrupted)
    assert card.names()[-2:] == ["start", "abort"]
    assert card.state is GenerationState.IDLE and card.zero_writes == zeros_before + 1
    played = card.recorded()[1].shape[1]
    time.sleep(0.1)
    card.play_due()  # a card still running would play its samples now
    assert card.recorded()[1].shape[1] == played < seq.compiled.samples_per_channel
    assert card.all_zero() and outputs.state == "zero"
