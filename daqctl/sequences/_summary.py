"""The summary: what a sequence will do, counted block by block before a sample exists.

Pulses, ramps and steps counted per block (a repeated block once, times its repeats),
the corners it leaves, and each coil's peak current on the levels the card will play.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daqctl.rig import Rig
from daqctl.rig.memo import RigMemo
from daqctl.sequences._plan import Quantiser, SegmentPlan
from daqctl.sequences._segments import PULSE_KINDS, Block


@dataclass(frozen=True)
class Summary:
    """What a sequence will do, known before a sample is played."""

    duration_s: float
    samples_per_channel: int
    sample_rate_hz: float
    pulse_count: int
    ramp_count: int
    step_count: int
    #: Largest |current| each wired coil carries in the samples the card will play (quantised
    #: level through the converter, its offset included), A.
    peak_current_a: dict[str, float]
    initial_corners: dict[str, str]
    final_corners: dict[str, str]
    channels: tuple[str, ...]


class SummaryTally:
    """Counts the blocks of an expansion as they come, from the corners it starts at."""

    def __init__(self, initial_corners: dict[str, str]) -> None:
        self.initial_corners = dict(initial_corners)
        self.final_corners = dict(initial_corners)
        self.pulses = self.ramps = self.steps = 0
        self.total = 0

    def add(self, b: Block) -> None:
        """Count one block (its corners applied once: a repeated block's corners are a fixed point of it)."""
        for s in b.segments:
            s.apply(self.final_corners)
            if s.kind in PULSE_KINDS:
                self.pulses += b.repeat
            elif s.kind == "ramp":
                self.ramps += b.repeat
            if s.kind == "driving":
                self.steps += b.repeat
        self.total = b.start + b.n

    def summary(self, rig: Rig, channels: tuple[str, ...], plan: SegmentPlan, quantiser: Quantiser) -> Summary:
        """The summary of every block counted, with the peaks of the plan they compiled to."""
        rate = rig.daq.sample_rate_hz
        return Summary(
            duration_s=self.total / rate,
            samples_per_channel=self.total,
            sample_rate_hz=rate,
            pulse_count=self.pulses,
            ramp_count=self.ramps,
            step_count=self.steps,
            peak_current_a=played_peaks(rig, plan, quantiser),
            initial_corners=dict(self.initial_corners),
            final_corners=self.final_corners,
            channels=channels,
        )


def played_peaks(rig: Rig, plan: SegmentPlan, quantiser: Quantiser) -> dict[str, float]:
    """Largest |current| of each wired coil over the samples the card will play.

    Each constant level once, and each ramp at its ends (quantisation is monotone, so a
    linear ramp's extreme samples are its first and last); undriven samples are 0 V and
    carry the converter's offset.
    """
    volts = plan.levels
    if plan.ramp_v0.shape[0]:
        rq0, rq1 = plan.ramp_q(quantiser)
        volts = np.concatenate([volts, rq0, rq1], axis=0)
    names, rows, gains, offsets = _wired_coils(rig)
    if not names:
        return {}
    # every wired coil's current on every level at once: gain · V + offset, as the converter does
    current = gains * volts[:, rows] + offsets
    return dict(zip(names, np.abs(current).max(axis=0).tolist(), strict=True))


def _coil_converters(rig: Rig) -> tuple[list[str], list[int], np.ndarray, np.ndarray]:
    """Each wired coil's name, its channel's row, and its converter's gain (A/V) and offset (A), in rig order."""
    wired = [c for c in rig.coils if c.channel is not None]
    convs = [rig.converter_by_channel[c.channel] for c in wired if c.channel is not None]
    return (
        [c.name for c in wired],
        [rig.channel_index[c.channel] for c in wired if c.channel is not None],
        np.array([conv.gain_a_per_v for conv in convs], dtype=np.float64),
        np.array([conv.offset_a for conv in convs], dtype=np.float64),
    )


_wired_coils = RigMemo(_coil_converters)
