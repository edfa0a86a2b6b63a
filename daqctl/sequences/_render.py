"""Samples: bounded chunks of quantised volts rendered from a segment plan, lazily.

Nothing is allocated per sample until a chunk is asked for; chunks are cut on an
all-zero instant where they can be (why: ``docs/internals/sequences.md``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from daqctl.drivers.base import Volts
from daqctl.sequences._plan import Quantiser, SegmentPlan, ramp_volts

#: A record as the renderer walks them: (first sample, samples, item index, level ref).
_Placed = tuple[int, int, int, int]


@dataclass(frozen=True)
class Chunk:
    """A bounded block of samples ready for the card, and where it sits in the sequence."""

    start: int
    volts: Volts
    #: (offset in chunk, length, item index) of each segment overlapping the chunk.
    spans: tuple[tuple[int, int, int], ...]


class SampleRenderer:
    """Renders a plan's ``total`` samples per channel on ``nch`` channels, chunk by chunk.

    Each chunk is rendered straight into an array of its own length (C-contiguous, every sample
    written once): where a chunk ends is read off the plan first. A constant level says at
    once whether its instants are all at 0 V; only a ramp's samples are looked at, and only
    those within the span being cut.
    """

    def __init__(self, plan: SegmentPlan, quantiser: Quantiser, nch: int, total: int) -> None:
        self.plan = plan
        self.quantiser = quantiser
        self.nch = nch
        self.total = total
        # (levels, nch, 1): a level's column, broadcast over a segment's samples
        self._level_cols = plan.levels.reshape(-1, nch)[:, :, None]
        self._zero_level: list[bool] = np.logical_not(plan.levels.reshape(-1, nch).any(axis=1)).tolist()
        rq0 = quantiser.array(plan.ramp_v0) if plan.ramp_v0.shape[0] else plan.ramp_v0
        #: Each ramp's rows: (row, v0, v1, quantised v0); a row with v0 == v1 is rendered from its quantised v0.
        self._ramp_rows = [
            [(row, float(plan.ramp_v0[r, row]), float(plan.ramp_v1[r, row]), float(rq0[r, row])) for row in range(nch)]
            for r in range(plan.ramp_v0.shape[0])
        ]

    def chunks(self, size: int, *, cut_on_zero: bool = True) -> Iterator[Chunk]:
        """Chunks of at most ``size`` samples per channel, each cut after its last all-zero instant if it has one.

        The rule, on the stream of samples: the next ``size`` samples are a span; the chunk ends
        after the span's last instant with every channel at 0 V, or is the whole span when it has
        none; what is left at the end (fewer than ``size``) is the last chunk. A segment's span
        is also split where a multiple of ``size`` samples falls inside it, as in
        :meth:`fixed_chunks`.

        ``cut_on_zero=False``: chunks of exactly ``size`` (the last one shorter).
        """
        records = self._placed()
        pending: deque[_Placed] = deque()  # the records from the one holding sample ``start`` on
        end = 0  # first sample after the records in pending
        start = 0
        while True:
            hi = start + size
            while end < hi:
                rec = next(records, None)
                if rec is None:
                    break
                pending.append(rec)
                end = rec[0] + rec[1]
            if end <= start:
                return
            if end < hi:
                cut = end  # what is left
            elif cut_on_zero:
                last = self._last_zero(pending, start, hi)
                cut = last + 1 if last >= 0 else hi
            else:
                cut = hi
            yield self._render(pending, start, cut, size)
            start = cut
            while pending and pending[0][0] + pending[0][1] <= start:
                pending.popleft()

    def fixed_chunks(self, size: int) -> Iterator[Chunk]:
        """The samples in chunks of exactly ``size`` per channel (the last one shorter)."""
        return self.chunks(size, cut_on_zero=False)

    def _placed(self) -> Iterator[_Placed]:
        """Every record of the plan in play order (blocks repeated), with its first sample; empty ones left out."""
        plan = self.plan
        rec = [
            (n, item, ref)
            for n, item, ref in zip(plan.rec_n.tolist(), plan.rec_item.tolist(), plan.rec_ref.tolist(), strict=True)
        ]
        at = 0
        for first, count, repeat in zip(
            plan.blk_first.tolist(), plan.blk_count.tolist(), plan.blk_repeat.tolist(), strict=True
        ):
            block = [r for r in rec[first : first + count] if r[0] > 0]
            for _ in range(repeat):
                for n, item, ref in block:
                    yield at, n, item, ref
                    at += n

    def _last_zero(self, pending: deque[_Placed], lo: int, hi: int) -> int:
        """The last sample in ``[lo, hi)`` with every channel at 0 V (-1: none), from the records covering it."""
        for a, n, _, ref in reversed(pending):
            if a >= hi:
                continue
            if a + n <= lo:
                break
            e = min(a + n, hi)
            if ref >= 0:
                if self._zero_level[ref]:
                    return e - 1
                continue
            s = max(a, lo)
            zero = self._ramp_zeros(-1 - ref, n, s - a, e - s)
            if zero.size:
                return s + int(zero[-1])
        return -1

    def _ramp_zeros(self, r: int, n: int, first: int, count: int) -> np.ndarray:
        """Offsets (from ``first``) of the samples ``first … first + count - 1`` of an ``n``-sample ramp at 0 V on
        every channel, computed as they are rendered."""
        rows = self._ramp_rows[r]
        if any(v0 == v1 and q0 != 0.0 for _, v0, v1, q0 in rows):
            return np.zeros(0, dtype=np.int64)
        zero = np.ones(count, dtype=bool)
        for _, v0, v1, _ in rows:
            if v0 != v1:
                zero &= self.quantiser.array(ramp_volts(v0, v1, n, first, count)) == 0.0
        return np.flatnonzero(zero)

    def _render(self, pending: deque[_Placed], lo: int, hi: int, size: int) -> Chunk:
        """The chunk of samples ``[lo, hi)``, from the records in ``pending`` (which cover it).

        Each record's part is one span, split where a multiple of ``size`` falls inside it.
        """
        out = np.empty((self.nch, hi - lo))
        spans: list[tuple[int, int, int]] = []
        q = self.quantiser
        for a, n, item, ref in pending:
            if a >= hi:
                break
            p = max(a, lo)
            e = min(a + n, hi)
            while p < e:
                stop = min(e, (p // size + 1) * size)
                o, take = p - lo, stop - p
                view = out[:, o : o + take]
                if ref >= 0:
                    view[...] = self._level_cols[ref]
                else:
                    done = p - a
                    for row, v0, v1, q0 in self._ramp_rows[-1 - ref]:
                        if v0 == v1:
                            view[row] = q0
                        else:
                            view[row] = q.array(ramp_volts(v0, v1, n, done, take))
                spans.append((o, take, item))
                p = stop
        return Chunk(lo, out, tuple(spans))
