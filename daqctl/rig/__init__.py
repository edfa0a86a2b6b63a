"""The rig: the TOML file describing one setup, read once and shared by everything that plays it.

What is wired where (the card, the converters, each coil's channel, sign and limits), the actuator
array, and the sections other parts read: ``[physics]`` for the simulator, ``[planner]`` for the
trajectory planner. See docs/rig.md.

The names load on first use (:func:`daqctl.names_on_first_use`): importing the package costs
nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.rig.config import (
        FLOW_THRESHOLD_A,
        PCI6733_TIMEBASE_HZ,
        TRACKED_CORNER_RE,
        UNKNOWN_SIDE,
        Axis,
        CardConfig,
        CoilLimits,
        Corner,
        DaqConfig,
        Rig,
        SyncConfig,
        card_channel,
        coerced_rate_hz,
        format_loc,
        known_corner,
        load_rig,
        load_rig_text,
        validation_problems,
    )
    from daqctl.rig.physics import (
        ContactFriction,
        ForceMapConfig,
        FrictionConfig,
        MagnetConfig,
        PhysicsConfig,
        PlateConfig,
        StribeckConfig,
    )
    from daqctl.rig.planner import PlannerConfig
else:
    from daqctl import names_on_first_use

    __getattr__ = names_on_first_use(
        __name__,
        {
            "Axis": "config",
            "CardConfig": "config",
            "SyncConfig": "config",
            "card_channel": "config",
            "CoilLimits": "config",
            "Corner": "config",
            "DaqConfig": "config",
            "FLOW_THRESHOLD_A": "config",
            "PCI6733_TIMEBASE_HZ": "config",
            "Rig": "config",
            "TRACKED_CORNER_RE": "config",
            "UNKNOWN_SIDE": "config",
            "coerced_rate_hz": "config",
            "format_loc": "config",
            "known_corner": "config",
            "load_rig": "config",
            "load_rig_text": "config",
            "validation_problems": "config",
            "ContactFriction": "physics",
            "ForceMapConfig": "physics",
            "FrictionConfig": "physics",
            "MagnetConfig": "physics",
            "PhysicsConfig": "physics",
            "PlateConfig": "physics",
            "StribeckConfig": "physics",
            "PlannerConfig": "planner",
        },
    )

__all__ = [
    "FLOW_THRESHOLD_A",
    "PCI6733_TIMEBASE_HZ",
    "TRACKED_CORNER_RE",
    "UNKNOWN_SIDE",
    "Axis",
    "CardConfig",
    "CoilLimits",
    "ContactFriction",
    "Corner",
    "DaqConfig",
    "ForceMapConfig",
    "FrictionConfig",
    "MagnetConfig",
    "PhysicsConfig",
    "PlannerConfig",
    "PlateConfig",
    "Rig",
    "StribeckConfig",
    "SyncConfig",
    "card_channel",
    "coerced_rate_hz",
    "format_loc",
    "known_corner",
    "load_rig",
    "load_rig_text",
    "validation_problems",
]
