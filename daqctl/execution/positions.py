"""Where the object is: one protocol, the simulator's camera and positions posted by a camera process.

A closed-loop trajectory asks its :class:`PositionSource` for a reading taken *after* the
steps it just played. On the simulator the reading is its camera model (the true plate plus
seeded noise, quantised to the pixel, ``[physics.camera]``); on a real rig a camera process
posts readings to ``POST /api/v1/positions`` and the executor waits a bounded time for a
fresh one, else the job fails clearly.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from daqctl.errors import DaqctlError


class PositionTimeout(DaqctlError):
    """No fresh position came in time: a closed loop cannot go on blind."""


@dataclass(frozen=True)
class PositionReading:
    """One measured position of the object's centre, µm in the array's frame."""

    position_um: tuple[float, float]
    #: ``time.monotonic()`` when it was taken (or received).
    t_s: float
    by: str


class PositionSource(Protocol):
    """Gives the object's position, measured after a given moment."""

    def read(self, *, after_s: float, timeout_s: float) -> PositionReading:
        """A reading taken after ``after_s`` (``time.monotonic()``), waiting at most ``timeout_s``.

        Raises:
            PositionTimeout: none came in time.
        """
        ...

    def latest(self) -> PositionReading | None:
        """The last reading, however old (``None``: none yet)."""
        ...


@runtime_checkable
class CameraPlant(Protocol):
    """A simulated plant with a camera (the simulator's :class:`ArrayPlant`, or its gRPC proxy)."""

    def camera_position_um(self) -> tuple[float, float]:
        """The camera's reading of the plate, µm, relative to where the plate started."""
        ...


class SimCamera:
    """The simulator's camera, in the array's frame.

    Args:
        plant: The plant (its readings are relative to the plate's start).
        origin_um: Where the plate started, in the array's frame.
    """

    def __init__(self, plant: CameraPlant, origin_um: tuple[float, float]) -> None:
        self.plant = plant
        self.origin_um = origin_um
        self._last: PositionReading | None = None

    def read(self, *, after_s: float, timeout_s: float) -> PositionReading:
        """A fresh camera reading (the simulated camera answers at once)."""
        x, y = self.plant.camera_position_um()
        r = PositionReading((self.origin_um[0] + x, self.origin_um[1] + y), time.monotonic(), "simulated camera")
        self._last = r
        return r

    def latest(self) -> PositionReading | None:
        """A reading now (the simulated plate is always in view)."""
        return self.read(after_s=0.0, timeout_s=0.0)


class PositionBoard:
    """Positions posted by a camera process (``POST /api/v1/positions``), waited for by the executor.

    Thread-safe: posts come from the event loop, reads from the DAQ thread.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._last: PositionReading | None = None
        self.posted = 0

    def post(self, position_um: tuple[float, float], *, by: str) -> PositionReading:
        """Record a reading taken now."""
        r = PositionReading((float(position_um[0]), float(position_um[1])), time.monotonic(), by)
        with self._cond:
            self._last = r
            self.posted += 1
            self._cond.notify_all()
        return r

    def latest(self) -> PositionReading | None:
        """The last posted reading, if any."""
        with self._cond:
            return self._last

    def read(self, *, after_s: float, timeout_s: float) -> PositionReading:
        """Wait (bounded) for a reading posted after ``after_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._last is None or self._last.t_s <= after_s:
                left = deadline - time.monotonic()
                if left <= 0:
                    last = (
                        "none yet" if self._last is None else f"the last {time.monotonic() - self._last.t_s:.1f} s ago"
                    )
                    raise PositionTimeout(
                        f"no position of the object was posted within {timeout_s:g} s after the steps "
                        f"(POST /api/v1/positions; {last}): the closed loop stops here, outputs at 0 V",
                        code="trajectory.no_position",
                    )
                self._cond.wait(left)
            return self._last
