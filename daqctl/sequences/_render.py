"""Samples: bounded chunks of quantised volts rendered from a segment plan, lazily.

Nothing is allocated per sample until a chunk is asked for; chunks are cut on an
all-zero instant where they can be (why: ``docs/internals/sequences.md``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from daqctl.drivers.base import Volts
from daqctl.sequences._plan import Quantiser, SegmentPlan, ramp_volts


@dataclass(frozen=True)
class Chunk:
    """A bounded block of samples ready for the card, and where it sits in the sequence."""

    start: int
    volts: Volts
    #: (offset in chunk, length, item index) of each segment overlapping the chunk.
    spans: tuple[tuple[int, int, int], ...]


class SampleRenderer:
    """Renders a plan's ``total`` samples per channel on ``nch`` channels, chunk by chunk."""

    def __init__(self, plan: SegmentPlan, quantiser: Quantiser, nch: int, total: int) -> None:
        self.plan = plan
        self.quantiser = quantiser
        self.nch = nch
        self.total = total

    def chunks(self, size: int, *, cut_on_zero: bool = True) -> Iterator[Chunk]:
        """Chunks of at most ``size`` samples per channel, each cut after its last all-zero instant if it has one.

        ``cut_on_zero=False``: chunks of exactly ``size`` (the last one shorter).
        """
        if not cut_on_zero:
            yield from self.fixed_chunks(size)
            return
        carry = np.zeros((self.nch, 0))
        carry_spans: list[tuple[int, int, int]] = []
        start = 0
        for chunk in self.fixed_chunks(size):
            shift = carry.shape[1]
            volts = np.concatenate([carry, chunk.volts], axis=1) if shift else chunk.volts
            spans = carry_spans + [(off + shift, n, item) for off, n, item in chunk.spans]
            while volts.shape[1] >= size:
                zero = np.flatnonzero(~volts[:, :size].any(axis=0))
                cut = int(zero[-1]) + 1 if zero.size else size
                head, spans = split_spans(spans, cut)
                yield Chunk(start, volts[:, :cut], tuple(head))
                start += cut
                volts = volts[:, cut:]
            carry, carry_spans = volts, spans
        if carry.shape[1]:
            yield Chunk(start, carry, tuple(carry_spans))

    def fixed_chunks(self, size: int) -> Iterator[Chunk]:
        """The samples in chunks of exactly ``size`` per channel (the last one shorter)."""
        plan = self.plan
        q = self.quantiser
        nch = self.nch
        total = self.total
        levels = plan.levels
        rq0, _ = plan.ramp_q(q)
        rec_n, rec_item, rec_ref = plan.rec_n.tolist(), plan.rec_item.tolist(), plan.rec_ref.tolist()
        start = 0
        buf = np.zeros((nch, min(size, total)))
        spans: list[tuple[int, int, int]] = []
        fill = 0
        for first, count, repeat in zip(
            plan.blk_first.tolist(), plan.blk_count.tolist(), plan.blk_repeat.tolist(), strict=True
        ):
            for _ in range(repeat):
                for j in range(first, first + count):
                    n, ref = rec_n[j], rec_ref[j]
                    done = 0
                    while done < n:
                        take = min(n - done, buf.shape[1] - fill)
                        view = buf[:, fill : fill + take]
                        if ref >= 0:
                            view[:] = levels[ref][:, None]
                        else:
                            r = -1 - ref
                            for row in range(nch):
                                v0, v1 = float(plan.ramp_v0[r, row]), float(plan.ramp_v1[r, row])
                                if v0 == v1:
                                    view[row] = rq0[r, row]
                                else:
                                    view[row] = q.array(ramp_volts(v0, v1, n, done, take))
                        spans.append((fill, take, rec_item[j]))
                        fill += take
                        done += take
                        if fill == buf.shape[1]:
                            yield Chunk(start, buf, tuple(spans))
                            start += fill
                            fill = 0
                            spans = []
                            buf = np.zeros((nch, min(size, total - start))) if start < total else buf
        if fill:
            yield Chunk(start, buf[:, :fill], tuple(spans))


def split_spans(
    spans: list[tuple[int, int, int]], cut: int
) -> tuple[list[tuple[int, int, int]], list[tuple[int, int, int]]]:
    """Spans (offset, length, item) before sample ``cut``, and those after it re-based to 0."""
    head: list[tuple[int, int, int]] = []
    tail: list[tuple[int, int, int]] = []
    for off, n, item in spans:
        if off + n <= cut:
            head.append((off, n, item))
        elif off >= cut:
            tail.append((off - cut, n, item))
        else:
            head.append((off, cut - off, item))
            tail.append((0, off + n - cut, item))
    return head, tail
