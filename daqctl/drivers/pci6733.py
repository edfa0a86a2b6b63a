"""What the NI PCI-6733 is, whichever backend plays it (the real card, the simulated one).

8 analog outputs, ±10 V, 16 bit, 1 MS/s (NI PCI-6733 specifications). Buffered output wants an
even total sample count (DAQmx ``-200692``, odd total samples), so backends pad an odd channel
count with an idle channel at 0 V (docs/ni-driver.md, "An even channel count").
"""

from __future__ import annotations

from daqctl.drivers.base import Capabilities
from daqctl.rig import DaqConfig

#: The card's analog outputs, in its own order.
PCI6733_CHANNELS: tuple[str, ...] = tuple(f"ao{i}" for i in range(8))
#: Largest finite generation the drivers write whole before start, samples per channel
#: (the host buffer; the card's own FIFO is 16,384 samples and DAQmx refills it).
MAX_FINITE_SAMPLES = 4_000_000


def pci6733_capabilities(daq: DaqConfig | None = None) -> Capabilities:
    """Capabilities of a PCI-6733, with the range, resolution and rate of the rig's ``[daq]`` table."""
    d = daq or DaqConfig()
    return Capabilities(
        model=d.model,
        channels=PCI6733_CHANNELS,
        min_v=d.min_v,
        max_v=d.max_v,
        resolution_bits=d.resolution_bits,
        max_rate_hz=d.max_update_rate_hz,
        max_finite_samples=MAX_FINITE_SAMPLES,
        even_channel_count=True,
    )
