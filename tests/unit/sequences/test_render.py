"""Rendering: the same samples whatever the chunking, each cut chunk ending at 0 V, its spans tiling it."""

from __future__ import annotations

import numpy as np
import pytest

from daqctl.rig.config import Rig
from daqctl.sequences.compiler import compile_sequence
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
