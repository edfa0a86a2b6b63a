"""Writes and runs of the simulated tasks: the buffer before start, the generation, on-demand writes.

As the PCI-6733 and DAQmx do: an even total of samples per write, a buffer that takes no
more than it holds before start, a started task that reserves its channels (-50103 for
anyone else) until it is stopped, aborted or cleared, and regeneration when it is allowed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from nidaqmx.error_codes import DAQmxErrors

from daqctl.drivers.base import Volts
from daqctl.sim_backend.grpc_server._device import SimDevice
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
        device: The simulated device (its card, its faults, its product type).
        sessions: The session repository (who holds which channels).
    """

    def __init__(self, device: SimDevice, sessions: SessionRepository) -> None:
        self.device = device
        self.sessions = sessions

    def write(
        self, task: SimTask, block: Volts, *, auto_start: bool, timeout_s: float, is_active: Callable[[], bool]
    ) -> None:
        """Queue samples (timed task, started if ``auto_start``) or set the outputs now (on-demand task)."""
        if not task.timed:
            self._write_on_demand(task, block)
            return
        self.device.faults.check_device()
        nchan, n = block.shape
        product = self.device.product_type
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
        self.device.faults.before_on_demand_write()
        self.sessions.check_channels_free(task, task.channels)
        self.device.card.write_on_demand(task.channels, block[:, -1])

    def start(self, task: SimTask) -> None:
        """Start the generation on the card's clock (an on-demand task: nothing to start)."""
        if not task.timed:
            return
        if task.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        if task.pending_samples == 0:
            raise NiError(DAQmxErrors.OUTPUT_BUFFER_EMPTY.value)
        self.device.faults.check_device()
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
            self.device.card,
            self.device.faults,
            name=task.name,
            channels=tuple(task.channels),
            rate_hz=task.rate_hz,
            total=total,
            buffer_samples=task.buffer_samples,
            blocks=blocks,
        )
        task.pending = []
        task.pending_samples = 0
        task.generation = gen
        task.released = False
        gen.start()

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
