"""The cards of a rig and the part each plays in a synchronised generation.

A rig of several PCI-6733 plays as one: the master card's AO sample clock and start trigger reach
the others over the RTSI bus; every slave takes both from there, is started first and waits for the
trigger; the master is started last (NI-DAQmx "Synchronization": AO devices that cannot share one
task). :func:`card_roles` turns the rig's ``[daq]`` table into one :class:`CardRole` per card, master
first, for whichever backend plays them (docs/rig.md, "Several cards").
"""

from __future__ import annotations

from dataclasses import dataclass

from daqctl.rig import DaqConfig


@dataclass(frozen=True)
class CardRole:
    """One card's part: its channels (its own names) and where its clock and start come from.

    Attributes:
        device: The card's DAQmx device name.
        channels: The rig's channels on this card, in the card's own names (``ao0``…), in buffer row order.
        rig_channels: The same channels as the rig names them (``Dev2/ao3`` in a rig of several cards).
        sample_clock_source: The terminal a slave takes its sample clock from; ``None``: the master's own.
        start_trigger_source: The terminal a slave takes its start trigger from; ``None``: the master,
            started by software.
        export_sample_clock_to: On the master with a named RTSI line, where it exports its sample clock.
        export_start_trigger_to: On the master with a named RTSI line, where it exports its start trigger.
    """

    device: str
    channels: tuple[str, ...]
    rig_channels: tuple[str, ...]
    sample_clock_source: str | None = None
    start_trigger_source: str | None = None
    export_sample_clock_to: str | None = None
    export_start_trigger_to: str | None = None

    @property
    def is_master(self) -> bool:
        """Whether this card makes the clock and the start edge the others follow."""
        return self.start_trigger_source is None


def card_roles(daq: DaqConfig) -> tuple[CardRole, ...]:
    """Every card's role, the master first (one card: one master role with the rig's channels)."""
    if not daq.several_cards:
        return (CardRole(device=daq.device, channels=tuple(daq.channels), rig_channels=tuple(daq.channels)),)
    sync = daq.sync
    master = daq.master_device
    roles = []
    for card in daq.card_list():
        rig_channels = tuple(ch for ch in daq.channels if daq.card_of(ch)[0] == card.device)
        if card.device == master:
            clock_line = sync.sample_clock_line if sync else None
            trigger_line = sync.start_trigger_line if sync else None
            roles.append(
                CardRole(
                    device=card.device,
                    channels=tuple(card.channels),
                    rig_channels=rig_channels,
                    export_sample_clock_to=f"/{master}/{clock_line}" if clock_line else None,
                    export_start_trigger_to=f"/{master}/{trigger_line}" if trigger_line else None,
                )
            )
        else:
            roles.append(
                CardRole(
                    device=card.device,
                    channels=tuple(card.channels),
                    rig_channels=rig_channels,
                    sample_clock_source=daq.sample_clock_source(card.device),
                    start_trigger_source=daq.start_trigger_source(card.device),
                )
            )
    return tuple(roles)
