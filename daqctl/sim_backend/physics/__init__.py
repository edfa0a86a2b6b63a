"""Physics of the simulated actuator array: force maps, contacts, plate, converters, integrator.

Public entry points: :class:`ArrayPlant`, :func:`attach_plant`, :func:`plate_motion`.
"""

from daqctl.sim_backend.physics.plant import ArrayPlant, attach_plant, plate_motion

__all__ = ["ArrayPlant", "attach_plant", "plate_motion"]
