"""What the card's samples drive: the converters, the coils, and the kernel integrating the plant over them.

The records the kernel reads are built here for each generation (a set of channels at a rate):
the converters behind the channels, the coils wired on them, the integrator's time step and
how the samples group into its steps (see ``docs/physics.md`` for the model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daqctl.rig import PhysicsConfig, Rig
from daqctl.rig.memo import RigMemo
from daqctl.sim_backend.physics import kernel, records
from daqctl.sim_backend.physics._mpms import MpmArray
from daqctl.sim_backend.physics._plate import Plates, torsion_lever
from daqctl.sim_backend.physics.forcemap import ForceMaps, force_table, fpm_yaw_stiffness

F64 = NDArray[np.float64]
MM = 1e-3
UM = 1e-6
#: History rate floor, Hz (plate and MPM time series).
HISTORY_HZ = 1000.0

_MODELS = {"coulomb": kernel.MODEL_COULOMB, "stribeck": kernel.MODEL_STRIBECK, "lugre": kernel.MODEL_LUGRE}
#: The constant records of a generation (model, converters), by (channels, rate), kept with their rig:
#: each plant built on a rig would build the same ones again (~70 µs, a third of a 2×2 plant's set-up).
_GENERATIONS: RigMemo[Rig, dict[tuple[tuple[str, ...], float], tuple[NDArray[np.void], NDArray[np.void]]]] = RigMemo(
    lambda rig: {}
)
#: Generations kept per rig (a rig plays few channel sets and rates).
_GENERATIONS_PER_RIG = 16


@dataclass
class KernelRecords:
    """What :func:`.kernel.advance` reads and writes besides the samples and the history, in its argument order.

    Every record is built by an :class:`~.plant.ArrayPlant` (the dtypes are in :mod:`.records`); tests of the
    kernel's steps take them from a plant too, so that they exercise what the plant builds.
    """

    model: NDArray[np.void]  # (1,) records.MODEL
    channels: NDArray[np.void]  # (channels,) records.CHANNEL
    mpms: NDArray[np.void]  # (actuators,) records.MPM
    table: F64  # (n, n, 9) force maps: FPM force, x coil and y coil force per ampere
    channel_state: NDArray[np.void]  # (channels,) records.CHANNEL_STATE
    mpm_state: NDArray[np.void]  # (actuators,) records.MPM_STATE
    plates: NDArray[np.void]  # (plates,) records.PLATE
    plate_state: NDArray[np.void]  # (plates,) records.PLATE_STATE
    integrator: NDArray[np.void]  # (1,) records.INTEGRATOR
    mpm_work: NDArray[np.void]  # (actuators,) records.MPM_WORK
    plate_work: NDArray[np.void]  # (plates,) records.PLATE_WORK
    support_points: NDArray[np.void]  # (actuators + 4,) records.SUPPORT_POINT
    members: NDArray[np.int64]  # (plates, actuators): the MPMs under each plate
    pairs: NDArray[np.void]  # (plate pairs,) records.PLATE_PAIR

    def args(self) -> tuple[np.ndarray[Any, Any], ...]:
        """The records as :func:`.kernel.advance` takes them (after the samples, before the history)."""
        return tuple(getattr(self, f.name) for f in fields(self))


class CardDrive:
    """The plant as the card drives it: each generation's records, and the kernel's advance over a block.

    The MPMs, the plate and the converter outputs carry over from one generation to the next
    (the outputs by channel name); the records that depend on the channels and the rate are
    built again when either changes.

    Args:
        rig: The rig (its converters and coils).
        physics: The rig's ``[physics]`` table.
        maps: The force maps the kernel interpolates.
        mpms: The MPMs whose state record the kernel moves.
        plates: The plates whose state records the kernel moves.
    """

    #: Plate touches one block can report (more are counted, not located).
    MAX_TOUCHES = 64

    def __init__(self, rig: Rig, physics: PhysicsConfig, maps: ForceMaps, mpms: MpmArray, plates: Plates) -> None:
        self._rig = rig
        self._physics = physics
        self._maps = maps
        self._mpms = mpms
        self._plates = plates
        #: The integrator's bookkeeping (pending input group, rest, history phase, work counters).
        self.integrator = np.zeros(1, dtype=records.INTEGRATOR)
        #: Where the kernel writes a block's plate touches (read out after each block).
        self._touches = np.zeros((self.MAX_TOUCHES, 5))
        # one contiguous (n, n, 9) table: FPM force, x coil and y coil force per ampere
        self._table = force_table(maps)
        self._yaw_k = fpm_yaw_stiffness(physics) if physics.yaw.enabled else 0.0
        self._channels: tuple[str, ...] | None = None
        self._rate: float | None = None
        self._rec: KernelRecords | None = None
        self._hist_every = 1
        #: The integrator's time step, s (the rig's until the first generation fits it to the sample rate).
        self.dt_s = physics.integrator_dt_us * 1e-6

    @property
    def records(self) -> KernelRecords | None:
        """The kernel's records as they are now (``None`` before the first block)."""
        return self._rec

    def play(self, channels: tuple[str, ...], rate: float) -> None:
        """Get ready for samples of ``channels`` at ``rate``: the records again if either changed."""
        if self._rec is None or channels != self._channels or rate != self._rate:
            self._configure(channels, rate)

    def _configure(self, channels: tuple[str, ...], rate: float) -> None:
        """Build the records for playing ``channels`` at ``rate`` (the first block, or another generation).

        The MPMs and the plate carry over; so do the converter outputs, by channel name. The
        pending input group, the rest, the history phase and the smallest glass normal force
        since the last history row start again.
        """
        period = 1.0 / rate
        dt_cfg = self._physics.integrator_dt_us * 1e-6
        if period >= dt_cfg:
            group, substeps = 1, max(1, round(period / dt_cfg))
            dt = period / substeps
        else:
            group, substeps = max(1, round(dt_cfg / period)), 1
            dt = group * period
        kept = _GENERATIONS(self._rig)
        constants = kept.get((channels, rate))
        if constants is None:
            model = model_record(
                self._physics,
                self._maps,
                half_stroke_m=self._mpms.half_stroke_m,
                yaw_stiffness=self._yaw_k,
                dt=dt,
                group=group,
                substeps=substeps,
                rate=rate,
            )
            constants = (model, channel_records(self._rig, channels, dt))
            if len(kept) < _GENERATIONS_PER_RIG:
                kept[(channels, rate)] = constants
        # each plant its own copies: the kernel only reads them, but nothing else may change a kept one
        model, chans = constants[0].copy(), constants[1].copy()
        ms, ck = self._mpms.state, self.integrator
        cs = np.zeros(len(channels), dtype=records.CHANNEL_STATE)
        old_ch = self._channels or ()
        if self._rec is not None:
            old_cs = self._rec.channel_state
            for c, ch in enumerate(channels):
                if ch in old_ch:
                    cs[c]["current"] = old_cs[old_ch.index(ch)]["current"]
            ms["normal_glass_min"] = np.inf
            for field in ("group_count", "rest", "hist_phase"):
                ck[0][field] = 0
        self._rec = KernelRecords(
            model,
            chans,
            self._mpms.records_for(channels),
            self._table,
            cs,
            ms,
            self._plates.constants,
            self._plates.state,
            ck,
            self._mpms.work,
            self._plates.work,
            self._plates.support_points,
            self._plates.members,
            self._plates.pairs,
        )
        # the coils as wired on these channels (the kernel recomputes them only when an output moves)
        kernel.coil_currents(self._rec.mpms, cs, ms)
        self._channels = channels
        self._rate = rate
        self._hist_every = int(model[0]["hist_every"])
        self.dt_s = dt

    def advance(self, t_start_s: float, rate: float, volts: F64) -> dict[str, F64]:
        """Integrate the plant over one block of samples at ``rate`` (after :meth:`play`); its history rows.

        Returns:
            ``t_s`` (rows,) device time of each row; ``plate_m`` (rows, plates, 2); ``mpm_m``,
            ``coil_a`` (rows, actuators, 2); ``normal_n`` (rows, actuators): one row every
            ``hist_every`` samples, the phase carried over from the previous block; and
            ``touches`` (touches, 5): device time, plate a, plate b, contact x, y (m) of each
            first touch of two plates in the block.
        """
        rec = self._rec
        if rec is None:
            raise RuntimeError("no generation to advance: play() sets the channels and the rate first")
        n = volts.shape[1]
        actuators = len(self._mpms.actuators)
        he = self._hist_every
        c0 = int(self.integrator[0]["hist_phase"])
        k0 = (he - c0) % he
        rows_max = 0 if k0 >= n else (n - 1 - k0) // he + 1
        hp = np.empty((rows_max, len(self._plates.names), 2))
        hm = np.empty((rows_max, actuators, 2))
        hc = np.empty((rows_max, actuators, 2))
        hn = np.empty((rows_max, actuators))
        touches = self._touches
        run_end = np.empty(n, dtype=np.int64)
        kernel.input_runs(volts, n, run_end)
        rows = kernel.advance(volts, n, run_end, *rec.args(), touches, (hp, hm, hc, hn))
        t = t_start_s + (k0 + he * np.arange(rows)) / rate
        found = min(int(self.integrator[0]["touches"]), self.MAX_TOUCHES)
        touched = touches[:found].copy()
        touched[:, 0] = t_start_s + touched[:, 0] / rate
        return {
            "t_s": t,
            "plate_m": hp[:rows],
            "mpm_m": hm[:rows],
            "coil_a": hc[:rows],
            "normal_n": hn[:rows],
            "touches": touched,
        }


def model_record(
    physics: PhysicsConfig,
    maps: ForceMaps,
    *,
    half_stroke_m: float,
    yaw_stiffness: float,
    dt: float,
    group: int,
    substeps: int,
    rate: float,
) -> NDArray[np.void]:
    """The kernel's constants (:data:`.records.MODEL`): the rig's physics, its time step, the samples per step."""
    ph = physics
    col = ph.collision
    a, b, h = ph.mpm.dimensions_mm
    area = a * b * MM * MM if ph.mpm.shape == "cuboid" else math.pi * (a * MM / 2) ** 2
    lg = ph.friction.lugre
    sb = ph.friction.stribeck
    g = ph.gravity_m_s2
    fields = {
        "dt": dt,
        "group": group,
        "substeps": substeps,
        "hist_every": max(1, int(rate // HISTORY_HZ)),
        "map_x0": float(maps.axis_m[0]),
        "map_dx": float(maps.axis_m[1] - maps.axis_m[0]),
        "gravity": g,
        "half_stroke": half_stroke_m,
        # the array's tilt (every plate gives the same: the rig's loader checks it)
        "tilt_accel": (g * ph.plate.tilt_mrad[0] * 1e-3, g * ph.plate.tilt_mrad[1] * 1e-3),
        "mpm_half": (a / 2 * MM, b / 2 * MM),
        # Hooke's law of [Conveyor8] Eq. 13: k = E A / H
        "support_stiffness": ph.mpm_young_gpa * 1e9 * area / (h * MM),
        "protrusion": ph.geometry.mpm_protrusion_mm * MM,
        "friction_model": _MODELS[ph.friction.model],
        "stribeck_v0": sb.v0_mm_s * MM,
        "stribeck_zeta": sb.zeta_s_per_mm / MM,
        "collision_model": 1 if col.model == "weir_tallon" else 0,
        "restitution": col.restitution,
        "weir_tallon_c": (col.yield_gpa * 1e9) ** 0.625 * (col.e_star_gpa * 1e9) ** -0.5 * col.density_kg_m3**-0.125,
        "lugre_sigma0": lg.sigma0_per_um / UM,
        "lugre_sigma1": lg.sigma1_s_per_m,
        "lugre_sigma2": lg.sigma2_s_per_m,
        "lugre_vs": lg.vs_mm_s * MM,
        "mu_s_structure": ph.friction.structure.mu_s,
        "mu_k_structure": ph.friction.structure.mu_k,
        "yaw": ph.yaw.enabled,
        "fpm_yaw_stiffness": yaw_stiffness,
        **_rigid_bodies(ph),
    }
    return records.build(records.MODEL, [fields])


def _rigid_bodies(ph: PhysicsConfig) -> dict[str, Any]:
    """The MPM's mass, moment of inertia and friction lever, with the inverses the kernel multiplies by."""
    a, b, _ = ph.mpm.dimensions_mm
    m_kg = ph.mpm.mass_mg * 1e-6
    # moment of inertia of the cuboid about z: m (a² + b²) / 12 (a cylinder: m r² / 2)
    cuboid = ph.mpm.shape == "cuboid"
    inertia = m_kg * ((a * MM) ** 2 + (b * MM) ** 2) / 12 if cuboid else m_kg * (a * MM / 2) ** 2 / 2
    return {
        "mpm_mass": m_kg,
        "mpm_inertia": inertia,
        "torsion_lever": torsion_lever(ph),
        "inv_mpm_mass": 1.0 / m_kg,
        "inv_mpm_inertia": 1.0 / inertia if ph.yaw.enabled else 0.0,
    }


def channel_records(rig: Rig, channels: tuple[str, ...], dt: float) -> NDArray[np.void]:
    """The converter behind each channel (:data:`.records.CHANNEL`): gain, offset, saturation, lag over ``dt``."""
    out = np.zeros(len(channels), dtype=records.CHANNEL)
    for c, ch in enumerate(channels):
        conv = rig.converter_by_channel.get(ch)
        if conv is None:
            continue  # nothing wired: a converter of gain 0
        tau = conv.lag_ms * 1e-3
        alpha = 1.0 if tau == 0 else -math.expm1(-dt / tau)
        # The current source saturates at its own maximum and at ±10 A ([DAA2x2] §4.1).
        out[c] = records.build(
            records.CHANNEL,
            [
                {
                    "gain": conv.gain_a_per_v,
                    "offset": conv.offset_a,
                    "i_max": min(conv.max_current_a, 10.0),
                    "alpha": alpha,
                }
            ],
        )[0]
    return out
