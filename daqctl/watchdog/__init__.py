"""The dead-man watchdog: a process of its own that zeros the card when the process driving it dies.

Why: the PCI-6733 has no output watchdog, and after its driver dies the card holds the sample it stopped on; nothing
inside the dying process can help. :mod:`.guard` is the driving process's end, :mod:`.process` the watchdog,
:mod:`.zeroing` the 0 V, :mod:`.protocol` the lines between them. How: docs/internals/watchdog.md; what it cannot
cover: deploy/WATCHDOG.md."""

from daqctl.watchdog.guard import Watchdog, WatchdogDown

__all__ = ["Watchdog", "WatchdogDown"]
