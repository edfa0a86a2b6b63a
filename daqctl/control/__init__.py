"""Control: the one owner of a driver, and the player that streams a checked sequence to it.

:class:`RigController` compiles with the tracked corners, checks against the live heat right
before playing, plays, and commits; cancel and e-stop may come from any thread. How:
docs/internals/control.md.

The names load on first use (PEP 562): importing the package costs nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.control.controller import EStopOutcome, PlateReporter, RigController
    from daqctl.control.player import Outputs, play
else:
    import importlib
    from typing import Any

    _WHERE = {
        "EStopOutcome": "controller",
        "PlateReporter": "controller",
        "RigController": "controller",
        "Outputs": "player",
        "play": "player",
    }

    def __getattr__(name: str) -> Any:
        module = _WHERE.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{__name__}.{module}"), name)


__all__ = [
    "EStopOutcome",
    "Outputs",
    "PlateReporter",
    "RigController",
    "play",
]
