"""Frozen reference: the plant as of commit 8d559f9, before the kernel's rewrite (see this package's docstring).

The simulated actuator array and plate, driven by what the simulated DAQ plays.

:class:`ArrayPlant` is a :class:`~daqctl.sim_backend.simdaq.SimDaq` listener: every
played block of channel voltages goes through the converters into the coils, and
the integrator in :mod:`.kernel` moves the MPMs and the plate. What a lab camera
would see (the plate's position, quantised and noisy) and the full time series are
read back from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from daqctl.rig.config import Rig
from daqctl.rig.physics import PhysicsConfig
from daqctl.sequences.compiler import CompiledSequence
from daqctl.sim_backend.physics.forcemap import ForceMaps, fpm_yaw_stiffness, load_maps
from daqctl.sim_backend.simdaq import SimDaq
from tests.physics_reference import kernel

F64 = NDArray[np.float64]
MM = 1e-3
UM = 1e-6
#: History rate floor, Hz (plate and MPM time series).
HISTORY_HZ = 1000.0
#: Most history rows kept (oldest dropped): 2 h at 1 kHz.
MAX_HISTORY_ROWS = 7_200_000

_MODELS = {"coulomb": kernel.MODEL_COULOMB, "stribeck": kernel.MODEL_STRIBECK, "lugre": kernel.MODEL_LUGRE}
_CONTACTS = ("glass", "plate", "wall")


@dataclass
class _History:
    t_s: list[F64]
    plate_m: list[F64]
    mpm_m: list[F64]
    coil_a: list[F64]
    normal_n: list[F64]
    rows: int = 0


class ArrayPlant:
    """The MPMs of a rig's array and the plate they convey, as one simulated plant.

    Args:
        rig: A rig with a ``[physics]`` table.
        seed: Seeds the friction heterogeneity and the camera noise (default ``rig.physics.seed``).

    Raises:
        ValueError: the rig has no physics description.
    """

    def __init__(self, rig: Rig, *, seed: int | None = None) -> None:
        if rig.physics is None:
            raise ValueError(f"rig {rig.name} has no [physics] table")
        self.rig = rig
        self.physics: PhysicsConfig = rig.physics
        self.seed = self.physics.seed if seed is None else seed
        self.maps: ForceMaps = load_maps(self.physics)
        # one contiguous (n, n, 9) table: FPM force, x coil and y coil force per ampere
        self._table = np.ascontiguousarray(
            np.concatenate([self.maps.magnetic_n, self.maps.coil_x_n_per_a, self.maps.coil_y_n_per_a], axis=2)
        )
        ph = self.physics
        self.actuators = list(rig.actuator_ids)
        n = len(self.actuators)
        self._n = n
        self._half = ph.geometry.stroke_mm / 2 * MM
        self._cav = np.array([a.position_mm for a in rig.array.actuators], dtype=np.float64) * MM
        rng = np.random.default_rng([self.seed, 0])
        spread = ph.friction.spread
        mu_s = np.empty((n, 3))
        mu_k = np.empty((n, 3))
        for c, name in enumerate(_CONTACTS):
            cf = getattr(ph.friction, name)
            factor = np.clip(1.0 + spread * rng.standard_normal(n), 0.5, 1.5) if spread > 0 else np.ones(n)
            mu_s[:, c] = cf.mu_s * factor
            mu_k[:, c] = cf.mu_k * factor
        self._mu_s = mu_s
        self._mu_k = mu_k
        self._camera_rng = np.random.default_rng([self.seed, 1])
        # Face-angle errors of each MPM (x faces, y faces), rad: their own seeded stream, so that
        # switching yaw on leaves the friction and camera draws as they were.
        emax = ph.yaw.face_error_mrad * 1e-3
        self._face_err = np.ascontiguousarray(np.random.default_rng([self.seed, 2]).uniform(-emax, emax, (n, 2)))
        self._yaw_k = fpm_yaw_stiffness(ph) if ph.yaw.enabled else 0.0
        self._channels: tuple[str, ...] | None = None
        self._rate: float | None = None
        self._prm = np.zeros(0)
        self._iprm = np.zeros(0, dtype=np.int64)
        self._st = np.zeros(0)
        self._ist = np.zeros(0, dtype=np.int64)
        self._hist = _History([], [], [], [], [])
        self._hist_every = 1
        self._t0_s: float | None = None
        self._t_end_s: float | None = None
        if ph.plate.start_center_mm is not None:
            start = np.array(ph.plate.start_center_mm) * MM
        else:
            start = self._cav.mean(axis=0)
        self._plate_start = start
        self._corner_signs = np.array(
            [
                [-1.0 if a.initial_corner[1] == "-" else 1.0, -1.0 if a.initial_corner[3] == "-" else 1.0]
                for a in rig.array.actuators
            ]
        )
        self._init_state(("",), 1.0)

    # ---- set-up ---------------------------------------------------------------------------

    def _layout(self, nch: int) -> dict[str, tuple[int, int]]:
        """Offset and size of each part of the float state (the kernel reads the same order)."""
        n = self._n
        sizes = [
            ("ich", nch),
            ("acc", nch),
            ("prev", 2 * nch),
            ("pos", 2 * n),
            ("vel", 2 * n),
            ("plate", 4),
            ("sup", n),
            ("struct", 4),
            ("ref", 2 + 2 * n),
            ("z", 6 * n),
            ("cur", 2 * n),
            ("nb", n),
            ("imp", 8 * n + 2),
            ("nbmin", n),
            ("yaw", 2 * n),  # per MPM: yaw angle (rad), yaw rate (rad/s)
            ("cimp", 32 * n),  # per MPM: corner impulses (normal, friction) of 4 walls × 4 corners
            # plate: turn about z (rad), rate (rad/s), the structure's spin impulse, the turn of the last support solve
            ("prot", 4),
            ("ptor", n),  # per plate contact: last torsion impulse ÷ lever (warm start)
        ]
        out: dict[str, tuple[int, int]] = {}
        o = 0
        for name, size in sizes:
            out[name] = (o, size)
            o += size
        out["_len"] = (o, 0)
        return out

    def _init_state(self, channels: tuple[str, ...], rate: float) -> None:
        nch = len(channels)
        lay = self._layout(nch)
        st = np.zeros(lay["_len"][0])
        st[lay["pos"][0] : lay["pos"][0] + 2 * self._n] = (self._corner_signs * self._half).ravel()
        if self.physics.yaw.enabled:
            # each MPM starts with its y faces flush with the y walls (ψ = −e_y) and every corner inside
            oy = lay["yaw"][0]
            st[oy : oy + 2 * self._n : 2] = -self._face_err[:, 1]
            hx, hy = (d / 2 * MM for d in self.physics.mpm.dimensions_mm[:2])
            for i in range(self._n):
                kernel.yaw_project(i, st, lay["pos"][0], oy, self._face_err, self._half, hx, hy)
        st[lay["plate"][0] : lay["plate"][0] + 2] = self._plate_start
        # flags (see kernel.advance); sweeps counter; settled, equal-samples, quiet steps; counters: steps,
        # support solves
        ist = np.zeros(4 + 3 * self._n + 1 + 6, dtype=np.int64)
        ist[4 : 4 + 3 * self._n + 1] = 1  # every contact starts at rest: stuck
        nb0 = lay["nb"][0]
        st[nb0 : nb0 + self._n] = np.nan  # normal forces are unknown until the first step
        st[lay["nbmin"][0] : lay["nbmin"][0] + self._n] = np.inf
        self._st, self._ist, self._lay = st, ist, lay
        self._channels = channels
        self._rate = rate
        self._build_params(channels, rate)

    def _rechannel(self, channels: tuple[str, ...], rate: float) -> None:
        """A generation on other channels or at another rate: keep the mechanics, remap the inputs."""
        old, old_lay, old_ch, old_ist = self._st, self._lay, self._channels or (), self._ist
        self._init_state(channels, rate)
        kept = ("pos", "vel", "plate", "sup", "struct", "ref", "z", "cur", "nb", "imp", "yaw", "cimp", "prot", "ptor")
        for name in kept:
            a, size = old_lay[name]
            b, _ = self._lay[name]
            self._st[b : b + size] = old[a : a + size]
        ich = self._lay["ich"][0]
        for c, ch in enumerate(channels):  # converter outputs carry over by channel name
            if ch in old_ch:
                self._st[ich + c] = old[old_lay["ich"][0] + old_ch.index(ch)]
        self._ist[3:] = old_ist[3:]

    def _build_params(self, channels: tuple[str, ...], rate: float) -> None:
        ph = self.physics
        rig = self.rig
        nch = len(channels)
        period = 1.0 / rate
        dt_cfg = ph.integrator_dt_us * 1e-6
        if period >= dt_cfg:
            group, substeps = 1, max(1, round(period / dt_cfg))
            dt = period / substeps
        else:
            group, substeps = max(1, round(dt_cfg / period)), 1
            dt = group * period
        prm = np.zeros(32 + 4 * nch)
        col = ph.collision
        wt_c = (col.yield_gpa * 1e9) ** 0.625 * (col.e_star_gpa * 1e9) ** -0.5 * col.density_kg_m3**-0.125
        a, b, h = ph.mpm.dimensions_mm
        area = a * b * MM * MM if ph.mpm.shape == "cuboid" else math.pi * (a * MM / 2) ** 2
        lg = ph.friction.lugre
        sb = ph.friction.stribeck
        vals = [
            dt,
            ph.mpm.mass_mg * 1e-6,
            ph.plate.mass_mg * 1e-6,
            ph.gravity_m_s2,
            self._half,
            ph.gravity_m_s2 * ph.plate.tilt_mrad[0] * 1e-3,
            ph.gravity_m_s2 * ph.plate.tilt_mrad[1] * 1e-3,
            ph.plate.size_mm[0] / 2 * MM,
            ph.plate.size_mm[1] / 2 * MM,
            a / 2 * MM,
            b / 2 * MM,
            # Hooke's law of [Conveyor8] Eq. 13: k = E A / H
            ph.mpm_young_gpa * 1e9 * area / (h * MM),
            ph.geometry.mpm_protrusion_mm * MM,
            sb.v0_mm_s * MM,
            sb.zeta_s_per_mm / MM,
            col.restitution,
            wt_c,
            lg.sigma0_per_um / UM,
            lg.sigma1_s_per_m,
            lg.sigma2_s_per_m,
            lg.vs_mm_s * MM,
            ph.friction.structure.mu_s,
            ph.friction.structure.mu_k,
            1.0 if ph.yaw.enabled else 0.0,
            # moment of inertia of the cuboid about z: m (a² + b²) / 12 (a cylinder: m r² / 2)
            ph.mpm.mass_mg * 1e-6 * ((a * MM) ** 2 + (b * MM) ** 2) / 12
            if ph.mpm.shape == "cuboid"
            else ph.mpm.mass_mg * 1e-6 * (a * MM / 2) ** 2 / 2,
            self._yaw_k,
            # lever of the friction torque of a face under uniform pressure: the mean distance of
            # its points from the centre, a (√2 + asinh 1) / 6 for a square of side a
            (math.sqrt(2.0) + math.asinh(1.0)) / 6.0 * math.sqrt(a * b) * MM,
            # plate moment of inertia about z: m (w² + h²) / 12 (0: the plate does not rotate)
            ph.plate.mass_mg * 1e-6 * ((ph.plate.size_mm[0] * MM) ** 2 + (ph.plate.size_mm[1] * MM) ** 2) / 12
            if ph.plate.rotation
            else 0.0,
        ]
        prm[: len(vals)] = vals
        for c, ch in enumerate(channels):
            conv = rig.converter_by_channel.get(ch)
            if conv is None:
                continue
            tau = conv.lag_ms * 1e-3
            alpha = 1.0 if tau == 0 else -math.expm1(-dt / tau)
            # The current source saturates at its own maximum and at ±10 A ([DAA2x2] §4.1).
            prm[32 + 4 * c : 36 + 4 * c] = (conv.gain_a_per_v, conv.offset_a, min(conv.max_current_a, 10.0), alpha)
        iprm = np.zeros(8 + 4 * self._n, dtype=np.int64)
        iprm[0] = _MODELS[ph.friction.model]
        iprm[1] = group
        iprm[2] = substeps
        iprm[3] = 1 if col.model == "weir_tallon" else 0
        for i, act in enumerate(self.actuators):
            for ax_i, ax in enumerate(("x", "y")):
                coil = rig.coil_by_name.get(f"{act}.{ax}")
                chi = -1
                sign = 1
                if coil is not None and coil.channel is not None and coil.channel in channels:
                    chi = channels.index(coil.channel)
                    sign = coil.sign
                iprm[8 + 4 * i + 2 * ax_i] = chi
                iprm[9 + 4 * i + 2 * ax_i] = sign
        self._prm, self._iprm = prm, iprm
        self._hist_every = max(1, int(rate // HISTORY_HZ))
        self.dt_s = dt

    # ---- the listener -----------------------------------------------------------------------

    def on_played(self, t_start_s: float, sample_rate_hz: float, channels: tuple[str, ...], volts: F64) -> None:
        """Advance the plant over one played block (the :class:`SimDaq` listener signature)."""
        channels = tuple(channels)
        if channels != self._channels or sample_rate_hz != self._rate:
            self._rechannel(channels, sample_rate_hz)
        v = np.ascontiguousarray(volts, dtype=np.float64)
        n = v.shape[1]
        if n == 0:
            return
        if self._t0_s is None:
            self._t0_s = t_start_s
        he = self._hist_every
        c0 = int(self._ist[2])
        k0 = (he - c0) % he
        rows_max = 0 if k0 >= n else (n - 1 - k0) // he + 1
        hp = np.empty((rows_max, 2))
        hm = np.empty((rows_max, self._n, 2))
        hc = np.empty((rows_max, self._n, 2))
        hn = np.empty((rows_max, self._n))
        m = self.maps
        rows = kernel.advance(
            v,
            n,
            self._st,
            self._ist,
            float(m.axis_m[0]),
            float(m.axis_m[1] - m.axis_m[0]),
            self._table,
            self._prm,
            self._iprm,
            self._mu_s,
            self._mu_k,
            self._cav,
            self._face_err,
            he,
            hp,
            hm,
            hc,
            hn,
        )
        t = t_start_s + (k0 + he * np.arange(rows)) / sample_rate_hz
        hist = self._hist
        hist.t_s.append(t)
        hist.plate_m.append(hp[:rows])
        hist.mpm_m.append(hm[:rows])
        hist.coil_a.append(hc[:rows])
        hist.normal_n.append(hn[:rows])
        hist.rows += rows
        while hist.rows > MAX_HISTORY_ROWS and len(hist.t_s) > 1:
            hist.rows -= hist.t_s[0].shape[0]
            for lst in (hist.t_s, hist.plate_m, hist.mpm_m, hist.coil_a, hist.normal_n):
                lst.pop(0)
        self._t_end_s = t_start_s + n / sample_rate_hz

    # ---- what can be read back -------------------------------------------------------------

    def _plate_m(self) -> F64:
        o = self._lay["plate"][0]
        return np.asarray(self._st[o : o + 2] - self._plate_start, dtype=np.float64)

    def plate_position_um(self) -> tuple[float, float]:
        """True plate position (mass centre), µm, relative to where it started."""
        p = self._plate_m() / UM
        return float(p[0]), float(p[1])

    def plate_rotation_mrad(self) -> float:
        """Plate rotation about z since the start, mrad, counter-clockwise positive (0 with ``rotation = false``)."""
        return float(self._st[self._lay["prot"][0]] * 1e3)

    def plate_pose(self) -> tuple[float, float, float]:
        """True pose: x, y (µm, from the start) and turn about z (mrad)."""
        x, y = self.plate_position_um()
        return x, y, self.plate_rotation_mrad()

    def camera_position_um(self) -> tuple[float, float]:
        """What the camera measures: the true position plus seeded noise, quantised to its pixels."""
        cam = self.physics.camera
        p = self._plate_m() / UM
        if cam.noise_um > 0:
            p = p + cam.noise_um * self._camera_rng.standard_normal(2)
        if cam.resolution_um > 0:
            p = np.round(p / cam.resolution_um) * cam.resolution_um
        return float(p[0]), float(p[1])

    def mpm_positions_um(self) -> dict[str, tuple[float, float]]:
        """Each MPM's offset from the centre of its cavity, µm."""
        o = self._lay["pos"][0]
        pos = self._st[o : o + 2 * self._n].reshape(self._n, 2) / UM
        return {a: (float(p[0]), float(p[1])) for a, p in zip(self.actuators, pos, strict=True)}

    def corners(self) -> dict[str, str]:
        """Each MPM's corner (the nearest one), e.g. ``{"A1": "x+y-"}``."""
        out = {}
        for a, (x, y) in self.mpm_positions_um().items():
            out[a] = f"x{'+' if x >= 0 else '-'}y{'+' if y >= 0 else '-'}"
        return out

    def history(self) -> tuple[F64, F64, F64]:
        """Plate position over time at ≥ 1 kHz: ``(t_s, x_um, y_um)``, relative to the start."""
        h = self._hist
        if not h.t_s:
            z = np.zeros(0)
            return z, z.copy(), z.copy()
        t = np.concatenate(h.t_s)
        p = (np.concatenate(h.plate_m) - self._plate_start) / UM
        return t, p[:, 0].copy(), p[:, 1].copy()

    def mpm_history(self) -> dict[str, F64]:
        """Full time series at the history rate.

        Returns:
            ``t_s`` (rows,); ``plate_um`` (rows, 2); ``mpm_um`` (rows, actuators, 2): MPM
            offsets in their cavities; ``coil_a`` (rows, actuators, 2): x and y coil currents
            after the converters; ``glass_normal_n`` (rows, actuators): smallest normal force
            on the glass layer since the previous row (0: the MPM jumped; NaN before the first
            step). Actuators in rig order (``self.actuators``).
        """
        h = self._hist
        n = self._n
        if not h.t_s:
            return {
                "t_s": np.zeros(0),
                "plate_um": np.zeros((0, 2)),
                "mpm_um": np.zeros((0, n, 2)),
                "coil_a": np.zeros((0, n, 2)),
                "glass_normal_n": np.zeros((0, n)),
            }
        return {
            "t_s": np.concatenate(h.t_s),
            "plate_um": (np.concatenate(h.plate_m) - self._plate_start) / UM,
            "mpm_um": np.concatenate(h.mpm_m) / UM,
            "coil_a": np.concatenate(h.coil_a),
            "glass_normal_n": np.concatenate(h.normal_n),
        }

    def counters(self) -> dict[str, int]:
        """Integrator work so far: steps integrated (the others were skipped at rest), support solves, sweeps."""
        ist = self._ist
        return {"steps": int(ist[-2]), "support_solves": int(ist[-1]), "pgs_sweeps": int(ist[-6])}

    @property
    def first_block_s(self) -> float | None:
        """Device time of the first sample the plant was given (``None`` before any)."""
        return self._t0_s

    def positions_at_um(self, times_s: F64) -> tuple[F64, F64]:
        """Plate positions at device times (linear between history samples; the current pose at the end)."""
        t, x, y = self.history()
        now = self.plate_position_um()
        if t.size == 0:
            return np.full(times_s.shape, now[0]), np.full(times_s.shape, now[1])
        end = self._t_end_s if self._t_end_s is not None else float(t[-1])
        t = np.append(t, end)
        x = np.append(x, now[0])
        y = np.append(y, now[1])
        return np.interp(times_s, t, x), np.interp(times_s, t, y)

    def position_at_um(self, t_s: float) -> tuple[float, float]:
        """Plate position at device time ``t_s`` (linear between history samples; the current pose after)."""
        px, py = self.positions_at_um(np.array([t_s]))
        return float(px[0]), float(py[0])


def attach_plant(simdaq: SimDaq, rig: Rig, *, seed: int | None = None) -> ArrayPlant | None:
    """Build the plant of ``rig`` and make ``simdaq`` drive it; ``None`` when the rig has no physics."""
    if rig.physics is None:
        return None
    plant = ArrayPlant(rig, seed=seed)
    simdaq.add_listener(plant.on_played)
    return plant


def step_boundaries(compiled: CompiledSequence) -> list[int]:
    """Sample index where each displacement step starts (its reposition pulses, else its driving pulse)."""
    starts: list[int] = []
    pending: int | None = None
    for seg in compiled.segments():
        if seg.kind == "reposition":
            if pending is None:
                pending = seg.start
        elif seg.kind == "driving":
            starts.append(seg.start if pending is None else pending)
            pending = None
        elif seg.kind not in ("settle",):
            pending = None
    return starts


class PlateSource(Protocol):
    """What :func:`plate_motion` reads: an :class:`ArrayPlant`, or a proxy of one on a device server."""

    @property
    def first_block_s(self) -> float | None:
        """Device time of the first sample the plant was given."""
        ...

    def positions_at_um(self, times_s: F64) -> tuple[F64, F64]:
        """Plate positions at device times, µm."""
        ...

    def plate_pose(self) -> tuple[float, float, float]:
        """True plate pose: x, y (µm) and turn about z (mrad), in one read."""
        ...

    def camera_position_um(self) -> tuple[float, float]:
        """Camera reading of the plate position, µm."""
        ...


def plate_motion(plant: PlateSource, compiled: CompiledSequence, *, t0_s: float | None = None) -> dict[str, object]:
    """The plate's motion over a played sequence, as the CLI's ``"plate"`` report.

    Args:
        plant: The plant the sequence was played on (or anything with the same read-outs).
        compiled: The sequence that was played.
        t0_s: Device time of the sequence's first sample (``PlayResult.start_s``). Default: the
            first block the plant received, i.e. the sequence was the first generation after
            :func:`attach_plant`.

    Returns:
        ``displacement_um`` [dx, dy] over the whole sequence; ``steps_um`` one [dx, dy] per
        displacement step, from its start (driving pulse, or the reposition pulses before it)
        to the start of the next step or the end, so its return phase is included;
        ``final_position_um`` and ``camera_position_um`` relative to where the plate started;
        ``final_rotation_mrad`` its turn about z since it started (counter-clockwise positive).
    """
    t0 = plant.first_block_s if t0_s is None else t0_s
    if t0 is None:
        raise ValueError("the plant has not been given any samples")
    rate = compiled.sample_rate_hz
    starts = step_boundaries(compiled)
    times = np.array([t0] + [t0 + s / rate for s in starts] + [t0 + compiled.samples_per_channel / rate])
    px, py = plant.positions_at_um(times)
    p0 = (px[0], py[0])
    p_end = (px[-1], py[-1])
    steps: list[list[float]] = []
    for i in range(len(starts)):
        steps.append([float(px[i + 2] - px[i + 1]), float(py[i + 2] - py[i + 1])])
    x, y, turn = plant.plate_pose()
    return {
        "displacement_um": [float(p_end[0] - p0[0]), float(p_end[1] - p0[1])],
        "steps_um": steps,
        "final_position_um": [x, y],
        "camera_position_um": list(plant.camera_position_um()),
        "final_rotation_mrad": turn,
    }
