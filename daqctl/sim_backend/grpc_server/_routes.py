"""The RTSI cable between the simulated server's cards: what a task's clock and start trigger come from.

As NI-DAQmx routes signals between the cards of one PC: a task names the terminal its sample
clock or start trigger comes from (``/Dev1/ao/SampleClock``, ``/Dev1/ao/StartTrigger``, or an RTSI
line another card's task exports to, ``/Dev2/RTSI0``); the route is checked when the task starts
(commits), and a slave task started before the master waits, armed, for the master's start edge,
then plays on the master's clock from the same sample. An edge that came before the slave was
armed is missed: the slave waits on, and ``WaitUntilTaskDone`` times out, as on the rig. A line
nothing drives is not an error for DAQmx either: the task waits. A terminal the card does not
have, or a card off the cable, is refused with DAQmx's routing errors.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

from daqctl.sim_backend.grpc_server.errors import NiError
from daqctl.sim_backend.grpc_server.generation import Generation

#: DAQmx: a source terminal that is not on the device.
INVALID_ROUTING_SOURCE = -89120
#: DAQmx: an export terminal that is not on the device.
INVALID_ROUTING_DESTINATION = -89121
#: DAQmx: no RTSI cable registered between the devices of the route.
NO_TRIGGER_LINE = -89125
#: DAQmx: the trigger line is already driven by another task.
TRIGGER_LINE_IN_USE = -89126

#: ``nidaqmx.constants.Signal`` values of the two signals a card exports.
SIGNAL_SAMPLE_CLOCK = 12487
SIGNAL_START_TRIGGER = 12491
#: ``nidaqmx.constants.Edge.RISING``.
EDGE_RISING = 10280

Kind = Literal["SampleClock", "StartTrigger"]
_SIGNAL_KINDS: dict[int, Kind] = {SIGNAL_SAMPLE_CLOCK: "SampleClock", SIGNAL_START_TRIGGER: "StartTrigger"}

_TERMINAL = re.compile(r"^/(?P<dev>[^/\s]+)/(?:ao/(?P<signal>SampleClock|StartTrigger)|(?P<line>RTSI[0-6]))$")

_SOURCE_TEXT = (
    "Source terminal to be routed could not be found on the device.\n"
    "Make sure the terminal name is valid for the specified device. Refer to Measurement & Automation "
    "Explorer for valid terminal names."
)
_DESTINATION_TEXT = (
    "Destination terminal to be routed could not be found on the device.\n"
    "Make sure the terminal name is valid for the specified device. Refer to Measurement & Automation "
    "Explorer for valid terminal names."
)
_NO_LINE_TEXT = (
    "No registered trigger lines could be found between the devices in the route.\n"
    "If you are not using a PXI chassis, make sure you have registered a RTSI cable between the devices "
    "you are attempting to route between in MAX."
)


def signal_kind(signal_id: int) -> Kind:
    """The signal an ``ExportSignal`` names (only the AO sample clock and start trigger are simulated)."""
    kind = _SIGNAL_KINDS.get(signal_id)
    if kind is None:
        raise NiError(-200077, f"export of signal {signal_id} is not simulated (AO sample clock and start trigger)")
    return kind


@dataclass(frozen=True)
class Signal:
    """A card's own signal: ``device``'s AO sample clock or start trigger."""

    device: str
    kind: Kind


@dataclass(frozen=True)
class Source:
    """Where a task's clock or trigger comes from: a card's signal, or a trigger line (driven by whoever exports)."""

    terminal: str
    signal: Signal | None = None
    line: tuple[str, str] | None = None


@dataclass
class _Armed:
    """A started task waiting for its start edge."""

    task_name: str
    generation: Generation
    trigger: Source
    clock: Source | None


@dataclass
class _Export:
    """A line a running task drives with one of its signals."""

    task_name: str
    signal: Signal
    holds: Generation


class Routes:
    """The trigger lines between the server's cards, what drives them, and who waits for an edge.

    Args:
        devices: The server's device names.
        cabled: The devices the RTSI cable registered in NI MAX joins (default: every device).
    """

    def __init__(self, devices: Iterable[str], cabled: Iterable[str] | None = None) -> None:
        self.devices = tuple(devices)
        self.cabled = frozenset(self.devices if cabled is None else cabled)
        self._lock = threading.Lock()
        self._exports: dict[tuple[str, str], _Export] = {}
        self._armed: list[_Armed] = []

    def _line_key(self, device: str, line: str) -> tuple[str, str]:
        """The cable's line (every cabled card sees one ``RTSI0``); a card off the cable has its own."""
        return ("cable", line) if device in self.cabled else (device, line)

    def source(self, device: str, terminal: str) -> Source:
        """The source ``terminal`` names for a task on ``device``; DAQmx's routing error when it cannot be routed."""
        m = _TERMINAL.match(terminal.strip())
        if m is None or m["dev"] not in self.devices:
            raise NiError(INVALID_ROUTING_SOURCE, f"{_SOURCE_TEXT}\nProperty: source terminal\nSource: {terminal}")
        dev = m["dev"]
        if dev != device and not (dev in self.cabled and device in self.cabled):
            raise NiError(NO_TRIGGER_LINE, f"{_NO_LINE_TEXT}\nSource Device: {dev}\nDestination Device: {device}")
        if m["line"] is not None:
            return Source(terminal, line=self._line_key(dev, m["line"]))
        kind: Kind = "SampleClock" if m["signal"] == "SampleClock" else "StartTrigger"
        return Source(terminal, signal=Signal(dev, kind))

    def check_export(self, device: str, terminal: str) -> tuple[str, str]:
        """The line an export to ``terminal`` drives; -89121 unless it is one of ``device``'s RTSI lines."""
        m = _TERMINAL.match(terminal.strip())
        if m is None or m["line"] is None or m["dev"] != device:
            raise NiError(
                INVALID_ROUTING_DESTINATION, f"{_DESTINATION_TEXT}\nProperty: output terminal\nDestination: {terminal}"
            )
        return self._line_key(device, m["line"])

    def _driver(self, source: Source) -> Signal | None:
        """The signal on ``source`` now (a line: what a running task exports to it; ``None``: nothing drives it)."""
        if source.signal is not None:
            return source.signal
        assert source.line is not None
        export = self._exports.get(source.line)
        if export is None or not export.holds.running:
            return None
        return export.signal

    def drive(self, task_name: str, device: str, exports: Mapping[str, str], generation: Generation) -> None:
        """A task on ``device`` starts: the lines it exports to carry its signals while it runs.

        Raises:
            NiError: -89121 (not a line of its card), -89126 (a line another running task drives).
        """
        lines = {kind: self.check_export(device, terminal) for kind, terminal in exports.items()}
        with self._lock:
            for kind, key in lines.items():
                other = self._exports.get(key)
                if other is not None and other.task_name != task_name and other.holds.running:
                    raise NiError(
                        TRIGGER_LINE_IN_USE,
                        f"Trigger line requested could not be reserved because it is already in use.\n"
                        f"Line: {exports[kind]}\nTask Name: {other.task_name}",
                    )
            for kind, key in lines.items():
                signal: Kind = "SampleClock" if kind == "SampleClock" else "StartTrigger"
                self._exports[key] = _Export(task_name, Signal(device, signal), generation)

    def arm(self, task_name: str, generation: Generation, trigger: Source, clock: Source | None) -> None:
        """A task started with a start trigger: it waits for the edge (an edge that came before is missed)."""
        with self._lock:
            self._armed = [a for a in self._armed if a.generation.armed]
            self._armed.append(_Armed(task_name, generation, trigger, clock))

    def clock_signal(self, clock: Source | None, own: Signal) -> Signal | None:
        """Which card's sample clock a task plays on (its own with no source; ``None``: nothing drives it)."""
        with self._lock:
            return own if clock is None else self._driver(clock)

    def start_edge(self, master: Signal, t0_s: float, wall0: float, rate_hz: float) -> list[str]:
        """``master``'s start: every task armed on its start trigger (direct or through a line) begins now.

        Each begins at the master's first sample (``t0_s``, ``wall0``) on the sample clock its own
        source names, the master's when that is the master's (a task whose clock nothing drives
        is triggered and never plays). Returns the tasks that began.
        """
        began: list[str] = []
        with self._lock:
            waiting = [a for a in self._armed if a.generation.armed]
            # The master's start trigger, or (a task with no trigger) the first edge of its sample clock.
            fired = [a for a in waiting if getattr(self._driver(a.trigger), "device", None) == master.device]
            self._armed = [a for a in waiting if a not in fired]
            clocks = {id(a): (self._driver(a.clock) if a.clock is not None else None) for a in fired}
        for a in fired:
            clock = clocks[id(a)]
            if a.clock is not None and clock != Signal(master.device, "SampleClock"):
                continue  # triggered, but its clock is not this master's: no edge reaches it here
            if a.generation.start(t0_s, wall0, rate_hz if a.clock is not None else None):
                began.append(a.task_name)
        return began
