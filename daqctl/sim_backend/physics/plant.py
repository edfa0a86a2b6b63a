"""The simulated actuator array and plate, driven by what the simulated DAQ plays.

:class:`ArrayPlant` is a :class:`~daqctl.sim_backend.simdaq.SimDaq` listener: every
played block of channel voltages goes through the converters into the coils, and
the integrator in :mod:`.kernel` moves the MPMs and the plate. What a lab camera
would see (the plate's position, quantised and noisy) and the full time series are
read back from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from daqctl.rig.config import Rig
from daqctl.rig.physics import PhysicsConfig
from daqctl.sequences.compiler import CompiledSequence
from daqctl.sim_backend.physics import kernel, records
from daqctl.sim_backend.physics.forcemap import ForceMaps, force_table, fpm_yaw_stiffness, load_maps
from daqctl.sim_backend.simdaq import SimDaq

F64 = NDArray[np.float64]
MM = 1e-3
UM = 1e-6
#: History rate floor, Hz (plate and MPM time series).
HISTORY_HZ = 1000.0
#: Device seconds of the full time series kept (MPMs, coil currents, normal forces, plate), the
#: oldest dropped: at 1 kHz, 11 MB for the 2×2 array's four MPMs, 21 MB for conveyor-8's eight.
DETAIL_S = 60.0
#: Device seconds of the plate's trail kept (what a run's report reads): the longest sequence the
#: service can be configured to accept (24 h), so that any run's report can be made whole.
TRAIL_S = 24 * 3600.0

_MODELS = {"coulomb": kernel.MODEL_COULOMB, "stribeck": kernel.MODEL_STRIBECK, "lugre": kernel.MODEL_LUGRE}
_CONTACTS = ("glass", "plate", "wall")


@dataclass
class KernelRecords:
    """What :func:`.kernel.advance` reads and writes besides the samples and the history, in its argument order.

    Every record is built by :class:`ArrayPlant` (the dtypes are in :mod:`.records`); tests of the
    kernel's steps take them from a plant too, so that they exercise what the plant builds.
    """

    model: NDArray[np.void]  # (1,) records.MODEL
    channels: NDArray[np.void]  # (channels,) records.CHANNEL
    mpms: NDArray[np.void]  # (actuators,) records.MPM
    table: F64  # (n, n, 9) force maps: FPM force, x coil and y coil force per ampere
    channel_state: NDArray[np.void]  # (channels,) records.CHANNEL_STATE
    mpm_state: NDArray[np.void]  # (actuators,) records.MPM_STATE
    plate_state: NDArray[np.void]  # (1,) records.PLATE_STATE
    mpm_work: NDArray[np.void]  # (actuators,) records.MPM_WORK
    plate_work: NDArray[np.void]  # (1,) records.PLATE_WORK
    support_points: NDArray[np.void]  # (actuators + 4,) records.SUPPORT_POINT

    def args(self) -> tuple[np.ndarray[Any, Any], ...]:
        """The records as :func:`.kernel.advance` takes them (after the samples, before the history)."""
        return tuple(getattr(self, f.name) for f in fields(self))


class _Rows:
    """Rows of named columns in device-time order, in contiguous arrays; the oldest dropped beyond ``window_s``.

    Why contiguous arrays and not one array per played block: in real time the card hands the
    plant a block every few milliseconds, often of one history row, and a list of small arrays
    costs several times its data in object overhead. Here appends are amortised (the arrays
    double when full), dropped rows are only an offset until they are half the store (then
    the rest moves down), and the arrays shrink when a quarter full: memory follows what is
    kept, not what was ever played.

    Args:
        shapes: Each column's shape per row (``()`` for a scalar); ``t_s`` (device time) is implicit.
        window_s: Rows older than this before the newest are dropped.
    """

    _MIN_CAPACITY = 1024

    def __init__(self, shapes: dict[str, tuple[int, ...]], window_s: float) -> None:
        self._shapes = {"t_s": (), **shapes}
        self.window_s = window_s
        self._cols: dict[str, F64] = {k: np.empty((0, *sh)) for k, sh in self._shapes.items()}
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    @property
    def capacity(self) -> int:
        """Rows the arrays can hold now (what the store costs in memory)."""
        return int(self._cols["t_s"].shape[0])

    def column(self, name: str) -> F64:
        """The kept rows of one column (a view: copy it to keep it)."""
        return self._cols[name][self._start : self._end]

    def last(self, name: str, back: int = 1) -> F64:
        """The ``back``-th newest row of a column (1: the newest)."""
        row: F64 = self._cols[name][self._end - back]
        return row

    def drop_newest(self) -> None:
        """Forget the newest row (it is replaced by the next one appended)."""
        self._end -= 1

    def append(self, cols: dict[str, F64]) -> None:
        """Add rows (every column, ``t_s`` included, with the same number of rows), then apply the window."""
        n = int(cols["t_s"].shape[0])
        if n == 0:
            return
        self._reserve(n)
        for k, arr in self._cols.items():
            arr[self._end : self._end + n] = cols[k]
        self._end += n
        self.forget_before(float(self._cols["t_s"][self._end - 1]) - self.window_s, anchor=False)

    def forget_before(self, t_s: float, *, anchor: bool = True) -> None:
        """Drop rows older than ``t_s``; with ``anchor`` keep the newest of them (to interpolate from)."""
        t = self.column("t_s")
        older = int(np.searchsorted(t, t_s, side="left"))
        if anchor and older > 0 and (older == t.shape[0] or t[older] > t_s):
            older -= 1
        self._start += older
        if self._start == self._end:
            self._start = self._end = 0
        if self.capacity > self._MIN_CAPACITY and len(self) < self.capacity // 4:
            self._resize(max(self._MIN_CAPACITY, 2 * len(self)))

    def _reserve(self, n: int) -> None:
        if self._end + n <= self.capacity:
            return
        if len(self) + n <= self.capacity // 2:
            # half the store is free once the dropped rows are gone: move down (a move of the kept
            # rows every half-store of appends, so each appended row costs a bounded copy)
            self._resize(self.capacity)
        else:
            self._resize(max(self._MIN_CAPACITY, 2 * (len(self) + n)))

    def _resize(self, capacity: int) -> None:
        kept = len(self)
        for k, arr in self._cols.items():
            new = arr if capacity == arr.shape[0] else np.empty((capacity, *self._shapes[k]))
            new[:kept] = arr[self._start : self._end]
            self._cols[k] = new
        self._start, self._end = 0, kept


class ArrayPlant:
    """The MPMs of a rig's array and the plate they convey, as one simulated plant.

    What it remembers is bounded: the full time series (:meth:`mpm_history`) for the last
    ``detail_s`` device seconds, the plate's trail (:meth:`history`, what a run's report reads)
    for the last ``trail_s``, rows where the plate did not move kept only at the ends of each
    still stretch; and :meth:`forget_before` drops what a caller no longer needs (the service:
    every run's history once its report is made), so a plant that plays jobs for weeks holds
    what one job needs, not what every job played.

    Args:
        rig: A rig with a ``[physics]`` table.
        seed: Seeds the friction heterogeneity and the camera noise (default ``rig.physics.seed``).
        detail_s: Device seconds of the full time series kept (default :data:`DETAIL_S`).
        trail_s: Device seconds of the plate's trail kept (default :data:`TRAIL_S`).

    Raises:
        ValueError: the rig has no physics description.
    """

    def __init__(
        self, rig: Rig, *, seed: int | None = None, detail_s: float = DETAIL_S, trail_s: float = TRAIL_S
    ) -> None:
        if rig.physics is None:
            raise ValueError(f"rig {rig.name} has no [physics] table")
        self.rig = rig
        self.physics: PhysicsConfig = rig.physics
        self.seed = self.physics.seed if seed is None else seed
        self.maps: ForceMaps = load_maps(self.physics)
        # one contiguous (n, n, 9) table: FPM force, x coil and y coil force per ampere
        self._table = force_table(self.maps)
        ph = self.physics
        self.actuators = list(rig.actuator_ids)
        n = len(self.actuators)
        self._n = n
        self._half = ph.geometry.stroke_mm / 2 * MM
        self._cav = np.array([a.position_mm for a in rig.array.actuators], dtype=np.float64) * MM
        self._mu_s, self._mu_k = self._friction_draws()
        self._camera_stream: np.random.Generator | None = None
        # Face-angle errors of each MPM (x faces, y faces), rad: their own seeded stream, so that
        # switching yaw on leaves the friction and camera draws as they were (unused without yaw).
        self._face_err = np.zeros((n, 2))
        if ph.yaw.enabled:
            emax = ph.yaw.face_error_mrad * 1e-3
            self._face_err = np.ascontiguousarray(np.random.default_rng([self.seed, 2]).uniform(-emax, emax, (n, 2)))
        self._yaw_k = fpm_yaw_stiffness(ph) if ph.yaw.enabled else 0.0
        self._channels: tuple[str, ...] | None = None
        self._rate: float | None = None
        self._rec: KernelRecords | None = None
        self._detail = _Rows({"plate_m": (2,), "mpm_m": (n, 2), "coil_a": (n, 2), "normal_n": (n,)}, detail_s)
        self._trail = _Rows({"plate_m": (2,)}, trail_s)
        self._hist_every = 1
        self.dt_s = ph.integrator_dt_us * 1e-6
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
        self._ms, self._plate = self._initial_state()
        self._mw = np.zeros(n, dtype=records.MPM_WORK)
        self._pw = np.zeros(1, dtype=records.PLATE_WORK)
        self._sp = np.zeros(n + 4, dtype=records.SUPPORT_POINT)

    # ---- set-up: every record the kernel reads is built here ---------------------------------

    def _friction_draws(self) -> tuple[F64, F64]:
        """μ_s and μ_k of each MPM's glass, plate and wall contacts: the rig's, times a seeded spread."""
        fr = self.physics.friction
        n = self._n
        rng = np.random.default_rng([self.seed, 0]) if fr.spread > 0 else None
        mu_s = np.empty((n, 3))
        mu_k = np.empty((n, 3))
        for c, name in enumerate(_CONTACTS):
            cf = getattr(fr, name)
            factor = np.clip(1.0 + fr.spread * rng.standard_normal(n), 0.5, 1.5) if rng is not None else np.ones(n)
            mu_s[:, c] = cf.mu_s * factor
            mu_k[:, c] = cf.mu_k * factor
        return mu_s, mu_k

    def _initial_state(self) -> tuple[NDArray[np.void], NDArray[np.void]]:
        """MPMs in their initial corners with every contact stuck, the plate where it starts, at rest."""
        n = self._n
        ms = np.zeros(n, dtype=records.MPM_STATE)
        ms["pos"] = self._corner_signs * self._half
        if self.physics.yaw.enabled:
            # each MPM starts with its y faces flush with the y walls (ψ = −e_y) and every corner inside
            ms["yaw"] = -self._face_err[:, 1]
            hx, hy = (d / 2 * MM for d in self.physics.mpm.dimensions_mm[:2])
            for i in range(n):
                kernel.yaw_project(ms[i], self._face_err[i], self._half, hx, hy)
        ms["normal_glass"] = np.nan  # unknown until the first step
        ms["normal_glass_min"] = np.inf
        ms["stuck"] = 1
        plate = np.zeros(1, dtype=records.PLATE_STATE)
        plate[0]["pos"] = self._plate_start
        plate[0]["struct_stuck"] = 1
        return ms, plate

    def _configure(self, channels: tuple[str, ...], rate: float) -> None:
        """Build the records for playing ``channels`` at ``rate`` (the first block, or another generation).

        The MPMs and the plate carry over; so do the converter outputs, by channel name. The
        pending input group, the rest, the history phase and the smallest glass normal force
        since the last history row start again.
        """
        ph = self.physics
        period = 1.0 / rate
        dt_cfg = ph.integrator_dt_us * 1e-6
        if period >= dt_cfg:
            group, substeps = 1, max(1, round(period / dt_cfg))
            dt = period / substeps
        else:
            group, substeps = max(1, round(dt_cfg / period)), 1
            dt = group * period
        model = self._model_record(dt, group, substeps, rate)
        cs = np.zeros(len(channels), dtype=records.CHANNEL_STATE)
        old_ch = self._channels or ()
        if self._rec is not None:
            old_cs = self._rec.channel_state
            for c, ch in enumerate(channels):
                if ch in old_ch:
                    cs[c]["current"] = old_cs[old_ch.index(ch)]["current"]
            self._ms["normal_glass_min"] = np.inf
            for field in ("group_count", "rest", "hist_phase"):
                self._plate[0][field] = 0
        self._rec = KernelRecords(
            model,
            self._channel_records(channels, dt),
            self._mpm_records(channels),
            self._table,
            cs,
            self._ms,
            self._plate,
            self._mw,
            self._pw,
            self._sp,
        )
        # the coils as wired on these channels (the kernel recomputes them only when an output moves)
        kernel.coil_currents(self._rec.mpms, cs, self._ms)
        self._channels = channels
        self._rate = rate
        self._hist_every = int(model[0]["hist_every"])
        self.dt_s = dt

    def _model_record(self, dt: float, group: int, substeps: int, rate: float) -> NDArray[np.void]:
        ph = self.physics
        col = ph.collision
        a, b, h = ph.mpm.dimensions_mm
        area = a * b * MM * MM if ph.mpm.shape == "cuboid" else math.pi * (a * MM / 2) ** 2
        lg = ph.friction.lugre
        sb = ph.friction.stribeck
        g = ph.gravity_m_s2
        m_kg = ph.mpm.mass_mg * 1e-6
        mp_kg = ph.plate.mass_mg * 1e-6
        # moment of inertia of the cuboid about z: m (a² + b²) / 12 (a cylinder: m r² / 2)
        if ph.mpm.shape == "cuboid":
            inertia = m_kg * ((a * MM) ** 2 + (b * MM) ** 2) / 12
        else:
            inertia = m_kg * (a * MM / 2) ** 2 / 2
        # lever of the friction torque of a face under uniform pressure: the mean distance of
        # its points from the centre, a (√2 + asinh 1) / 6 for a square of side a
        r_tor = (math.sqrt(2.0) + math.asinh(1.0)) / 6.0 * math.sqrt(a * b) * MM
        # plate moment of inertia about z: m (w² + h²) / 12 (0: the plate does not turn)
        w_m, h_m = ph.plate.size_mm[0] * MM, ph.plate.size_mm[1] * MM
        i_plate = ph.plate.mass_mg * 1e-6 * (w_m**2 + h_m**2) / 12 if ph.plate.rotation else 0.0
        hw, hh = ph.plate.size_mm[0] / 2 * MM, ph.plate.size_mm[1] / 2 * MM
        r_corner = math.sqrt(hw * hw + hh * hh)
        inv_m, inv_mp = 1.0 / m_kg, 1.0 / mp_kg
        inv_ip = 1.0 / i_plate if i_plate > 0.0 else 0.0
        fields = {
            "dt": dt,
            "group": group,
            "substeps": substeps,
            "hist_every": max(1, int(rate // HISTORY_HZ)),
            "map_x0": float(self.maps.axis_m[0]),
            "map_dx": float(self.maps.axis_m[1] - self.maps.axis_m[0]),
            "mpm_mass": m_kg,
            "plate_mass": mp_kg,
            "gravity": g,
            "half_stroke": self._half,
            "tilt_accel": (g * ph.plate.tilt_mrad[0] * 1e-3, g * ph.plate.tilt_mrad[1] * 1e-3),
            "plate_half": (hw, hh),
            "mpm_half": (a / 2 * MM, b / 2 * MM),
            # Hooke's law of [Conveyor8] Eq. 13: k = E A / H
            "support_stiffness": ph.mpm_young_gpa * 1e9 * area / (h * MM),
            "protrusion": ph.geometry.mpm_protrusion_mm * MM,
            "friction_model": _MODELS[ph.friction.model],
            "stribeck_v0": sb.v0_mm_s * MM,
            "stribeck_zeta": sb.zeta_s_per_mm / MM,
            "collision_model": 1 if col.model == "weir_tallon" else 0,
            "restitution": col.restitution,
            "weir_tallon_c": (col.yield_gpa * 1e9) ** 0.625
            * (col.e_star_gpa * 1e9) ** -0.5
            * col.density_kg_m3**-0.125,
            "lugre_sigma0": lg.sigma0_per_um / UM,
            "lugre_sigma1": lg.sigma1_s_per_m,
            "lugre_sigma2": lg.sigma2_s_per_m,
            "lugre_vs": lg.vs_mm_s * MM,
            "mu_s_structure": ph.friction.structure.mu_s,
            "mu_k_structure": ph.friction.structure.mu_k,
            "yaw": ph.yaw.enabled,
            "mpm_inertia": inertia,
            "fpm_yaw_stiffness": self._yaw_k,
            "torsion_lever": r_tor,
            "plate_inertia": i_plate,
            "inv_mpm_mass": inv_m,
            "inv_plate_mass": inv_mp,
            "pair_mass": 1.0 / (inv_m + inv_mp),
            "inv_mpm_inertia": 1.0 / inertia if ph.yaw.enabled else 0.0,
            "inv_plate_inertia": inv_ip,
            "spin_k": r_tor * r_tor * inv_ip,
            "corner_lever": r_corner,
            "corner_spin_k": r_corner * r_corner * inv_ip,
        }
        return records.build(records.MODEL, [fields])

    def _channel_records(self, channels: tuple[str, ...], dt: float) -> NDArray[np.void]:
        out = np.zeros(len(channels), dtype=records.CHANNEL)
        for c, ch in enumerate(channels):
            conv = self.rig.converter_by_channel.get(ch)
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

    def _mpm_records(self, channels: tuple[str, ...]) -> NDArray[np.void]:
        out = np.zeros(self._n, dtype=records.MPM)
        out["cavity"] = self._cav
        out["mu_s"] = self._mu_s
        out["mu_k"] = self._mu_k
        out["face_error"] = self._face_err
        out["coil_channel"] = -1
        out["coil_sign"] = 1
        for i, act in enumerate(self.actuators):
            for ax_i, ax in enumerate(("x", "y")):
                coil = self.rig.coil_by_name.get(f"{act}.{ax}")
                if coil is not None and coil.channel is not None and coil.channel in channels:
                    out[i]["coil_channel"][ax_i] = channels.index(coil.channel)
                    out[i]["coil_sign"][ax_i] = coil.sign
        return out

    # ---- the listener -----------------------------------------------------------------------

    def on_played(self, t_start_s: float, sample_rate_hz: float, channels: tuple[str, ...], volts: F64) -> None:
        """Advance the plant over one played block (the :class:`SimDaq` listener signature)."""
        channels = tuple(channels)
        if self._rec is None or channels != self._channels or sample_rate_hz != self._rate:
            self._configure(channels, sample_rate_hz)
        v = np.ascontiguousarray(volts, dtype=np.float64)
        n = v.shape[1]
        if n == 0:
            return
        if self._t0_s is None:
            self._t0_s = t_start_s
        he = self._hist_every
        c0 = int(self._plate[0]["hist_phase"])
        k0 = (he - c0) % he
        rows_max = 0 if k0 >= n else (n - 1 - k0) // he + 1
        hp = np.empty((rows_max, 2))
        hm = np.empty((rows_max, self._n, 2))
        hc = np.empty((rows_max, self._n, 2))
        hn = np.empty((rows_max, self._n))
        rows = kernel.advance(v, n, *self.records.args(), hp, hm, hc, hn)
        t = t_start_s + (k0 + he * np.arange(rows)) / sample_rate_hz
        self._detail.append(
            {"t_s": t, "plate_m": hp[:rows], "mpm_m": hm[:rows], "coil_a": hc[:rows], "normal_n": hn[:rows]}
        )
        self._append_trail(t, hp[:rows])
        self._t_end_s = t_start_s + n / sample_rate_hz

    def _append_trail(self, t: F64, plate: F64) -> None:
        """Add history rows to the plate's trail, without the rows inside a stretch where the plate stood still.

        Such a row equals the rows on both sides of it, so linear interpolation between the
        stretch's ends (:meth:`positions_at_um`) gives it back exactly; the trail is the same
        however the played samples were cut into blocks.
        """
        n = t.shape[0]
        if n == 0:
            return
        tr = self._trail
        if (
            len(tr) >= 2
            and np.array_equal(tr.last("plate_m"), tr.last("plate_m", 2))
            and np.array_equal(plate[0], tr.last("plate_m"))
        ):
            tr.drop_newest()  # the last block's end row is inside a still stretch after all
        same_prev = np.empty(n, dtype=bool)
        same_prev[1:] = np.all(plate[1:] == plate[:-1], axis=1)
        same_prev[0] = len(tr) > 0 and bool(np.array_equal(plate[0], tr.last("plate_m")))
        same_next = np.zeros(n, dtype=bool)
        same_next[:-1] = same_prev[1:]  # the newest row is kept: nothing follows it yet
        keep = ~(same_prev & same_next)
        tr.append({"t_s": t[keep], "plate_m": plate[keep]})

    def forget_before(self, t_s: float) -> None:
        """Drop the history older than device time ``t_s`` (one row before it is kept, to interpolate from).

        The service calls it once a run's report is made: nothing reads that run's history again.
        """
        self._detail.forget_before(t_s)
        self._trail.forget_before(t_s)

    def history_rows(self) -> dict[str, int]:
        """Rows kept and rows allocated, of the full time series and of the plate's trail (what they cost)."""
        return {
            "detail": len(self._detail),
            "detail_capacity": self._detail.capacity,
            "trail": len(self._trail),
            "trail_capacity": self._trail.capacity,
        }

    # ---- what can be read back -------------------------------------------------------------

    @property
    def records(self) -> KernelRecords:
        """The kernel's records as they are now (for tests of its steps and for tools; the kernel owns them).

        Raises:
            RuntimeError: nothing was played yet (the records depend on the channels and the rate).
        """
        if self._rec is None:
            raise RuntimeError("the plant has not been given any samples yet")
        return self._rec

    def _plate_m(self) -> F64:
        return np.asarray(self._plate[0]["pos"] - self._plate_start, dtype=np.float64)

    def plate_position_um(self) -> tuple[float, float]:
        """True plate position (mass centre), µm, relative to where it started."""
        p = self._plate_m() / UM
        return float(p[0]), float(p[1])

    def plate_rotation_mrad(self) -> float:
        """Plate rotation about z since the start, mrad, counter-clockwise positive (0 with ``rotation = false``)."""
        return float(self._plate[0]["turn"] * 1e3)

    def plate_pose(self) -> tuple[float, float, float]:
        """True pose: x, y (µm, from the start) and turn about z (mrad)."""
        x, y = self.plate_position_um()
        return x, y, self.plate_rotation_mrad()

    def camera_position_um(self) -> tuple[float, float]:
        """What the camera measures: the true position plus seeded noise, quantised to its pixels."""
        cam = self.physics.camera
        p = self._plate_m() / UM
        if cam.noise_um > 0:
            if self._camera_stream is None:
                self._camera_stream = np.random.default_rng([self.seed, 1])
            p = p + cam.noise_um * self._camera_stream.standard_normal(2)
        if cam.resolution_um > 0:
            p = np.round(p / cam.resolution_um) * cam.resolution_um
        return float(p[0]), float(p[1])

    def mpm_positions_um(self) -> dict[str, tuple[float, float]]:
        """Each MPM's offset from the centre of its cavity, µm."""
        pos = self._ms["pos"] / UM
        return {a: (float(p[0]), float(p[1])) for a, p in zip(self.actuators, pos, strict=True)}

    def corners(self) -> dict[str, str]:
        """Each MPM's corner (the nearest one), e.g. ``{"A1": "x+y-"}``."""
        out = {}
        for a, (x, y) in self.mpm_positions_um().items():
            out[a] = f"x{'+' if x >= 0 else '-'}y{'+' if y >= 0 else '-'}"
        return out

    def history(self) -> tuple[F64, F64, F64]:
        """The plate's trail: ``(t_s, x_um, y_um)`` relative to the start, rows at ≥ 1 kHz where it moved.

        Where the plate stood still only the ends of the stretch are kept: interpolate linearly
        between rows (:meth:`positions_at_um`) for its position at any time.
        """
        tr = self._trail
        t = tr.column("t_s").copy()
        p = (tr.column("plate_m") - self._plate_start) / UM
        return t, p[:, 0].copy(), p[:, 1].copy()

    def mpm_history(self) -> dict[str, F64]:
        """Full time series at the history rate, over the last ``detail_s`` device seconds at most.

        Returns:
            ``t_s`` (rows,); ``plate_um`` (rows, 2); ``mpm_um`` (rows, actuators, 2): MPM
            offsets in their cavities; ``coil_a`` (rows, actuators, 2): x and y coil currents
            after the converters; ``glass_normal_n`` (rows, actuators): smallest normal force
            on the glass layer since the previous row (0: the MPM jumped; NaN before the first
            step). Actuators in rig order (``self.actuators``).
        """
        d = self._detail
        return {
            "t_s": d.column("t_s").copy(),
            "plate_um": (d.column("plate_m") - self._plate_start) / UM,
            "mpm_um": d.column("mpm_m") / UM,
            "coil_a": d.column("coil_a").copy(),
            "glass_normal_n": d.column("normal_n").copy(),
        }

    def counters(self) -> dict[str, int]:
        """Integrator work so far: steps integrated (the others were skipped at rest), support solves, sweeps."""
        p = self._plate[0]
        return {"steps": int(p["steps"]), "support_solves": int(p["support_solves"]), "pgs_sweeps": int(p["sweeps"])}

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
