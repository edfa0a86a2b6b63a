"""A person at a terminal: the progress display and the console the CLI and the service's text logs share.

The log queue (:mod:`daqctl.terminal.logqueue`) is imported by every command and by the watchdog,
which must not pay for rich and the sequence model to start.

The names load on first use (:func:`daqctl.names_on_first_use`): importing the package costs
nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.terminal.console import is_terminal, no_color, stderr_console
    from daqctl.terminal.progress import (
        ProgressDisplay,
        SequenceWatch,
        TrajectoryWatch,
        cli_display,
        duration,
        step_ends,
    )
else:
    from daqctl import names_on_first_use

    __getattr__ = names_on_first_use(
        __name__,
        {
            "is_terminal": "console",
            "no_color": "console",
            "stderr_console": "console",
            "ProgressDisplay": "progress",
            "SequenceWatch": "progress",
            "TrajectoryWatch": "progress",
            "cli_display": "progress",
            "duration": "progress",
            "step_ends": "progress",
        },
    )

__all__ = [
    "ProgressDisplay",
    "SequenceWatch",
    "TrajectoryWatch",
    "cli_display",
    "duration",
    "is_terminal",
    "no_color",
    "stderr_console",
    "step_ends",
]
