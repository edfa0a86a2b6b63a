"""The timed AO task: one finite, hardware-timed generation over the rig's channels.

Regeneration off, its buffer sized for a streamed generation, its writes split to what one
message of the link carries, its wait polled in short slices, and the card's own count of
samples generated as the only proof that a generation finished (docs/ni-driver.md). In a rig
of several cards the task plays its card's part: a slave's sample clock and start trigger come
from the master, a master exports both where the rig names RTSI lines (docs/ni-driver.md,
"Several cards").
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any

import numpy as np

from daqctl.drivers.base import Timing, Volts
from daqctl.drivers.cards import CardRole
from daqctl.drivers.nidaqmx._errors import WAIT_NOT_DONE
from daqctl.drivers.nidaqmx._links import DaqmxLink
from daqctl.errors import DaqError, DaqTimeout

#: Output buffer of a streamed generation: at least this many seconds of samples ...
STREAM_BUFFER_S = 2.0
#: ... and at least this many samples per channel.
STREAM_BUFFER_MIN_SAMPLES = 262_144
#: ... and at least this many of the rig's chunks (a player writes some before start).
STREAM_BUFFER_CHUNKS = 4
#: Extra time allowed for a write, s: a streamed write waits for room in the buffer for at most
#: its own length plus this (the buffer holds seconds of samples; data later than this is late).
WRITE_MARGIN_S = 3.0
#: One ``WaitUntilTaskDone`` call waits at most this long; the wait polls in slices so every
#: RPC is short (a hung server is found within a slice plus its deadline margin).
WAIT_SLICE_S = 1.0


def buffer_samples(timing: Timing, chunk_samples: int) -> int:
    """The output buffer of ``timing``: the whole generation, or when streamed a few chunks and seconds of it."""
    total = timing.samples_per_channel
    if not timing.streamed:
        return total
    wanted = max(
        STREAM_BUFFER_MIN_SAMPLES, int(STREAM_BUFFER_S * timing.sample_rate_hz), STREAM_BUFFER_CHUNKS * chunk_samples
    )
    return min(total, wanted)


class TimedTask:
    """The driver's timed AO task in its session, and the state of the generation configured on it.

    Args:
        link: How NI-DAQmx is reached (error translation, message size).
        new_task: Makes a new AO task over the given channels in the owner's main session.
        role: The card's part in the rig: where a slave's sample clock and start trigger come
            from, where a master exports its own (default: a card on its own clock, started by software).
    """

    def __init__(
        self, link: DaqmxLink, new_task: Callable[[tuple[str, ...]], Any], role: CardRole | None = None
    ) -> None:
        self._link = link
        self._new_task = new_task
        self.role = role
        self.task: Any = None
        #: Channels of the task in buffer order, padding channel included.
        self.channels: tuple[str, ...] = ()
        self._writer: Any = None
        self._buffer_samples = 0
        self.started = False
        #: A start was sent for the configured generation (its count is the card's to tell).
        self.began = False
        self._prestart = 0
        #: This driver asked for the abort of the running generation.
        self.abort_requested = False
        #: Number of ``WriteAnalogF64`` calls (tests check the 4 MiB split).
        self.write_calls = 0

    def _daqmx(self, what: str) -> AbstractContextManager[None]:
        return self._link.calls(what, self._aborting)

    def _aborting(self) -> bool:
        return self.abort_requested

    def create(self, channels: tuple[str, ...]) -> None:
        """A new task over ``channels`` (there is none yet)."""
        self.task = self._new_task(channels)
        self.channels = channels

    def close(self) -> Any:
        """Forget the task; returns it, for the caller to clear (``None`` when there was none)."""
        task, self.task, self._writer, self.channels = self.task, None, None, ()
        return task

    def clear(self) -> None:
        """Clear the task now, ignoring what that raises (it is being replaced)."""
        task = self.close()
        if task is not None:
            with contextlib.suppress(Exception):
                task.close()

    def configure(self, timing: Timing, channels: tuple[str, ...], buffer: int) -> float:
        """Configure a finite generation over ``channels``; returns the rate the card will play at."""
        nidaqmx = self._link.nidaqmx
        with self._daqmx("configuring the AO task"):
            if self.task is None or channels != self.channels:
                self.clear()
                self.task = self._new_task(channels)
                self.channels = channels
            task = self.task
            role = self.role
            task.timing.cfg_samp_clk_timing(
                timing.sample_rate_hz,
                # A slave's samples are clocked by the master's sample clock ("": the card's own).
                source=(role.sample_clock_source or "") if role is not None else "",
                active_edge=nidaqmx.constants.Edge.RISING,
                sample_mode=nidaqmx.constants.AcquisitionType.FINITE,
                samps_per_chan=timing.samples_per_channel,
            )
            if role is not None:
                self._route(task, role, nidaqmx.constants)
            task.out_stream.regen_mode = nidaqmx.constants.RegenerationMode.DONT_ALLOW_REGENERATION
            task.out_stream.output_buf_size = buffer
            self._writer = nidaqmx.stream_writers.AnalogMultiChannelWriter(task.out_stream, auto_start=False)
            self._writer.verify_array_shape = False  # the base class checked the shape
        with self._daqmx("reading back the sample clock rate"):
            # DAQmx coerces a rate its timebase cannot divide down to (300 kHz plays at 20 MHz / 67):
            # the base class refuses to play at any rate but the one the sequence was checked for.
            actual_hz = float(task.timing.samp_clk_rate)
        self._buffer_samples = buffer
        self.started = False
        self.began = False
        self._prestart = 0
        self.abort_requested = False
        return actual_hz

    @staticmethod
    def _route(task: Any, role: CardRole, constants: Any) -> None:
        """A slave waits for the master's start edge; a master exports its clock and start to the named lines.

        A slave's task, once started, is armed: it plays nothing until the rising edge of its start
        trigger, on the master's first sample clock edge, so every card starts on the same sample.
        """
        if role.start_trigger_source is not None:
            task.triggers.start_trigger.cfg_dig_edge_start_trig(
                role.start_trigger_source, trigger_edge=constants.Edge.RISING
            )
        if role.export_sample_clock_to is not None:
            task.export_signals.export_signal(constants.Signal.SAMPLE_CLOCK, role.export_sample_clock_to)
        if role.export_start_trigger_to is not None:
            task.export_signals.export_signal(constants.Signal.START_TRIGGER, role.export_start_trigger_to)

    def write(self, block: Volts, rate_hz: float, step: int) -> None:
        """Write ``block`` in pieces of at most ``step`` samples per channel (padding channels at 0 V)."""
        assert self._writer is not None
        n = block.shape[1]
        if not self.started and self._prestart + n > self._buffer_samples:
            raise DaqError(
                f"a streamed generation takes at most {self._buffer_samples} samples per channel before start "
                f"({self._prestart + n} written); start it, then keep writing",
                code="daq.write",
            )
        if len(self.channels) != block.shape[0]:
            full = np.zeros((len(self.channels), n))
            full[: block.shape[0]] = block
        else:
            full = block
        for a in range(0, n, step):
            piece = np.ascontiguousarray(full[:, a : a + step])
            timeout = WRITE_MARGIN_S + (piece.shape[1] / rate_hz if self.started else 0.0)
            with self._daqmx("writing samples"):
                self._writer.write_many_sample(piece, timeout=timeout)
            self.write_calls += 1
        if not self.started:
            self._prestart += n

    def start(self) -> None:
        """Start the configured generation."""
        self.abort_requested = False
        self.began = True  # before the call: a start that fails may still have reached the card
        with self._daqmx("starting the generation"):
            self.task.start()
        self.started = True

    def wait(self, timeout_s: float) -> None:
        """Wait for the generation's end, in slices of :data:`WAIT_SLICE_S` (each one short RPC)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                with self._daqmx("waiting for the generation"):
                    self.task.wait_until_done(timeout=max(0.0, min(WAIT_SLICE_S, left)))
                return
            except DaqTimeout as e:
                if e.daqmx_code != WAIT_NOT_DONE or time.monotonic() >= deadline:
                    raise

    def abort(self, *, running: bool) -> None:
        """Abort the task, if any, with the link's short deadline (``running``: an abort of ours to report)."""
        task = self.task
        if task is None:
            return
        if running:
            self.abort_requested = True
        with self._daqmx("aborting the generation"), self._link.short_calls():
            task.control(self._link.nidaqmx.constants.TaskMode.TASK_ABORT)
        self.started = False

    def samples_generated(self, where: str) -> int:
        """The card's count of samples generated by the last generation (0 before any start)."""
        # DAQmx answers TotalSampPerChanGenerated on a task that ran, was stopped or aborted,
        # until it is cleared: an abort must not make the driver forget what the card played.
        if not self.began:
            return 0
        if self.task is None:
            raise DaqError(
                f"the AO task on {where} is gone: what the last generation played cannot be read",
                code="daq.state",
            )
        with self._daqmx("reading the samples generated"):
            return int(self.task.out_stream.total_samp_per_chan_generated)
