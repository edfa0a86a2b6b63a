"""Rendering: the same samples whatever the chunking, each cut chunk ending at 0 V, its spans tiling it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from daqctl.rig.config import Rig
from daqctl.sequences.compiler import Chunk, CompiledSequence, compile_sequence, ramp_volts
from daqctl.sequences.document import parse_sequence

ITEMS = [
    {"type": "pulse", "coils": ["A1.x"], "current_a": 2.5, "width_ms": 3},
    {"type": "ramp", "coils": ["A2.x"], "from_a": -3.0, "to_a": 4.0, "ms": 2.5},
    {"type": "pulse", "coils": ["A1.y"], "current_a": -1.0, "width_ms": 1},
    {"type": "wait", "ms": 0.5},
    {"type": "step", "axis": "x", "direction": "+", "driving_a": 3.0, "holding_a": 1.0, "return_a": 7.0, "repeat": 4},
]


@pytest.mark.parametrize("size", [1, 7, 333, 2000, 10**6])
@pytest.mark.parametrize("cut_on_zero", [True, False])
def test_chunks_render_the_same_samples_whatever_the_chunking(rig_2x2: Rig, size: int, cut_on_zero: bool) -> None:
    compiled = compile_sequence(rig_2x2, parse_sequence({"items": ITEMS}))
    whole = compiled.volts()
    chunks = list(compiled.chunks(size, cut_on_zero=cut_on_zero))
    assert np.array_equal(np.concatenate([c.volts for c in chunks], axis=1), whole)
    assert whole.shape[1] == compiled.samples_per_channel and not whole[:, -1].any()
    start = 0
    for c in chunks:
        assert c.start == start
        n = c.volts.shape[1]
        assert 1 <= n <= size
        # The spans tile the chunk, in order.
        assert [off for off, _, _ in c.spans] == list(np.cumsum([0] + [m for _, m, _ in c.spans])[:-1])
        assert sum(m for _, m, _ in c.spans) == n
        if cut_on_zero and c is not chunks[-1]:
            span = whole[:, start : start + size]
            if (~span.any(axis=0)).any():  # a span with an all-zero instant is cut right after its last one
                assert not c.volts[:, -1].any()
                assert span[:, n:].any(axis=0).all()
            else:
                assert n == size
        elif not cut_on_zero and c is not chunks[-1]:
            assert n == size
        start += n
    assert start == compiled.samples_per_channel


def test_spans_name_the_item_each_sample_comes_from(rig_2x2: Rig) -> None:
    compiled = compile_sequence(rig_2x2, parse_sequence({"items": ITEMS}))
    per_sample = np.concatenate(
        [np.repeat([item for _, _, item in c.spans], [m for _, m, _ in c.spans]) for c in compiled.chunks(500)]
    )
    expected = np.concatenate([np.full(s.n, s.item_index) for s in compiled.segments()])
    assert np.array_equal(per_sample, expected)


def reference_chunks(compiled: CompiledSequence, size: int, cut_on_zero: bool) -> list[Chunk]:
    """The chunks by the rule, the slow and plain way: every record rendered whole, the stream cut where it says.

    The next ``size`` samples are a span; a chunk ends after the span's last instant with every
    channel at 0 V (``cut_on_zero``), or is the whole span; what is left at the end is the last
    chunk. A chunk's spans are its records' parts, split where a multiple of ``size`` falls.
    """
    plan, q = compiled.plan, compiled.quantiser
    parts: list[np.ndarray] = []
    items: list[np.ndarray] = []
    starts = [0]
    for first, count, repeat in zip(plan.blk_first, plan.blk_count, plan.blk_repeat, strict=True):
        for _ in range(int(repeat)):
            for j in range(int(first), int(first + count)):
                n, item, ref = int(plan.rec_n[j]), int(plan.rec_item[j]), int(plan.rec_ref[j])
                if ref >= 0:
                    v = np.repeat(plan.levels[ref][:, None], n, axis=1)
                else:
                    r = -1 - ref
                    v = np.array(
                        [
                            q.array(ramp_volts(float(v0), float(v1), n, 0, n) if v0 != v1 else np.full(n, float(v0)))
                            for v0, v1 in zip(plan.ramp_v0[r], plan.ramp_v1[r], strict=True)
                        ]
                    ).reshape(len(compiled.channels), n)
                parts.append(v)
                items.append(np.full(n, item))
                starts.append(starts[-1] + n)
    whole = np.concatenate(parts, axis=1)
    item_of = np.concatenate(items)
    total = whole.shape[1]
    out: list[Chunk] = []
    start = 0
    while start < total:
        cut = min(start + size, total)
        if cut - start == size and cut_on_zero:
            zero = np.flatnonzero(~whole[:, start:cut].any(axis=0))
            if zero.size:
                cut = start + int(zero[-1]) + 1
        edges = sorted(
            {start, cut, *(s for s in starts if start < s < cut), *range(-(-start // size) * size, cut, size)}
        )
        edges = [e for e in edges if start <= e <= cut]
        spans = tuple((a - start, b - a, int(item_of[a])) for a, b in itertools.pairwise(edges))
        out.append(Chunk(start, whole[:, start:cut], spans))
        start = cut
    return out


REFERENCE_SEQUENCES = {
    # ramps: one through 0 A, one from 0 A up (its first samples quantise to 0 V), one down to 0 A,
    # one so shallow that it stays at 0 V for a while; waits between them
    "ramps and waits": [
        {"type": "ramp", "coils": ["A2.x"], "from_a": -3.0, "to_a": 4.0, "ms": 2.5},
        {"type": "ramp", "coils": ["A1.x"], "from_a": 0.0, "to_a": 2.0, "ms": 1.3},
        {"type": "wait", "ms": 0.07},
        {"type": "ramp", "coils": ["A1.y", "A2.y"], "from_a": 2.0, "to_a": 0.0, "ms": 0.9},
        {"type": "ramp", "coils": ["A2.y"], "from_a": -0.002, "to_a": 0.003, "ms": 0.6},
        {"type": "pulse", "coils": ["A1.x"], "current_a": 2.5, "width_ms": 0.3},
    ],
    # a step repeated, and pulses repeated through a step's repeat count
    "repeats": [
        {
            "type": "step",
            "axis": "x",
            "direction": "+",
            "driving_a": 3.0,
            "holding_a": 1.0,
            "return_a": 7.0,
            "repeat": 3,
        },
        {"type": "wait", "ms": 0.2},
        {"type": "step", "axis": "y", "direction": "-", "driving_a": 3.0, "return_a": 7.0, "repeat": 2},
    ],
    # coils taking turns with no gap: no all-zero instant for long stretches
    "coils taking turns": [
        {"type": "pulse", "coils": ["A1.x"], "current_a": 2.0, "width_ms": 2.0},
        {"type": "pulse", "coils": ["A2.x"], "current_a": -2.0, "width_ms": 2.0},
        {"type": "ramp", "coils": ["A1.y"], "from_a": 1.0, "to_a": -1.0, "ms": 2.5},
        {"type": "pulse", "coils": ["A2.y"], "current_a": 3.0, "width_ms": 1.25},
        {"type": "pulse", "coils": ["A1.x", "A2.y"], "current_a": 1.0, "width_ms": 1.5},
    ],
}


@pytest.mark.parametrize("name", sorted(REFERENCE_SEQUENCES))
@pytest.mark.parametrize("size", [1, 2, 7, 64, 333, 2000, 4096, 10**6])
@pytest.mark.parametrize("cut_on_zero", [True, False])
def test_chunks_are_the_reference_renderings(rig_2x2: Rig, name: str, size: int, cut_on_zero: bool) -> None:
    compiled = compile_sequence(rig_2x2, parse_sequence({"pulse_ms": 0.5, "items": REFERENCE_SEQUENCES[name]}))
    got = list(compiled.chunks(size, cut_on_zero=cut_on_zero))
    want = reference_chunks(compiled, size, cut_on_zero)
    assert [(c.start, c.volts.shape[1], c.spans) for c in got] == [(c.start, c.volts.shape[1], c.spans) for c in want]
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g.volts, w.volts)
        assert g.volts.flags.c_contiguous  # what the card and the plant take without a copy


def test_the_reference_sequences_have_0_v_inside_ramps_and_long_stretches_without(rig_2x2: Rig) -> None:
    """What the comparison above rests on: all-zero instants inside ramps (a cut there), and no 0 V for a while."""

    def compiled(name: str) -> CompiledSequence:
        return compile_sequence(rig_2x2, parse_sequence({"pulse_ms": 0.5, "items": REFERENCE_SEQUENCES[name]}))

    ramps = compiled("ramps and waits")
    zero = np.logical_not(ramps.volts().any(axis=0))
    inside_ramps = np.concatenate(
        [np.arange(s.start + 1, s.start + s.n - 1) for s in ramps.segments() if s.kind == "ramp"]
    )
    assert np.count_nonzero(zero[inside_ramps]) >= 2
    turns = compiled("coils taking turns")
    zeros_at = np.flatnonzero(np.logical_not(turns.volts().any(axis=0)))
    assert zeros_at.tolist() == [turns.samples_per_channel - 1]  # 0 V only at the very end
    assert turns.samples_per_channel > 2 * 333  # several full chunks of 333
