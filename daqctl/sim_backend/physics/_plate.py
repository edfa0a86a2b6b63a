"""The conveyed plates: their constants and state records, where each started, what a lab camera sees of it.

One plate or several on one array (``[[physics.plates]]``); each has its own size, mass, start and
camera reading, and each pair of plates its contact record (they are stopped at contact).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from daqctl.rig import PhysicsConfig, PlateConfig
from daqctl.rig.memo import RigMemo
from daqctl.sim_backend.physics import records

F64 = NDArray[np.float64]
MM = 1e-3
UM = 1e-6


def torsion_lever(physics: PhysicsConfig) -> float:
    """Lever of the friction torque of an MPM's pressed top face, m: the mean distance of its points from the
    centre, a (√2 + asinh 1) / 6 for a square of side a (the plate's spin over it, the MPM's yaw)."""
    a, b, _ = physics.mpm.dimensions_mm
    return (math.sqrt(2.0) + math.asinh(1.0)) / 6.0 * math.sqrt(a * b) * MM


def plate_record(plate: PlateConfig, physics: PhysicsConfig) -> dict[str, float | tuple[float, float]]:
    """One plate's constants (:data:`.records.PLATE`): mass, half sizes, moment of inertia, with their inverses."""
    m_mpm = physics.mpm.mass_mg * 1e-6
    mp = plate.mass_mg * 1e-6
    w_m, h_m = plate.size_mm[0] * MM, plate.size_mm[1] * MM
    # moment of inertia about z: m (w² + h²) / 12 (0: the plate does not turn)
    inertia = mp * (w_m**2 + h_m**2) / 12 if plate.rotation else 0.0
    inv_i = 1.0 / inertia if inertia > 0.0 else 0.0
    r_tor = torsion_lever(physics)
    r_corner = math.hypot(w_m / 2, h_m / 2)
    return {
        "mass": mp,
        "inv_mass": 1.0 / mp,
        "half": (w_m / 2, h_m / 2),
        "inertia": inertia,
        "inv_inertia": inv_i,
        "pair_mass": 1.0 / (1.0 / m_mpm + 1.0 / mp),
        "spin_k": r_tor * r_tor * inv_i,
        "corner_lever": r_corner,
        "corner_spin_k": r_corner * r_corner * inv_i,
    }


def _build_plate_constants(physics: PhysicsConfig) -> NDArray[np.void]:
    """Every plate's constants (:data:`.records.PLATE`) of a ``[physics]`` table."""
    return records.build(records.PLATE, [plate_record(p, physics) for p in physics.all_plates])


#: :func:`_build_plate_constants`, once per table object (each plant gets its own copy).
_plate_constants = RigMemo(_build_plate_constants)


class Plates:
    """The plates on the MPMs, their poses relative to their starts, and the camera that measures each.

    Args:
        physics: The rig's ``[physics]`` table (the plates, their starts, the camera).
        cavities_m: The MPMs' cavity centres, m: a plate whose start the rig does not give starts over their mean.
        seed: Seeds the camera noise (the first plate's stream ``[seed, 1]``, the others' ``[seed, 1, p]``).
    """

    def __init__(self, physics: PhysicsConfig, cavities_m: F64, seed: int) -> None:
        self._physics = physics
        self._seed = seed
        self.configs = physics.all_plates
        self.names = [p.name for p in self.configs]
        n_plates = len(self.configs)
        self._camera_streams: list[np.random.Generator | None] = [None] * n_plates
        self.start_m = np.array(
            [
                np.array(p.start_center_mm) * MM if p.start_center_mm is not None else cavities_m.mean(axis=0)
                for p in self.configs
            ]
        )
        n = cavities_m.shape[0]
        self.constants = _plate_constants(physics).copy()
        # at rest where it starts, its contact with the structure stuck
        self.state = np.zeros(n_plates, dtype=records.PLATE_STATE)
        self.state["pos"] = self.start_m
        self.state["struct_stuck"] = 1
        self.state["still"] = 1
        self.work = np.zeros(n_plates, dtype=records.PLATE_WORK)
        #: The MPMs under each plate (row p: its first ``work[p].members`` entries).
        self.members = np.zeros((n_plates, n), dtype=np.int64)
        pairs = [(a, b) for a in range(n_plates) for b in range(a + 1, n_plates)]
        self.pairs = np.zeros(len(pairs), dtype=records.PLATE_PAIR)
        for q, (a, b) in enumerate(pairs):
            self.pairs[q]["a"] = a
            self.pairs[q]["b"] = b
        self.pairs["gap"] = np.inf  # not measured until they are near
        self.pairs["min_gap"] = np.inf
        #: The support solve's points: one per MPM and a plate's four corners on the structure.
        self.support_points = np.zeros(n + 4, dtype=records.SUPPORT_POINT)

    def index(self, name: str | None) -> int:
        """Row of the plate called ``name`` (``None``: the first).

        Raises:
            KeyError: no plate has that name.
        """
        if name is None:
            return 0
        if name not in self.names:
            raise KeyError(f"no plate {name!r} on this rig (plates: {', '.join(self.names)})")
        return self.names.index(name)

    def gaps_um(self) -> list[dict[str, object]]:
        """Each pair of plates: its gap at the last step (``None`` when they were too far apart to measure) and the
        smallest gap seen, µm."""
        out: list[dict[str, object]] = []
        for pr in self.pairs:
            a, b = int(pr["a"]), int(pr["b"])
            near = bool(np.isfinite(pr["gap"]))
            out.append(
                {
                    "plates": [self.names[a], self.names[b]],
                    "touching": bool(pr["touching"]),
                    "smallest_gap_um": float(pr["min_gap"] / UM) if np.isfinite(pr["min_gap"]) else None,
                    "gap_um": float(pr["gap"] / UM) if near else None,
                }
            )
        return out

    def displacement_m(self, p: int = 0) -> F64:
        """True position (mass centre) of plate ``p`` relative to its start, m."""
        return np.asarray(self.state[p]["pos"] - self.start_m[p], dtype=np.float64)

    def position_um(self, p: int = 0) -> tuple[float, float]:
        """True position (mass centre), µm, relative to where it started."""
        d = self.displacement_m(p) / UM
        return float(d[0]), float(d[1])

    def rotation_mrad(self, p: int = 0) -> float:
        """Rotation about z since the start, mrad, counter-clockwise positive (0 with ``rotation = false``)."""
        return float(self.state[p]["turn"] * 1e3)

    def camera_position_um(self, p: int = 0) -> tuple[float, float]:
        """What the camera measures of plate ``p``: the true position plus seeded noise, quantised to its pixels."""
        cam = self._physics.camera
        d = self.displacement_m(p) / UM
        if cam.noise_um > 0:
            stream = self._camera_streams[p]
            if stream is None:
                stream = np.random.default_rng([self._seed, 1] if p == 0 else [self._seed, 1, p])
                self._camera_streams[p] = stream
            d = d + cam.noise_um * stream.standard_normal(2)
        if cam.resolution_um > 0:
            d = np.round(d / cam.resolution_um) * cam.resolution_um
        return float(d[0]), float(d[1])
