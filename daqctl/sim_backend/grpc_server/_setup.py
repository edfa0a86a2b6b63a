"""How a simulated task is set up and read back: its channels, its timing, its attributes.

DAQmx's rules as the PCI-6733 has them: AO channels of one device a task, a range inside
the card's, a finite generation on the onboard clock at a rate coerced to what the 20 MHz
timebase divides down to (or on another card's clock, named by its terminal), a digital edge
start trigger, exported signals; nothing changes on a running task. Routes are checked when the
task starts (:mod:`._routes`), as DAQmx checks them when it commits.
"""

from __future__ import annotations

from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string

from daqctl.rig import coerced_rate_hz
from daqctl.sim_backend.grpc_server._device import SimDevice, SimDevices, unsimulated
from daqctl.sim_backend.grpc_server._routes import EDGE_RISING, signal_kind
from daqctl.sim_backend.grpc_server.errors import NiError
from daqctl.sim_backend.grpc_server.model import MODE_FINITE, SimTask

# DAQmx attribute ids (nidaqmx/_task, _out_stream, _timing, channel sources).
ATTR_TASK_NAME = 0x1276
ATTR_TASK_CHANNELS = 0x1273
ATTR_TASK_NUM_CHANS = 0x2181
ATTR_CHAN_DESCR = 0x1926
ATTR_CHAN_TYPE = 0x187F
CHAN_TYPE_AO = 10102
ATTR_WRITE_NUM_CHANS = 0x217E
ATTR_WRITE_SPACE_AVAIL = 0x1460
ATTR_WRITE_REGEN_MODE = 0x1453
ATTR_WRITE_TOTAL_GENERATED = 0x192B
ATTR_BUF_OUTPUT_SIZE = 0x186D
ATTR_TIMING_SAMP_CLK_RATE = 0x1344
ATTR_TIMING_SAMP_CLK_MAX_RATE = 0x22C8

REGEN_ALLOW = 10097
REGEN_DONT_ALLOW = 10158


def _idle(task: SimTask) -> None:
    if task.running:
        raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)


class TaskSetup:
    """Channels, timing and attributes of the simulated device's tasks.

    Args:
        devices: The devices the tasks' channels are on.
    """

    def __init__(self, devices: SimDevices) -> None:
        self.devices = devices

    def device_of(self, task: SimTask) -> SimDevice:
        """The device of ``task``'s channels (the first device's rules before it has any)."""
        return self.devices.get(task.device) if task.device is not None else self.devices.first

    # ---- channels ------------------------------------------------------------------------

    def add_ao_channels(self, task: SimTask, physical_channel: str, min_v: float, max_v: float) -> None:
        """Add AO channels (``Dev1/ao0:3``, comma lists) with a range inside the card's."""
        _idle(task)
        added: list[str] = []
        owner = task.device
        for phys in unflatten_channel_string(physical_channel):
            dev, _, chan = phys.strip().partition("/")
            device = self.devices.get(dev)
            caps = device.card.capabilities
            if min_v < caps.min_v or max_v > caps.max_v or min_v >= max_v:
                raise NiError(
                    DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                    f"AO range [{min_v}, {max_v}] V is not supported by the {device.product_type} "
                    f"([{caps.min_v}, {caps.max_v}] V)",
                )
            if owner is not None and dev != owner:
                raise NiError(
                    DAQmxErrors.MULTI_DEVS_IN_TASK.value,
                    f"Task cannot contain channels of more than one {device.product_type}: {owner} and {dev} "
                    "(one task per card, synchronised by their clock and start trigger)",
                )
            owner = dev
            if chan not in device.card.channels:
                raise NiError(
                    DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST.value,
                    f"Physical channel {phys!r} does not exist on {device.name}",
                )
            if chan in task.channels or chan in added:
                raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"{phys} is already in the task")
            added.append(chan)
        task.channels.extend(added)
        task.device = owner

    @staticmethod
    def channel_of(task: SimTask, name: str) -> str:
        """The card channel a task's channel name (``Dev1/ao0`` or ``ao0``) names."""
        chan = name.strip().partition("/")[2] or name.strip()
        if chan not in task.channels:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"channel {name!r} is not in task {task.name!r}")
        return chan

    def set_description(self, task: SimTask, channel: str, attr: int, value: str) -> None:
        """A channel's description (``DAQmx_ChanDescr``)."""
        if attr != ATTR_CHAN_DESCR:
            raise unsimulated("channel", attr)
        task.descriptions[self.channel_of(task, channel)] = value

    def description(self, task: SimTask, channel: str, attr: int) -> str:
        """A channel's description."""
        if attr != ATTR_CHAN_DESCR:
            raise unsimulated("channel", attr)
        return task.descriptions.get(self.channel_of(task, channel), "")

    def channel_type(self, task: SimTask, channel: str, attr: int) -> int:
        """A channel's type (analog output: the only kind the card has)."""
        if attr != ATTR_CHAN_TYPE:
            raise unsimulated("channel", attr)
        self.channel_of(task, channel)
        return CHAN_TYPE_AO

    # ---- timing --------------------------------------------------------------------------

    def configure_timing(
        self,
        task: SimTask,
        rate_hz: float,
        sample_mode: int,
        samps_per_chan: int,
        source: str = "",
        active_edge: int = EDGE_RISING,
    ) -> None:
        """Hardware-timed finite generation on the onboard sample clock, or on the clock at ``source``.

        ``source`` is checked when the task starts (DAQmx routes on commit). On another card's clock
        the rate is what the task is told to expect (nothing to coerce: no divider of its own).
        """
        _idle(task)
        device = self.device_of(task)
        max_rate = device.card.capabilities.max_rate_hz
        if not 0 < rate_hz <= max_rate:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                f"Sample clock rate {rate_hz:g} Hz outside (0, {max_rate:g}] Hz",
            )
        if sample_mode != MODE_FINITE:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                "the simulated server supports finite generations only (daqctl never runs continuous)",
            )
        if samps_per_chan < 2:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "samps_per_chan must be at least 2")
        if source and active_edge != EDGE_RISING:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "only a rising clock edge is simulated")
        task.timed = True
        task.clock_source = source.strip()
        # DAQmx coerces a rate the 20 MHz timebase cannot divide down to ("Clock Frequency
        # Coercion"); the coerced rate is what SampClkRate reads back and what the card plays.
        timebase = device.card.capabilities.timebase_hz
        task.rate_hz = float(rate_hz) if task.clock_source else coerced_rate_hz(float(rate_hz), timebase)
        task.samps_per_chan = int(samps_per_chan)
        task.pending = []
        task.pending_samples = 0
        task.generation = None
        task.stopped_count = 0

    def set_start_trigger(self, task: SimTask, source: str, edge: int) -> None:
        """A digital edge start trigger from ``source`` (checked when the task starts)."""
        _idle(task)
        if edge != EDGE_RISING:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "only a rising trigger edge is simulated")
        task.start_trigger = source.strip()

    def export_signal(self, task: SimTask, signal_id: int, terminal: str) -> None:
        """Export the task's AO sample clock or start trigger to ``terminal`` (checked when the task starts)."""
        _idle(task)
        task.exports[signal_kind(signal_id)] = terminal.strip()

    def timing(self, task: SimTask, attr: int) -> float:
        """Sample clock rate and its maximum."""
        if attr == ATTR_TIMING_SAMP_CLK_RATE:
            return task.rate_hz
        if attr == ATTR_TIMING_SAMP_CLK_MAX_RATE:
            return self.device_of(task).card.capabilities.max_rate_hz
        raise unsimulated("timing", attr)

    # ---- the task, its writes and its buffer -------------------------------------------------

    def task_string(self, task: SimTask, attr: int) -> str:
        """Task name and channel names."""
        if attr == ATTR_TASK_NAME:
            return task.name
        if attr == ATTR_TASK_CHANNELS:
            return self.device_of(task).physical(task.channels)
        raise unsimulated("task", attr)

    def task_uint32(self, task: SimTask, attr: int) -> int:
        """Number of channels."""
        if attr != ATTR_TASK_NUM_CHANS:
            raise unsimulated("task", attr)
        return len(task.channels)

    def set_regeneration(self, task: SimTask, attr: int, value: int) -> None:
        """Regeneration mode."""
        if attr != ATTR_WRITE_REGEN_MODE or value not in (REGEN_ALLOW, REGEN_DONT_ALLOW):
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"write attribute 0x{attr:x}={value}")
        task.regen_allowed = value == REGEN_ALLOW

    def write_uint32(self, task: SimTask, attr: int) -> int:
        """Number of channels (the client checks the data against it) and space available."""
        if attr == ATTR_WRITE_NUM_CHANS:
            return len(task.channels)
        if attr == ATTR_WRITE_SPACE_AVAIL:
            gen = task.generation
            return task.buffer_samples - task.pending_samples if gen is None else gen.space()
        raise unsimulated("write", attr)

    def write_uint64(self, task: SimTask, attr: int) -> int:
        """Total samples per channel generated."""
        if attr != ATTR_WRITE_TOTAL_GENERATED:
            raise unsimulated("write", attr)
        return task.samples_generated()

    def set_buffer(self, task: SimTask, attr: int, value: int) -> None:
        """Output buffer size, samples per channel."""
        if attr != ATTR_BUF_OUTPUT_SIZE or value < 2:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"buffer attribute 0x{attr:x}")
        task.buf_size = int(value)

    def buffer(self, task: SimTask, attr: int) -> int:
        """Output buffer size."""
        if attr != ATTR_BUF_OUTPUT_SIZE:
            raise unsimulated("buffer", attr)
        return task.buffer_samples
