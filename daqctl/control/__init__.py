"""Control: the one owner of a driver, and the player that streams a checked sequence to it.

:class:`RigController` compiles with the tracked corners, checks against the live heat right
before playing, plays, and commits; cancel and e-stop may come from any thread. How:
docs/internals/control.md.

The names load on first use (:func:`daqctl.names_on_first_use`): importing the package costs
nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.control.controller import EStopOutcome, PlateReporter, RigController
    from daqctl.control.player import Outputs, play
else:
    from daqctl import names_on_first_use

    __getattr__ = names_on_first_use(
        __name__,
        {
            "EStopOutcome": "controller",
            "PlateReporter": "controller",
            "RigController": "controller",
            "Outputs": "player",
            "play": "player",
        },
    )

__all__ = [
    "EStopOutcome",
    "Outputs",
    "PlateReporter",
    "RigController",
    "play",
]
