"""Safety: every limit checked on the whole compiled sequence before a sample is written.

Current, pulse width, I²t and duty per coil, on the levels the card will play turned back into
coil current; the e-stop latch's in-memory flag; the coils' heat kept outside the process. A
:class:`CheckedSequence` is the only thing the player accepts. How: docs/internals/safety.md.

The names load on first use (PEP 562): importing the package costs nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.safety.heat import CardHeatStore, HeatStore
    from daqctl.safety.interlocks import CheckedSequence, HeatState, Interlocks
else:
    import importlib
    from typing import Any

    _WHERE = {
        "CheckedSequence": "interlocks",
        "HeatState": "interlocks",
        "Interlocks": "interlocks",
        "CardHeatStore": "heat",
        "HeatStore": "heat",
    }

    def __getattr__(name: str) -> Any:
        module = _WHERE.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{__name__}.{module}"), name)


__all__ = [
    "CardHeatStore",
    "CheckedSequence",
    "HeatState",
    "HeatStore",
    "Interlocks",
]
