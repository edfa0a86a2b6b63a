"""What the NI PCI-6733 is, whichever backend plays it (the real card, the simulated one).

8 analog outputs, ±10 V, 16 bit, 1 MS/s (NI PCI-6733 specifications). Buffered output wants an
even total sample count (DAQmx ``-200692``, odd total samples), so backends pad an odd channel
count with an idle channel at 0 V (docs/ni-driver.md, "An even channel count"). A card asked to
play more channels than it has, or one it lacks, is refused by :func:`require_one_card` (the NI
driver and the simulated NI device server judge each card of a rig on its own channels; the
simulated card of ``--backend sim`` may have as many as the rig names).
"""

from __future__ import annotations

from daqctl.drivers.base import Capabilities
from daqctl.drivers.cards import CardRole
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


def card_channels_problem(
    device: str, channels: tuple[str, ...] | list[str], model: str, loc: str, *, hint: str = ""
) -> Problem | None:
    """Why one PCI-6733 (``device``) cannot play ``channels`` (too many, or a name it lacks), or ``None``.

    What each card of a rig is judged by, a rig of one card as each card of a set: its own channels.
    """
    card = f"one {model} has {len(PCI6733_CHANNELS)} ({PCI6733_CHANNELS[0]}–{PCI6733_CHANNELS[-1]})"
    if len(channels) > len(PCI6733_CHANNELS):
        return Problem(
            loc=loc,
            message=f"{len(channels)} channels named on {device}; {card}{hint}",
            value=len(channels),
            limit=len(PCI6733_CHANNELS),
        )
    missing = [c for c in channels if c not in PCI6733_CHANNELS]
    if missing:
        return Problem(loc=loc, message=f"{', '.join(missing)} not on {device}: {card}")
    return None


def one_card_problem(daq: DaqConfig, role: CardRole | None = None) -> Problem | None:
    """Why one PCI-6733 cannot play its part of the rig, or ``None``.

    Args:
        daq: The rig's ``[daq]`` table.
        role: The card's part in a rig of several cards (its own channels are judged); ``None``: the
            rig's one card, and a rig of several cards is refused (one driver drives one card).
    """
    if role is None:
        if daq.cards is not None:
            devices = ", ".join(c.device for c in daq.cards)
            return Problem(
                loc="daq.cards",
                message=(
                    f"{len(daq.cards)} cards named ({devices}); one driver drives one {daq.model}: "
                    "give each card's driver its part (daqctl.drivers.cards.card_roles)"
                ),
                value=len(daq.cards),
                limit=1,
            )
        hint = "; name each card in [[daq.cards]]"
        return card_channels_problem(daq.device, tuple(daq.channels), daq.model, "daq.channels", hint=hint)
    loc = f"daq.cards[{role.device}].channels" if daq.cards is not None else "daq.channels"
    return card_channels_problem(role.device, role.channels, daq.model, loc)


def require_one_card(daq: DaqConfig, *, where: str, role: CardRole | None = None) -> None:
    """Refuse a card whose channels one PCI-6733 does not have, before any link is opened or sample played.

    Args:
        daq: The rig's ``[daq]`` table.
        where: Who refuses (the driver, the device server), for the message.
        role: The card's part in a rig of several cards (see :func:`one_card_problem`).

    Raises:
        ConfigError: ``daq.channels`` (or ``daq.cards[Dev2].channels``): how many are named, what one card has.
    """
    problem = one_card_problem(daq, role)
    if problem is not None:
        raise ConfigError(f"{where}: {problem}", [problem], code="config.channels")
