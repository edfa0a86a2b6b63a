"""The array's MPMs as the kernel sees them: cavities, contact friction, face errors, coil wiring, state.

Each MPM's heterogeneity (its contacts' friction spread, its faces' angle errors) is drawn once
from its own seeded stream, so switching one effect on leaves the other draws as they were.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from daqctl.rig import PhysicsConfig, Rig
from daqctl.rig.memo import RigMemo
from daqctl.sim_backend.physics import kernel, records

F64 = NDArray[np.float64]
MM = 1e-3
UM = 1e-6

_CONTACTS = ("glass", "plate", "wall")


class MpmArray:
    """The MPMs of a rig's array: what is fixed about each (cavity, friction, faces) and their state record.

    The state record (:data:`.records.MPM_STATE`) starts with every MPM in its initial corner
    and every contact stuck; the kernel moves it in place, and the corners are read off it.

    Args:
        rig: The rig (its actuators in order, their cavities, initial corners and coils).
        physics: The rig's ``[physics]`` table.
        seed: Seeds the friction spread (stream ``[seed, 0]``) and the face errors (``[seed, 2]``).
    """

    def __init__(self, rig: Rig, physics: PhysicsConfig, seed: int) -> None:
        self._rig = rig
        self._physics = physics
        self.actuators = list(rig.actuator_ids)
        n = len(self.actuators)
        #: Half the stroke, m: how far an MPM's centre can go from its cavity's centre on each axis.
        self.half_stroke_m = physics.geometry.stroke_mm / 2 * MM
        # What depends on the rig and the seed alone is drawn once per rig object and seed (the
        # plant of every run starts from it); each plant gets its own copies.
        drawn = _DRAWN(rig) if physics is rig.physics else {}
        fixed = drawn.get(seed)
        if fixed is None:
            fixed = self._draw(n, seed)
            if physics is rig.physics:
                if len(drawn) >= _DRAWN_MAX:
                    drawn.clear()
                drawn[seed] = fixed
        cavities, mu_s, mu_k, face_err, state = fixed
        self.cavities_m = cavities.copy()
        self._mu_s, self._mu_k = mu_s.copy(), mu_k.copy()
        self._face_err = face_err.copy()
        self.state = state.copy()
        self.work = np.zeros(n, dtype=records.MPM_WORK)
        self.work["plate"] = -1  # under no plate until the first support solve

    def _draw(self, n: int, seed: int) -> tuple[F64, F64, F64, F64, NDArray[np.void]]:
        """Cavity centres, μ_s and μ_k, face errors and the initial state record of the rig's MPMs for ``seed``."""
        rig, physics = self._rig, self._physics
        cavities = np.array([a.position_mm for a in rig.array.actuators], dtype=np.float64) * MM
        mu_s, mu_k = self._friction_draws(n, seed)
        # Face-angle errors of each MPM (x faces, y faces), rad: their own seeded stream, so that
        # switching yaw on leaves the friction and camera draws as they were (unused without yaw).
        face_err = np.zeros((n, 2))
        if physics.yaw.enabled:
            emax = physics.yaw.face_error_mrad * 1e-3
            face_err = np.ascontiguousarray(np.random.default_rng([seed, 2]).uniform(-emax, emax, (n, 2)))
        corner_signs = np.array(
            [
                [-1.0 if a.initial_corner[1] == "-" else 1.0, -1.0 if a.initial_corner[3] == "-" else 1.0]
                for a in rig.array.actuators
            ]
        )
        return cavities, mu_s, mu_k, face_err, self._initial_state(n, corner_signs, face_err)

    def _friction_draws(self, n: int, seed: int) -> tuple[F64, F64]:
        """μ_s and μ_k of each MPM's glass, plate and wall contacts: the rig's, times a seeded spread."""
        fr = self._physics.friction
        rng = np.random.default_rng([seed, 0]) if fr.spread > 0 else None
        mu_s = np.empty((n, 3))
        mu_k = np.empty((n, 3))
        for c, name in enumerate(_CONTACTS):
            cf = getattr(fr, name)
            factor = np.clip(1.0 + fr.spread * rng.standard_normal(n), 0.5, 1.5) if rng is not None else np.ones(n)
            mu_s[:, c] = cf.mu_s * factor
            mu_k[:, c] = cf.mu_k * factor
        return mu_s, mu_k

    def _initial_state(self, n: int, corner_signs: F64, face_err: F64) -> NDArray[np.void]:
        """Every MPM in its initial corner with every contact stuck, at rest."""
        ms = np.zeros(n, dtype=records.MPM_STATE)
        ms["pos"] = corner_signs * self.half_stroke_m
        if self._physics.yaw.enabled:
            # each MPM starts with its y faces flush with the y walls (ψ = −e_y) and every corner inside
            ms["yaw"] = -face_err[:, 1]
            hx, hy = (d / 2 * MM for d in self._physics.mpm.dimensions_mm[:2])
            for i in range(n):
                kernel.yaw_project(ms[i], face_err[i], self.half_stroke_m, hx, hy)
        ms["normal_glass"] = np.nan  # unknown until the first step
        ms["normal_glass_min"] = np.inf
        ms["stuck"] = 1
        return ms

    def records_for(self, channels: tuple[str, ...]) -> NDArray[np.void]:
        """The MPMs' fixed record (:data:`.records.MPM`): each coil on its index in ``channels`` (-1: not played)."""
        out = np.zeros(len(self.actuators), dtype=records.MPM)
        out["cavity"] = self.cavities_m
        out["mu_s"] = self._mu_s
        out["mu_k"] = self._mu_k
        out["face_error"] = self._face_err
        coil_channel, coil_sign = _coil_wiring(self._rig, channels)
        out["coil_channel"] = coil_channel
        out["coil_sign"] = coil_sign
        return out

    def positions_um(self) -> dict[str, tuple[float, float]]:
        """Each MPM's offset from the centre of its cavity, µm."""
        pos = self.state["pos"] / UM
        return {a: (float(p[0]), float(p[1])) for a, p in zip(self.actuators, pos, strict=True)}

    def corners(self) -> dict[str, str]:
        """Each MPM's corner (the nearest one), e.g. ``{"A1": "x+y-"}``."""
        out = {}
        for a, (x, y) in self.positions_um().items():
            out[a] = f"x{'+' if x >= 0 else '-'}y{'+' if y >= 0 else '-'}"
        return out


def _wire_coils(rig: Rig, channels: tuple[str, ...]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each MPM's x and y coil: its index in ``channels`` (-1: not wired or not played) and its wiring sign."""
    n = len(rig.actuator_ids)
    coil_channel = np.full((n, 2), -1, dtype=np.int64)
    coil_sign = np.ones((n, 2), dtype=np.int64)
    index: dict[str, int] = {}
    for c, ch in enumerate(channels):
        index.setdefault(ch, c)  # the first, as channels.index() would
    for i, act in enumerate(rig.actuator_ids):
        for ax_i, ax in enumerate(("x", "y")):
            coil = rig.coil_by_name.get(f"{act}.{ax}")
            if coil is not None and coil.channel is not None and coil.channel in index:
                coil_channel[i, ax_i] = index[coil.channel]
                coil_sign[i, ax_i] = coil.sign
    return coil_channel, coil_sign


def _coil_wiring(rig: Rig, channels: tuple[str, ...]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """:func:`_wire_coils`, kept with the rig per set of channels (read only: copied into each record)."""
    per_channels = _WIRING(rig)
    wiring = per_channels.get(channels)
    if wiring is None:
        wiring = _wire_coils(rig, channels)
        if len(per_channels) >= _DRAWN_MAX:
            per_channels.clear()
        per_channels[channels] = wiring
    return wiring


#: Each rig's MPM draws by seed: (cavities, μ_s, μ_k, face errors, initial state), copied into each plant.
_DRAWN: RigMemo[Rig, dict[int, tuple[F64, F64, F64, F64, NDArray[np.void]]]] = RigMemo(lambda rig: {})
#: Each rig's coil wiring by the channels a generation plays.
_WIRING: RigMemo[Rig, dict[tuple[str, ...], tuple[NDArray[np.int64], NDArray[np.int64]]]] = RigMemo(lambda rig: {})
#: Seeds (and channel sets) kept per rig at most, then forgotten at once.
_DRAWN_MAX = 64
