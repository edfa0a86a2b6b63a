"""What the NI PCI-6733 is, whichever backend plays it (the real card, the simulated one).

8 analog outputs, ±10 V, 16 bit, 1 MS/s (NI PCI-6733 specifications). Buffered output wants an
even total sample count (DAQmx ``-200692``, odd total samples), so backends pad an odd channel
count with an idle channel at 0 V (docs/ni-driver.md, "An even channel count"). A rig naming more
channels than one card has is refused by :func:`require_one_card` (the NI driver; the simulated
card may have as many as the rig names).
"""

from __future__ import annotations

from daqctl.drivers.base import Capabilities
from daqctl.errors import ConfigError, Problem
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


def one_card_problem(daq: DaqConfig) -> Problem | None:
    """Why one PCI-6733 cannot drive the rig's ``daq.channels`` (too many, or a name it lacks), or ``None``."""
    card = f"one {daq.model} has {len(PCI6733_CHANNELS)} ({PCI6733_CHANNELS[0]}–{PCI6733_CHANNELS[-1]})"
    several = "a rig of several cards is not supported yet"
    if daq.cards is not None:
        devices = ", ".join(c.device for c in daq.cards)
        return Problem(
            loc="daq.cards",
            message=f"{len(daq.cards)} cards named ({devices}); this driver drives one {daq.model}; {several}",
            value=len(daq.cards),
            limit=1,
        )
    if len(daq.channels) > len(PCI6733_CHANNELS):
        return Problem(
            loc="daq.channels",
            message=f"{len(daq.channels)} channels named; {card}; {several}",
            value=len(daq.channels),
            limit=len(PCI6733_CHANNELS),
        )
    missing = [c for c in daq.channels if c not in PCI6733_CHANNELS]
    if missing:
        return Problem(loc="daq.channels", message=f"{', '.join(missing)} not on the card: {card}; {several}")
    return None


def require_one_card(daq: DaqConfig, *, where: str) -> None:
    """Refuse a rig whose channels one PCI-6733 does not have, before any link is opened or sample played.

    Args:
        daq: The rig's ``[daq]`` table.
        where: Who refuses (the driver, the device server), for the message.

    Raises:
        ConfigError: ``daq.channels``: how many are named, what one card has.
    """
    problem = one_card_problem(daq)
    if problem is not None:
        raise ConfigError(f"{where}: {problem}", [problem], code="config.channels")
