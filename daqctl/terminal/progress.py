"""The one progress display of the command line: a rich progress bar on stderr per long wait.

A sequence on the card shows the time played and left from the samples the card reports
generated; a step-table scan its points, a calibration fit its evaluations, a trajectory its
step k of n. Nothing is drawn before the first bar: a sequence the interlocks refuse leaves
stderr to its error lines.
"""

from __future__ import annotations

import bisect
import logging
import sys
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING, Protocol, Self

from rich.progress import BarColumn, Progress, TaskID, TaskProgressColumn, TextColumn

from daqctl.sequences import StepItem
from daqctl.terminal.console import is_terminal, stderr_console

if TYPE_CHECKING:
    from daqctl.sequences import CompiledSequence

log = logging.getLogger(__name__)

#: How often a playing sequence's samples generated are read (one call to the card each time).
POLL_S = 0.1
#: Longest the end of a play waits for the last reading (never on the caller's thread).
JOIN_S = 1.0


class _Driver(Protocol):
    def samples_generated(self) -> int: ...


class Playing(Protocol):
    """What a watch reads of a controller: the sequence it plays and its driver's count."""

    @property
    def running(self) -> CompiledSequence | None: ...

    @property
    def driver(self) -> _Driver: ...


def cli_display(*, json: bool, forced: bool, waits: bool = True) -> ProgressDisplay:
    """A command's display: on a terminal, or anywhere with ``--progress``; never beside ``--json`` output.

    Args:
        json: The command prints JSON (``--json``).
        forced: ``--progress``: draw even when stderr is not a terminal.
        waits: The command makes a person wait (a sequence in virtual time on the simulator does not).
    """
    on_terminal = is_terminal()
    enabled = waits and not json and (forced or on_terminal)
    return ProgressDisplay(enabled=enabled, force_terminal=forced and not on_terminal)


def duration(seconds: float) -> str:
    """``12.3 s`` below a minute, else ``m:ss`` (``h:mm:ss`` from an hour): how a person reads a wait."""
    if seconds < 59.95:
        return f"{seconds:.1f} s"
    whole = round(seconds)
    h, rest = divmod(whole, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Bar:
    """One bar of a :class:`ProgressDisplay` (does nothing when the display is off)."""

    def __init__(self, progress: Progress | None, task: TaskID | None) -> None:
        self._progress = progress
        self._task = task

    def update(self, completed: float, total: float | None, detail: str) -> None:
        """Show ``completed`` of ``total`` (``None``: not known yet) and the words after the bar."""
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, completed=completed, total=total, detail=detail)


class ProgressDisplay:
    """rich's progress bars on stderr, or nothing at all when ``enabled`` is false.

    Args:
        enabled: Draw anything (see :func:`progress_wanted`).
        force_terminal: Draw even when stderr is not a terminal (``--progress`` into a file or pipe).
    """

    def __init__(self, *, enabled: bool, force_terminal: bool = False) -> None:
        self.enabled = enabled
        self._force_terminal = force_terminal
        self._progress: Progress | None = None
        self._closed = False
        self._lock = threading.Lock()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Draw the bars a last time and give the terminal back (the bars stay on screen)."""
        with self._lock:
            self._closed = True
            if self._progress is not None:
                self._progress.stop()
                self._progress = None

    def bar(self, description: str, total: float | None = None) -> Bar:
        """A new bar below the others; the display starts with its first bar."""
        with self._lock:
            if not self.enabled or self._closed:
                return Bar(None, None)
            if self._progress is None:
                console = stderr_console(force_terminal=True if self._force_terminal else None)
                self._progress = Progress(
                    TextColumn("{task.description}"),
                    BarColumn(),
                    TaskProgressColumn(),
                    TextColumn("{task.fields[detail]}"),
                    console=console,
                    # What is printed while the bar shows goes above it on the screen, but a
                    # stdout to a file or pipe keeps what it is given (it is not the screen's).
                    redirect_stdout=is_terminal(sys.stdout),
                )
                self._progress.start()
            return Bar(self._progress, self._progress.add_task(description, total=total, detail=""))

    def counter(self, description: str, unit: str) -> Callable[[int, int], None]:
        """A ``(done, total)`` hook, as a step-table scan or a calibration fit calls it: ``5/8 points``."""
        bar: Bar | None = None

        def hook(done: int, total: int) -> None:
            nonlocal bar
            if bar is None:
                bar = self.bar(description, total)
            bar.update(done, total, f"{done}/{total} {unit}")

        return hook


class _Watch(ABC):
    """A thread that reads a playing controller every :data:`POLL_S` until the with block ends
    (no thread, and no call to the card, when the display is off). The caller's thread never
    calls the card for it: it may be on its way to zero the outputs."""

    def __init__(self, display: ProgressDisplay, controller: Playing) -> None:
        self.display = display
        self.controller = controller
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="daqctl-progress", daemon=True)

    def __enter__(self) -> Self:
        if self.display.enabled:
            self._thread.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.display.enabled:
            # Bounded: on a link that hangs the count never comes, and the caller has the outputs
            # to zero; the reading thread is left to its RPC's deadline.
            self._stop.set()
            self._thread.join(timeout=JOIN_S)

    def _loop(self) -> None:
        while not self._stop.wait(POLL_S):
            self._poll_quietly()
        self._poll_quietly()  # what the card reports once it is done: the bar ends where the generation did

    def _poll_quietly(self) -> None:
        try:
            self.poll()
        except Exception:  # progress is informative: a failed reading must never end a play
            log.debug("progress reading failed", exc_info=True)

    @abstractmethod
    def poll(self) -> None:
        """Read the controller once and redraw."""


class SequenceWatch(_Watch):
    """Time played and left of the sequence a controller plays, from the samples the card generated.

    Use it inside the controller's ``with`` block: once the driver is closed its count is gone.
    """

    def __init__(self, display: ProgressDisplay, controller: Playing, description: str | None = None) -> None:
        super().__init__(display, controller)
        self._description = description
        self._bar: Bar | None = None
        self._compiled: CompiledSequence | None = None
        self._played = 0
        self._lock = threading.Lock()

    def poll(self) -> None:
        """Read the running sequence and the samples generated; redraw."""
        with self._lock:
            running = self.controller.running
            if running is not None and running is not self._compiled:
                self._compiled, self._played = running, 0
                if self._bar is None:  # named as the sequence names itself, else "sequence"
                    name = self._description or running.sequence.name or "sequence"
                    self._bar = self.display.bar(name if len(name) <= 32 else name[:31] + "…")
            compiled = self._compiled
            if compiled is None or self._bar is None:
                return  # nothing has played (refused, or not started yet)
            total = compiled.samples_per_channel
            self._played = min(total, max(self._played, self.controller.driver.samples_generated()))
            rate = compiled.sample_rate_hz
            played_s, total_s = self._played / rate, total / rate
            left = duration(total_s - played_s)
            detail = f"played {duration(played_s)} of {duration(total_s)}, {left} left"
            self._bar.update(self._played, total, detail)


class TrajectoryWatch(_Watch):
    """Step k of n of a trajectory: the steps of earlier chunks, plus those of the playing chunk
    whose return phase the card has generated whole."""

    def __init__(self, display: ProgressDisplay, controller: Playing, steps_total: int) -> None:
        super().__init__(display, controller)
        self._bar = display.bar("trajectory", steps_total)
        self._total = steps_total
        self._before = 0  # steps of the chunks that ended
        self._reported = 0  # steps the executor reported played
        self._compiled: CompiledSequence | None = None
        self._ends: list[int] = []
        self._shown = 0
        self._lock = threading.Lock()
        self._draw(0)

    def on_step(self, step: int, steps_total: int) -> None:
        """The executor's word after each played step (the plan can grow or shrink at a re-plan)."""
        with self._lock:
            self._reported = step
            self._total = steps_total
            self._draw(step)

    def poll(self) -> None:
        """Count the steps of the playing chunk that ended in the samples generated; redraw."""
        with self._lock:
            running = self.controller.running
            if running is not None and running is not self._compiled:
                self._compiled, self._before, self._ends = running, self._reported, step_ends(running)
            if running is None or running is not self._compiled:
                self._draw(self._reported)
                return
            generated = self.controller.driver.samples_generated()
            self._draw(self._before + bisect.bisect_right(self._ends, generated))

    def _draw(self, step: int) -> None:
        self._shown = min(max(self._shown, step), self._total)
        self._bar.update(self._shown, self._total, f"step {self._shown} of {self._total}")


def step_ends(compiled: CompiledSequence) -> list[int]:
    """The sample after which each displacement step of ``compiled`` is whole (its return phase played)."""
    ends: list[int] = []
    items = compiled.sequence.items
    for b in compiled.blocks():
        if b.item_index >= 0 and isinstance(items[b.item_index], StepItem):
            ends.extend(b.start + b.period * (r + 1) for r in range(b.repeat))
    return ends
