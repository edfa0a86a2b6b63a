"""The result of a check: a compiled sequence that passed every interlock, and where each coil started.

The only thing :func:`daqctl.control.player.play` accepts; the starts are what an abort's
recount of the pulses begins from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from daqctl.sequences import CompiledSequence


@dataclass(frozen=True)
class ScanStart:
    """A coil's state at the start of a checked sequence: what an abort's recount starts from."""

    i2t: float
    hist_s: np.ndarray
    hist_e: np.ndarray
    #: Commanded end of the last of them, samples (≤ its end in ``hist_e``, where its lag tail ends).
    hist_end: int = 0


@dataclass(frozen=True)
class CheckedSequence:
    """A compiled sequence that passed every interlock for a given starting state."""

    compiled: CompiledSequence
    #: Accumulator per coil at the end of the sequence, A²·s.
    i2t_end: dict[str, float]
    #: Highest accumulator per coil during the sequence, A²·s.
    i2t_peak: dict[str, float]
    #: Fraction of each coil's I²t budget left at its closest (1 − peak / budget).
    i2t_headroom: dict[str, float]
    #: Highest duty over any window, per coil.
    duty_peak: dict[str, float]
    #: Pulses of each coil (s from the sequence's start; a negative start: a pulse of an earlier
    #: sequence this one continues) within the last duty window, to carry forward.
    on_intervals_s: dict[str, list[tuple[float, float]]]
    checked_at_s: float
    #: Commanded end of each coil's last pulse, s from the sequence's start (its tail ends later).
    last_end_s: dict[str, float] = field(default_factory=dict)
    #: ``False`` for a validation-only check (made even while the e-stop is latched):
    #: :func:`~daqctl.control.player.play` refuses it, so only a check with the e-stop clear plays.
    playable: bool = True
    _start: dict[str, ScanStart] = field(default_factory=dict, repr=False)
