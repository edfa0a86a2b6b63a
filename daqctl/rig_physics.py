"""Physical description of a rig for the simulator (geometry, magnets, friction, plate).

This module belongs to the configuration layer: it only *describes* the device.
The simulator in :mod:`daqctl.sim_backend` reads it; nothing here computes physics.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class PhysicsConfig(BaseModel):
    """Parameters of the simulated actuator array and plate (placeholder: extended by the physics issue)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = 0
