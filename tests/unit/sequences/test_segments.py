"""Segments and blocks: the corners and pulses replayed per block agree with every segment played one by one."""

from __future__ import annotations

from typing import Any

from daqctl.rig.config import Rig
from daqctl.sequences.compiler import CompiledSequence, compile_sequence
from daqctl.sequences.document import parse_sequence

STEP_X = {"type": "step", "axis": "x", "direction": "+", "driving_a": 3.0, "holding_a": 1.0, "return_a": 7.0}


def _compiled(rig: Rig) -> CompiledSequence:
    items: list[dict[str, Any]] = [
        {"type": "home", "corner": "x+y+"},  # every MPM on x+: the first step repositions them all
        {**STEP_X, "repeat": 6},
        {"type": "wait", "ms": 3},
        {"type": "pulse", "coils": ["A1.y"], "current_a": -4.0},
        {**STEP_X, "axis": "y", "direction": "-", "skip_return": True, "repeat": 3},
    ]
    return compile_sequence(rig, parse_sequence({"items": items}))


def _replayed(compiled: CompiledSequence, played: int) -> tuple[dict[str, str], int]:
    """Each segment in time order: whole ones move their MPMs and count, the one cut short leaves its sides unknown."""
    corners = dict(compiled.initial_corners)
    pulses = 0
    for s in compiled.segments():
        if s.start >= played:
            break
        if s.start + s.n > played:
            s.apply_unknown(corners)
            break
        s.apply(corners)
        pulses += s.kind in ("driving", "return", "reposition", "home", "pulse")
    return corners, pulses


def test_corners_and_pulses_per_block_match_every_segment_played_one_by_one(rig_2x2: Rig) -> None:
    compiled = _compiled(rig_2x2)
    # The repeated step is one block played several times (its corners reach a fixed point).
    assert any(b.repeat > 1 for b in compiled.blocks())
    cuts = sorted(
        {0, 1, compiled.samples_per_channel} | {s.start + d for s in compiled.segments() for d in (0, 1, s.n)}
    )
    for played in cuts:
        corners, pulses = _replayed(compiled, played)
        assert compiled.corners_after(played) == corners, played
        assert compiled.pulses_in(played) == pulses, played
    assert compiled.corners_after(compiled.samples_per_channel) == compiled.summary.final_corners
    assert compiled.pulses_in(compiled.samples_per_channel) == compiled.summary.pulse_count


def test_nothing_known_played_leaves_every_side_the_sequence_switches_unknown(rig_2x2: Rig) -> None:
    compiled = _compiled(rig_2x2)
    corners = compiled.corners_after(None)
    # The home and the steps switch both axes of every MPM.
    assert corners == {a: "x?y?" for a in rig_2x2.actuator_ids}
