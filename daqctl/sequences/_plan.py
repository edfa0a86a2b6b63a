"""The segment plan: the compiled sequence as the card will play it, each distinct level once.

What the interlocks check in closed form and what the samples are rendered from: the
quantised levels, the ramps (quantised sample by sample), and a record (samples, item,
level) per segment of each block. Built block by block by :class:`PlanBuilder`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from daqctl.drivers.base import Volts
from daqctl.errors import Problem
from daqctl.rig import Rig
from daqctl.rig.memo import RigMemo
from daqctl.sequences._segments import Block, Segment
from daqctl.sequences._wiring import channel_plan

_EPS_V = 1e-9

#: A set of coil currents (coil, (first, last) A), sorted.
Currents = tuple[tuple[str, tuple[float, float]], ...]
#: Each rig's wiring of each set of coil currents it wired without a problem (read only: shared by its compiles).
_WIRED: RigMemo[Rig, dict[Currents, dict[int, tuple[float, float]]]] = RigMemo(lambda rig: {})
#: Sets kept per rig at most (then forgotten at once: a service compiling ramps of every current stays bounded).
_WIRED_MAX = 4096

I64 = np.ndarray


class Quantiser:
    """Rounds volts to the DAC's codes as the card does (two's complement, 1 LSB = range / 2**bits).

    Values are range-checked at compile time; the clamp only maps the nominal +max_v, which
    has no code of its own, to the top code (+9.999695 V on ±10 V, 16 bit).
    """

    def __init__(self, lsb_v: float, bits: int) -> None:
        self.lsb = lsb_v
        self.max_code = 2 ** (bits - 1) - 1
        self.min_code = -(2 ** (bits - 1))

    def scalar(self, v: float) -> float:
        """Quantise one level."""
        code = min(max(round(float(v) / self.lsb), self.min_code), self.max_code)
        return float(code * self.lsb + 0.0)  # + 0.0: -0.0 → 0.0, so a zero sample is exactly zero

    def array(self, v: np.ndarray) -> np.ndarray:
        """Quantise a ramp, sample by sample."""
        codes = np.rint(v / self.lsb)
        np.clip(codes, self.min_code, self.max_code, out=codes)
        out = codes * self.lsb
        out += 0.0
        return out


def ramp_volts(v0: float, v1: float, n: int, first: int, count: int) -> Volts:
    """Samples ``first … first + count - 1`` of an ``n``-sample ramp from ``v0`` to ``v1`` (both ends are samples).

    The interlocks' kernel computes each sample with this very expression, so what they
    check is bit for bit what is rendered.
    """
    k = np.arange(first, first + count, dtype=np.float64)
    out: Volts = v0 + (v1 - v0) * (k / max(n - 1, 1))
    return out


@dataclass(frozen=True)
class SegmentPlan:
    """The compiled sequence as the card will play it, each distinct level once.

    Record ``j`` is ``rec_n[j]`` samples of item ``rec_item[j]`` at level ``rec_ref[j]``: a row
    of :attr:`levels` (``ref ≥ 0``, quantised volts per channel, constant), or ramp ``-1 - ref``
    (volts per channel at its first and last sample, before quantisation: a ramp is
    quantised sample by sample). Block ``b`` plays records ``blk_first[b] …
    blk_first[b] + blk_count[b] - 1`` ``blk_repeat[b]`` times.
    """

    levels: np.ndarray
    ramp_v0: np.ndarray
    ramp_v1: np.ndarray
    rec_n: I64
    rec_item: I64
    rec_ref: I64
    blk_first: I64
    blk_count: I64
    blk_repeat: I64
    #: Each distinct set of commanded currents: coil → its largest commanded |current|, A.
    commanded: tuple[dict[str, float], ...] = ()
    #: Index into :attr:`commanded` of each record.
    rec_commanded: I64 = field(default_factory=lambda: np.zeros(0, np.int64))

    def ramp_q(self, quantiser: Quantiser) -> tuple[np.ndarray, np.ndarray]:
        """Each ramp's quantised volts at its first and last sample (its extremes: the ramp is monotone)."""
        return quantiser.array(self.ramp_v0), quantiser.array(self.ramp_v1)


class PlanBuilder:
    """Wires each block's segments, checks the card's range, interns each distinct level once."""

    def __init__(self, rig: Rig, channels: tuple[str, ...], quantiser: Quantiser) -> None:
        self.rig = rig
        self.channels = channels
        self.quantiser = quantiser
        self.nch = len(channels)
        self._levels: dict[tuple[tuple[int, float], ...], int] = {}
        self._ramps: dict[tuple[tuple[int, float, float], ...], int] = {}
        self.levels: list[list[float]] = []
        self.ramp_v0: list[list[float]] = []
        self.ramp_v1: list[list[float]] = []
        self.rec: list[tuple[int, int, int, int]] = []
        self._commanded: dict[Currents, int] = {}
        #: Each set of currents wired and checked without a problem: (level ref, commanded ref).
        self._known: dict[Currents, tuple[int, int]] = {}
        self.commanded: list[dict[str, float]] = []
        self.blk: list[tuple[int, int, int]] = []

    def add(self, b: Block, problems: list[Problem]) -> None:
        """Record one block: each segment wired, its volts range-checked, its level interned.

        A set of currents that wired and checked without a problem is not wired or checked again
        (:attr:`_known`): most of a sequence's segments repeat a few sets. One that had a problem
        is, so that every item asking for it is named.
        """
        self.blk.append((len(self.rec), len(b.segments), b.repeat))
        for s in b.segments:
            key: Currents = tuple(sorted(s.coil_currents.items()))
            known = self._known.get(key)
            if known is None:
                plan, ok = self._wire(s, key, problems)
                ok = self._in_range(s, plan, problems) and ok
                known = (self.ref(plan), self.commanded_ref(key))
                if ok:
                    self._known[key] = known
            self.rec.append((s.n, s.item_index, *known))

    def _in_range(self, s: Segment, plan: dict[int, tuple[float, float]], problems: list[Problem]) -> bool:
        """Whether every volt of the segment's plan is within the card's range (each one outside said)."""
        lo, hi = self.rig.daq.min_v, self.rig.daq.max_v
        ok = True
        for row, (v0, v1) in plan.items():
            for v in (v0, v1):
                if not (lo - _EPS_V <= v <= hi + _EPS_V) or not math.isfinite(v):
                    ok = False
                    ch = self.channels[row]
                    problems.append(
                        Problem(
                            loc=f"items[{s.item_index}]",
                            message=f"channel {ch} would need {v:.4g} V, outside the card's [{lo:g}, {hi:g}] V",
                            value=round(v, 6),
                            limit=[lo, hi],
                            kind="range",
                        )
                    )
        return ok

    def _wire(self, s: Segment, key: Currents, problems: list[Problem]) -> tuple[dict[int, tuple[float, float]], bool]:
        """The segment's channel volts (:func:`~daqctl.sequences._wiring.channel_plan`) and whether they wired
        without a problem.

        Segments with the same currents wire the same way, and most sequences compiled on a rig
        drive the currents the ones before them did: what wired without a problem is kept with
        the rig (:data:`_WIRED`).
        """
        wired = _WIRED(self.rig)
        plan = wired.get(key)
        if plan is not None:
            return plan, True
        mine: list[Problem] = []
        plan = channel_plan(self.rig, s, mine)
        if mine:
            problems.extend(mine)
            return plan, False
        if len(wired) >= _WIRED_MAX:
            wired.clear()
        wired[key] = plan
        return plan, True

    def commanded_ref(self, key: Currents) -> int:
        """Index of a set of commanded currents (each distinct set once)."""
        ref = self._commanded.get(key)
        if ref is None:
            ref = self._commanded[key] = len(self.commanded)
            self.commanded.append({c: max(abs(a0), abs(a1)) for c, (a0, a1) in key})
        return ref

    def ref(self, plan: dict[int, tuple[float, float]]) -> int:
        """The record's level: a row of quantised constant volts (``≥ 0``), or a ramp ``-1 - ref``."""
        if all(v0 == v1 for v0, v1 in plan.values()):
            key = tuple(sorted((row, v0) for row, (v0, _) in plan.items()))
            ref = self._levels.get(key)
            if ref is None:
                row_v = [0.0] * self.nch
                for row, v in key:
                    row_v[row] = self.quantiser.scalar(v)
                ref = self._levels[key] = len(self.levels)
                self.levels.append(row_v)
            return ref
        rkey = tuple(sorted((row, v0, v1) for row, (v0, v1) in plan.items()))
        r = self._ramps.get(rkey)
        if r is None:
            v0s, v1s = [0.0] * self.nch, [0.0] * self.nch
            for row, v0, v1 in rkey:
                v0s[row], v1s[row] = v0, v1
            r = self._ramps[rkey] = len(self.ramp_v0)
            self.ramp_v0.append(v0s)
            self.ramp_v1.append(v1s)
        return -1 - r

    def build(self) -> SegmentPlan:
        """The plan of every block added."""
        nch = self.nch
        rec = np.array(self.rec, dtype=np.int64).reshape(-1, 4)
        blk = np.array(self.blk, dtype=np.int64).reshape(-1, 3)
        return SegmentPlan(
            levels=np.array(self.levels, dtype=np.float64).reshape(-1, nch),
            ramp_v0=np.array(self.ramp_v0, dtype=np.float64).reshape(-1, nch),
            ramp_v1=np.array(self.ramp_v1, dtype=np.float64).reshape(-1, nch),
            rec_n=np.ascontiguousarray(rec[:, 0]),
            rec_item=np.ascontiguousarray(rec[:, 1]),
            rec_ref=np.ascontiguousarray(rec[:, 2]),
            blk_first=np.ascontiguousarray(blk[:, 0]),
            blk_count=np.ascontiguousarray(blk[:, 1]),
            blk_repeat=np.ascontiguousarray(blk[:, 2]),
            commanded=tuple(self.commanded),
            rec_commanded=np.ascontiguousarray(rec[:, 3]),
        )
