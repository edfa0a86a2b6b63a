"""The zero task: an on-demand task over every AO channel of the card that writes 0 V.

Its own session beside the timed task, so that 0 V can be written on every exit path,
whatever state the timed task is in (running, aborted, failed).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from daqctl.drivers.nidaqmx._errors import RESOURCE_RESERVED

#: Extra time allowed for a 0 V write, s.
ZERO_WRITE_TIMEOUT_S = 3.0


class ZeroOutput:
    """The zero task and its auto-start writer.

    Args:
        task: A ``nidaqmx.Task`` holding every AO channel of the card.
        nidaqmx: The ``nidaqmx`` package (its writers, constants, errors).
        n_channels: How many channels the task holds.
    """

    def __init__(self, task: Any, nidaqmx: Any, n_channels: int) -> None:
        self.task = task
        self._nidaqmx = nidaqmx
        self._zeros = np.zeros(n_channels)
        self.writer = nidaqmx.stream_writers.AnalogMultiChannelWriter(task.out_stream, auto_start=True)
        self.writer.verify_array_shape = False

    def write(self, timeout_s: float = ZERO_WRITE_TIMEOUT_S) -> None:
        """Write 0 V to every channel now."""
        self.writer.write_one_sample(self._zeros, timeout=timeout_s)

    def write_over(self, main_task: Any, timeout_s: float) -> None:
        """Write 0 V; when the timed task ``main_task`` still holds the channels (-50103), release them, then zero."""
        try:
            self.write(timeout_s)
        except self._nidaqmx.errors.DaqError as e:
            if int(e.error_code) != RESOURCE_RESERVED or main_task is None:
                raise
            main_task.control(self._nidaqmx.constants.TaskMode.TASK_UNRESERVE)
            self.write(timeout_s)

    def is_done(self) -> bool:
        """Whether the zero task reports done (what ``self_test`` reads back)."""
        return bool(self.task.is_task_done())
