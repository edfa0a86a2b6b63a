"""Writes and runs of the simulated tasks: the buffer before start, the generation, on-demand writes.

As the PCI-6733 and DAQmx do: an even total of samples per write, a buffer that takes no
more than it holds before start, a started task that reserves its channels (-50103 for
anyone else) until it is stopped, aborted or cleared, and regeneration when it is allowed. A
task with a start trigger is armed when started and plays from the master's start edge, on the
clock its source names (:mod:`._routes`).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable

import numpy as np
from nidaqmx.error_codes import DAQmxErrors

from daqctl.drivers.base import Volts
from daqctl.sim_backend.grpc_server._device import SimDevice, SimDevices
from daqctl.sim_backend.grpc_server._routes import Routes, Signal, Source
from daqctl.sim_backend.grpc_server.errors import NiError
from daqctl.sim_backend.grpc_server.generation import Generation
from daqctl.sim_backend.grpc_server.model import SessionRepository, SimTask

TASK_ACTION_START, TASK_ACTION_STOP, TASK_ACTION_ABORT, TASK_ACTION_UNRESERVE = 0, 1, 6, 5
#: Verify, commit, reserve: nothing to do on the simulator.
_TASK_ACTIONS_IGNORED = (2, 3, 4)


def decode_block(task: SimTask, values: Volts, n: int, grouped_by_channel: bool) -> Volts:
    """The samples of a ``WriteAnalogF64`` as a channels × samples block (-200524 when they do not fit the task)."""
    nchan = len(task.channels)
    if nchan == 0 or n < 1 or values.size != nchan * n:
        raise NiError(
            DAQmxErrors.WRITE_NUM_CHANS_MISMATCH.value, f"{values.size} values for {nchan} channel(s) x {n} sample(s)"
        )
    return values.reshape(nchan, n) if grouped_by_channel else values.reshape(n, nchan).T.copy()


class Playback:
    """What the device does with the samples written to its tasks.

    Args:
        devices: The simulated devices (their cards, faults, product type).
        sessions: The session repository (who holds which channels).
        routes: The trigger lines between the cards (default: one cable joining every device).
    """

    def __init__(self, devices: SimDevices, sessions: SessionRepository, routes: Routes | None = None) -> None:
        self.devices = devices
        self.sessions = sessions
        self.routes = routes if routes is not None else Routes(devices.names)
        self._starts = itertools.count(1)

    def device_of(self, task: SimTask) -> SimDevice:
        """The device of ``task``'s channels (the first before it has any)."""
        return self.devices.get(task.device) if task.device is not None else self.devices.first

    def write(
        self, task: SimTask, block: Volts, *, auto_start: bool, timeout_s: float, is_active: Callable[[], bool]
    ) -> None:
        """Queue samples (timed task, started if ``auto_start``) or set the outputs now (on-demand task)."""
        if not task.timed:
            self._write_on_demand(task, block)
            return
        device = self.device_of(task)
        device.faults.check_device()
        nchan, n = block.shape
        product = device.product_type
        if (nchan * n) % 2 and product == "PCI-6733":
            raise NiError(
                DAQmxErrors.ODD_TOTAL_NUM_SAMPS_TO_WRITE.value,
                f"{nchan} channel(s) x {n} sample(s) is odd; the {product} needs an even total",
            )
        gen = task.generation
        if gen is None:
            self._queue_before_start(task, block)
            if auto_start:
                self.start(task)
        else:
            gen.write(block, timeout_s, is_active)

    def _queue_before_start(self, task: SimTask, block: Volts) -> None:
        n = block.shape[1]
        if task.pending_samples + n > task.samps_per_chan:
            raise NiError(
                DAQmxErrors.INVALID_NUM_SAMPS_TO_WRITE.value,
                f"{task.pending_samples + n} samples exceed the {task.samps_per_chan} configured",
            )
        if task.pending_samples + n > task.buffer_samples:
            raise NiError(
                DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value,
                f"buffer of {task.buffer_samples} samples full before start",
            )
        task.pending.append(block)
        task.pending_samples += n

    def _write_on_demand(self, task: SimTask, block: Volts) -> None:
        device = self.device_of(task)
        device.faults.before_on_demand_write()
        self.sessions.check_channels_free(task, task.channels)
        device.card.write_on_demand(task.channels, block[:, -1])

    def start(self, task: SimTask) -> None:
        """Start the generation on the card's clock (an on-demand task: nothing to start)."""
        if not task.timed:
            return
        if task.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        if task.pending_samples == 0:
            raise NiError(DAQmxErrors.OUTPUT_BUFFER_EMPTY.value)
        device = self.device_of(task)
        device.faults.check_device()
        # DAQmx routes on commit, before the channels are reserved: a bad route leaves the task idle.
        routes = self.routes
        clock = routes.source(device.name, task.clock_source) if task.clock_source else None
        trigger = routes.source(device.name, task.start_trigger) if task.start_trigger else None
        for terminal in task.exports.values():
            routes.check_export(device.name, terminal)
        self.sessions.check_channels_free(task, task.channels)
        blocks = list(task.pending)
        total = task.samps_per_chan
        if task.regen_allowed and task.pending_samples < total:
            # Regeneration: the card repeats what is in the buffer until the count is reached
            # (a sequence shorter than its count plays again from its start), which is why the driver
            # turns it off.
            tiled = np.concatenate(blocks, axis=1)
            blocks = [np.tile(tiled, -(-total // task.pending_samples))[:, :total]]
        gen = Generation(
            device.card,
            device.faults,
            name=task.name,
            channels=tuple(task.channels),
            rate_hz=task.rate_hz,
            total=total,
            buffer_samples=task.buffer_samples,
            blocks=blocks,
        )
        pending, pending_samples = task.pending, task.pending_samples
        task.pending = []
        task.pending_samples = 0
        task.generation = gen
        task.released = False
        device.card.arm_generation()
        task.start_order = next(self._starts)
        try:
            self._begin(task, device, gen, clock, trigger)
        except BaseException:
            # A line another task drives (-89126): DAQmx fails the commit, the task stays as it was.
            gen.abort()
            task.generation = None
            task.pending, task.pending_samples = pending, pending_samples
            raise

    def _running_master(self, signal: Signal | None) -> SimTask | None:
        """The task playing on its own clock on ``signal``'s device, if one plays (not armed) now."""
        if signal is None:
            return None
        for t in self.sessions.tasks():
            if t.device == signal.device and not t.clock_source and t.state() == "running":
                return t
        return None

    def _begin(
        self, task: SimTask, device: SimDevice, gen: Generation, clock: Source | None, trigger: Source | None
    ) -> None:
        """Play now (software start), or arm on the start trigger; a master's start is every armed slave's edge."""
        routes = self.routes
        own = Signal(device.name, "SampleClock")
        if trigger is None and clock is not None:
            # No trigger: the first edge of its clock starts it, now if that clock runs, else at its start.
            master = self._running_master(routes.clock_signal(clock, own))
            if master is None:
                routes.arm(task.name, gen, clock, clock)
            else:
                gen.start(device.card.clock_s(), time.monotonic(), master.rate_hz)
            return
        if trigger is not None:
            routes.arm(task.name, gen, trigger, clock)
            return
        # Started by software: its start edge is now, and so is every armed slave's.
        t0_s, wall0 = device.card.clock_s(), time.monotonic()
        routes.drive(task.name, device.name, task.exports, gen)
        routes.start_edge(Signal(device.name, "StartTrigger"), t0_s, wall0, task.rate_hz)
        gen.start(t0_s, wall0)

    @staticmethod
    def wait(task: SimTask, timeout_s: float, is_active: Callable[[], bool]) -> None:
        """Block until the generation has ended on the card's clock, or time out (-200560)."""
        gen = task.generation
        if gen is not None:
            gen.wait(timeout_s, is_active)

    @staticmethod
    def is_done(task: SimTask) -> bool:
        """Whether the generation has ended (an on-demand or idle task counts as done); its error if it failed."""
        gen = task.generation
        if gen is not None and not gen.running and gen.error is not None:
            raise gen.error
        return gen is None or not gen.running

    def control(self, task: SimTask, action: int) -> None:
        """Start, stop, abort, unreserve; verify, commit and reserve do nothing on the simulator."""
        if action == TASK_ACTION_START:
            self.start(task)
        elif action == TASK_ACTION_ABORT:
            task.abort()
        elif action in (TASK_ACTION_STOP, TASK_ACTION_UNRESERVE):
            task.stop()
        elif action not in _TASK_ACTIONS_IGNORED:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"task action {action}")
