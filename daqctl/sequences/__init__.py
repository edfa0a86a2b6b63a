"""Sequences: the JSON document of steps, pulses, ramps, waits and homing, and its compile to samples.

The compile tracks the MPMs' corners, turns every item into segments of constant or linear
current, and renders them as the card's 16-bit levels in bounded chunks; every buffer ends at
0 V. How: docs/internals/sequences.md.

The names load on first use (:func:`daqctl.names_on_first_use`): importing the package costs
nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.sequences.compiler import CompiledSequence, compile_sequence
    from daqctl.sequences.document import (
        AnyItem,
        HomeItem,
        PulseItem,
        RampItem,
        Sequence,
        StepItem,
        WaitItem,
        WindowItem,
        WindowMove,
        parse_sequence,
        parse_sequence_json,
        readable_items,
    )
    from daqctl.sequences.waveform import Waveform
else:
    from daqctl import names_on_first_use

    __getattr__ = names_on_first_use(
        __name__,
        {
            "AnyItem": "document",
            "HomeItem": "document",
            "PulseItem": "document",
            "RampItem": "document",
            "Sequence": "document",
            "StepItem": "document",
            "WaitItem": "document",
            "WindowItem": "document",
            "WindowMove": "document",
            "parse_sequence": "document",
            "parse_sequence_json": "document",
            "readable_items": "document",
            "CompiledSequence": "compiler",
            "compile_sequence": "compiler",
            "Waveform": "waveform",
        },
    )

__all__ = [
    "AnyItem",
    "CompiledSequence",
    "HomeItem",
    "PulseItem",
    "RampItem",
    "Sequence",
    "StepItem",
    "WaitItem",
    "Waveform",
    "WindowItem",
    "WindowMove",
    "compile_sequence",
    "parse_sequence",
    "parse_sequence_json",
    "readable_items",
]
