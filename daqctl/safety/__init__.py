"""Safety: every limit checked on the whole compiled sequence before a sample is written.

Current, pulse width, I²t and duty per coil, on the levels the card will play turned back into
coil current; the e-stop latch's in-memory flag; the coils' heat kept outside the process. A
:class:`CheckedSequence` is the only thing the player accepts. How: docs/internals/safety.md.

The names load on first use (:func:`daqctl.names_on_first_use`): importing the package costs
nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.safety.heat import CardHeatStore, HeatStore
    from daqctl.safety.interlocks import CheckedSequence, HeatState, Interlocks
else:
    from daqctl import names_on_first_use

    __getattr__ = names_on_first_use(
        __name__,
        {
            "CheckedSequence": "interlocks",
            "HeatState": "interlocks",
            "Interlocks": "interlocks",
            "CardHeatStore": "heat",
            "HeatStore": "heat",
        },
    )

__all__ = [
    "CardHeatStore",
    "CheckedSequence",
    "HeatState",
    "HeatStore",
    "Interlocks",
]
