"""The DAQmx side of the simulated server: tasks, their buffers, the session repository, reservations.

Behaves as NI's server does: sessions and reservations outlive a dead client, and as DAQmx does: a started task
reserves its channels until stopped, aborted or cleared. How: docs/internals/drivers.md."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import grpc
from nidaqmx.error_codes import DAQmxErrors

from daqctl.drivers.base import Volts
from daqctl.sim_backend.grpc_server.errors import NiError, ServerError
from daqctl.sim_backend.grpc_server.generation import Generation

INIT_AUTO, INIT_NEW, INIT_ATTACH = 0, 1, 2
MODE_FINITE = 10178


@dataclass
class SimTask:
    """One DAQmx task (one named session): channels, timing, the buffer written before start."""

    name: str
    #: The device its channels are on (a PCI-6733 task holds one card's channels); ``None`` before any.
    device: str | None = None
    channels: list[str] = field(default_factory=list)
    #: Per-channel ``DAQmx_ChanDescr`` (daqctl keeps its owner record there).
    descriptions: dict[str, str] = field(default_factory=dict)
    timed: bool = False
    rate_hz: float = 0.0
    samps_per_chan: int = 0
    regen_allowed: bool = True
    buf_size: int | None = None
    pending: list[Volts] = field(default_factory=list)
    pending_samples: int = 0
    generation: Generation | None = None
    #: ``TotalSampPerChanGenerated`` of the last generation after a stop dropped it: DAQmx
    #: answers it until the next start or the task is cleared.
    stopped_count: int = 0
    #: An abort gave the channels back (the generation, its count and its state stay).
    released: bool = False
    #: The sample clock's source terminal (``CfgSampClkTiming``'s ``source``); ``""``: the card's own.
    clock_source: str = ""
    #: The digital edge start trigger's source terminal; ``None``: started by software.
    start_trigger: str | None = None
    #: Signals the task exports while it runs: ``SampleClock``/``StartTrigger`` → terminal.
    exports: dict[str, str] = field(default_factory=dict)
    #: The server's count of task starts when this task was last started (``None``: never): who started first.
    start_order: int | None = None

    @property
    def running(self) -> bool:
        """Whether the task's generation is still playing."""
        return self.generation is not None and self.generation.running

    @property
    def holds_channels(self) -> bool:
        """Whether the task reserves its channels: started, and not stopped, aborted or cleared since."""
        return self.generation is not None and not self.released

    @property
    def buffer_samples(self) -> int:
        """Output buffer size, samples per channel (the whole generation unless set)."""
        return self.buf_size if self.buf_size is not None else self.samps_per_chan

    def state(self) -> str:
        """``idle``, ``armed`` (waiting for its start edge), ``running``, ``done``, ``aborted`` or ``failed``."""
        gen = self.generation
        if gen is None:
            return "idle"
        if gen.armed:
            return "armed"
        if gen.running:
            return "running"
        if gen.error is not None:
            return "failed"
        return "aborted" if gen.aborted else "done"

    def abort(self) -> None:
        """Stop the generation, if any, and give the channels back; the card holds its last value."""
        gen = self.generation
        if gen is not None:
            gen.abort()
            self.released = True

    def stop(self) -> None:
        """Stop and leave the running state (the channels are free again); the count stays readable."""
        gen = self.generation
        if gen is not None:
            gen.abort()
            self.stopped_count = gen.played
        self.generation = None

    def samples_generated(self) -> int:
        """What ``TotalSampPerChanGenerated`` answers: the last generation's count, stopped or not."""
        gen = self.generation
        return self.stopped_count if gen is None else gen.played


class SessionRepository:
    """Named sessions and reservations, with NI's semantics (see the module docstring)."""

    def __init__(self) -> None:
        self._lock = threading.Condition()
        self._tasks: dict[str, SimTask] = {}
        self._reservations: dict[str, str] = {}
        self._unnamed = 0
        self._resets = 0

    # ---- sessions ----------------------------------------------------------------------

    def create(self, name: str, behavior: int) -> tuple[SimTask, bool]:
        """The session ``name`` (created or attached, per ``behavior``) and whether it is new."""
        with self._lock:
            existing = self._tasks.get(name) if name else None
            if behavior == INIT_NEW and existing is not None:
                raise ServerError(
                    grpc.StatusCode.ALREADY_EXISTS, f"Cannot initialize '{name}' when a session already exists."
                )
            if behavior == INIT_ATTACH and existing is None:
                raise ServerError(
                    grpc.StatusCode.FAILED_PRECONDITION,
                    f"Cannot attach to '{name}' because a session has not been initialized.",
                )
            if existing is not None:
                return existing, False
            if not name:
                self._unnamed += 1
                name = f"_unnamedTask<{self._unnamed}>"
            task = SimTask(name=name)
            self._tasks[name] = task
            return task, True

    def get(self, name: str) -> SimTask:
        """The session ``name``; -200088 when there is none."""
        with self._lock:
            task = self._tasks.get(name)
        if task is None:
            raise NiError(DAQmxErrors.INVALID_TASK.value)
        return task

    def remove(self, name: str) -> SimTask | None:
        """Forget a session (``ClearTask``)."""
        with self._lock:
            return self._tasks.pop(name, None)

    def tasks(self) -> list[SimTask]:
        """Every session the server holds, in creation order."""
        with self._lock:
            return list(self._tasks.values())

    def check_channels_free(self, task: SimTask, channels: list[str]) -> None:
        """-50103 when another started task holds one of ``channels`` (DAQmx resource reservation)."""
        with self._lock:
            others = [t for t in self._tasks.values() if t is not task and t.holds_channels and t.device == task.device]
        for other in others:
            if set(other.channels) & set(channels):
                what = {"running": "running", "armed": "armed", "done": "finished but not stopped"}.get(
                    other.state(), "failed, not stopped"
                )
                raise NiError(
                    DAQmxErrors.PAL_RESOURCE_RESERVED.value, f"channels are reserved by {what} task {other.name!r}"
                )

    # ---- reservations --------------------------------------------------------------------

    def reserve(self, reservation_id: str, client_id: str, is_active: Callable[[], bool]) -> None:
        """Grant ``reservation_id`` to ``client_id``, waiting while another client holds it.

        As NI's server: the wait does not end when the call does; a call that ended meanwhile
        is answered ``CANCELLED`` once the holder has unreserved, and does not take it.

        Raises:
            ServerError: INVALID_ARGUMENT (empty ids), FAILED_PRECONDITION (already this
                client's), CANCELLED (the call ended before it was granted), ABORTED (a server reset).
        """
        if not reservation_id or not client_id:
            raise ServerError(
                grpc.StatusCode.INVALID_ARGUMENT, "You must specify a non-empty reservation_id and client_id."
            )
        with self._lock:
            if self._reservations.get(reservation_id) == client_id:
                raise ServerError(
                    grpc.StatusCode.FAILED_PRECONDITION,
                    "The provided reservation_id is already reserved by the provided client_id.",
                )
            resets = self._resets
            while reservation_id in self._reservations:
                self._lock.wait(0.05)
                if self._resets != resets:
                    raise ServerError(
                        grpc.StatusCode.ABORTED, "The reservation attempt was aborted by another server operation."
                    )
            if not is_active():
                self._lock.notify_all()  # the next in line, if any
                raise ServerError(grpc.StatusCode.CANCELLED, "Cancelled")
            self._reservations[reservation_id] = client_id

    def is_reserved_by(self, reservation_id: str, client_id: str) -> bool:
        """Whether ``client_id`` holds ``reservation_id``."""
        with self._lock:
            return self._reservations.get(reservation_id) == client_id

    def unreserve(self, reservation_id: str, client_id: str) -> bool:
        """Release ``reservation_id`` if ``client_id`` holds it (a waiting client then gets it)."""
        with self._lock:
            if self._reservations.get(reservation_id) != client_id:
                return False
            del self._reservations[reservation_id]
            self._lock.notify_all()
            return True

    def reservations(self) -> dict[str, str]:
        """Held reservations: id → client id."""
        with self._lock:
            return dict(self._reservations)

    def reset(self) -> list[SimTask]:
        """``ResetServer``: forget every session and reservation; returns the sessions to clean up."""
        with self._lock:
            tasks = list(self._tasks.values())
            self._tasks.clear()
            self._reservations.clear()
            self._resets += 1
            self._lock.notify_all()
        return tasks
