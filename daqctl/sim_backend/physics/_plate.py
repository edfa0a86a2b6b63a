"""The conveyed plate: its state record, where it started, and what a lab camera sees of it.

The plate's state record (:data:`.records.PLATE_STATE`) also carries the kernel's bookkeeping
(the pending input group, the rest, the history phase, the work counters): it is the one
record of which there is one per plant.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from daqctl.rig import PhysicsConfig
from daqctl.sim_backend.physics import records

F64 = NDArray[np.float64]
MM = 1e-3
UM = 1e-6


class Plate:
    """The plate on the MPMs, its pose relative to its start, and the camera that measures it.

    Args:
        physics: The rig's ``[physics]`` table (the plate's start, the camera).
        cavities_m: The MPMs' cavity centres, m: the plate starts over their mean unless the rig says where.
        seed: Seeds the camera noise (stream ``[seed, 1]``, drawn on the first reading).
    """

    def __init__(self, physics: PhysicsConfig, cavities_m: F64, seed: int) -> None:
        self._physics = physics
        self._seed = seed
        self._camera_stream: np.random.Generator | None = None
        if physics.plate.start_center_mm is not None:
            self.start_m = np.array(physics.plate.start_center_mm) * MM
        else:
            self.start_m = cavities_m.mean(axis=0)
        n = cavities_m.shape[0]
        # at rest where it starts, its contact with the structure stuck
        self.state = np.zeros(1, dtype=records.PLATE_STATE)
        self.state[0]["pos"] = self.start_m
        self.state[0]["struct_stuck"] = 1
        self.work = np.zeros(1, dtype=records.PLATE_WORK)
        #: The support solve's points: one per MPM and the plate's four corners on the structure.
        self.support_points = np.zeros(n + 4, dtype=records.SUPPORT_POINT)

    def displacement_m(self) -> F64:
        """True position (mass centre) relative to the start, m."""
        return np.asarray(self.state[0]["pos"] - self.start_m, dtype=np.float64)

    def position_um(self) -> tuple[float, float]:
        """True position (mass centre), µm, relative to where it started."""
        p = self.displacement_m() / UM
        return float(p[0]), float(p[1])

    def rotation_mrad(self) -> float:
        """Rotation about z since the start, mrad, counter-clockwise positive (0 with ``rotation = false``)."""
        return float(self.state[0]["turn"] * 1e3)

    def camera_position_um(self) -> tuple[float, float]:
        """What the camera measures: the true position plus seeded noise, quantised to its pixels."""
        cam = self._physics.camera
        p = self.displacement_m() / UM
        if cam.noise_um > 0:
            if self._camera_stream is None:
                self._camera_stream = np.random.default_rng([self._seed, 1])
            p = p + cam.noise_um * self._camera_stream.standard_normal(2)
        if cam.resolution_um > 0:
            p = np.round(p / cam.resolution_um) * cam.resolution_um
        return float(p[0]), float(p[1])

    def counters(self) -> dict[str, int]:
        """Integrator work so far: steps integrated (the others were skipped at rest), support solves, sweeps."""
        p = self.state[0]
        return {"steps": int(p["steps"]), "support_solves": int(p["support_solves"]), "pgs_sweeps": int(p["sweeps"])}
