"""The simulated actuator array and plate, driven by what the simulated DAQ plays.

:class:`ArrayPlant` is a :class:`~daqctl.sim_backend.simdaq.SimDaq` listener: every
played block of channel voltages goes through the converters into the coils, and
the integrator in :mod:`.kernel` moves the MPMs and the plate. What a lab camera
would see (the plate's position, quantised and noisy) and the full time series are
read back from it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from daqctl.rig import PhysicsConfig, Rig
from daqctl.sequences import CompiledSequence
from daqctl.sim_backend.physics._drive import HISTORY_HZ, CardDrive, KernelRecords
from daqctl.sim_backend.physics._history import PlantHistory
from daqctl.sim_backend.physics._mpms import MpmArray
from daqctl.sim_backend.physics._plate import Plates
from daqctl.sim_backend.physics.forcemap import ForceMaps, load_maps
from daqctl.sim_backend.simdaq import SimDaq

__all__ = [
    "DETAIL_S",
    "HISTORY_HZ",
    "TRAIL_S",
    "ArrayPlant",
    "KernelRecords",
    "PlateSource",
    "attach_plant",
    "plate_motion",
    "step_boundaries",
]

F64 = NDArray[np.float64]
#: Device seconds of the full time series kept (MPMs, coil currents, normal forces, plate), the
#: oldest dropped: at 1 kHz, 11 MB for the 2×2 array's four MPMs, 21 MB for conveyor-8's eight.
DETAIL_S = 60.0
#: Device seconds of the plate's trail kept (what a run's report reads): the longest sequence the
#: service can be configured to accept (24 h), so that any run's report can be made whole.
TRAIL_S = 24 * 3600.0


class ArrayPlant:
    """The MPMs of a rig's array and the plate they convey, as one simulated plant.

    What it remembers is bounded: the full time series (:meth:`mpm_history`) for the last
    ``detail_s`` device seconds, the plate's trail (:meth:`history`, what a run's report reads)
    for the last ``trail_s``, rows where the plate did not move kept only at the ends of each
    still stretch; and :meth:`forget_before` drops what a caller no longer needs (the service:
    every run's history once its report is made), so a plant that plays jobs for weeks holds
    what one job needs, not what every job played.

    Its parts, one job each: the MPMs (:class:`._mpms.MpmArray`), the plate and its camera
    (:class:`._plate.Plate`), the card's samples driving both through the kernel
    (:class:`._drive.CardDrive`) and what is remembered of it (:class:`._history.PlantHistory`).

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
        self.actuators = list(rig.actuator_ids)
        self._mpms = MpmArray(rig, self.physics, self.seed)
        self._plates = Plates(self.physics, self._mpms.cavities_m, self.seed)
        #: The plates' names, in the rig's order (the first is the one a single-plate read-out means).
        self.plate_names = list(self._plates.names)
        self._drive = CardDrive(rig, self.physics, self.maps, self._mpms, self._plates)
        self._history = PlantHistory(len(self.actuators), len(self.plate_names), detail_s, trail_s)
        self._t0_s: float | None = None
        self._t_end_s: float | None = None

    @property
    def dt_s(self) -> float:
        """The integrator's time step, s (fitted to the sample rate once samples are played)."""
        return self._drive.dt_s

    # ---- the listener -----------------------------------------------------------------------

    def on_played(self, t_start_s: float, sample_rate_hz: float, channels: tuple[str, ...], volts: F64) -> None:
        """Advance the plant over one played block (the :class:`SimDaq` listener signature)."""
        self._drive.play(tuple(channels), sample_rate_hz)
        v = np.ascontiguousarray(volts, dtype=np.float64)
        n = v.shape[1]
        if n == 0:
            return
        if self._t0_s is None:
            self._t0_s = t_start_s
        self._history.append(self._drive.advance(t_start_s, sample_rate_hz, v))
        self._t_end_s = t_start_s + n / sample_rate_hz

    def forget_before(self, t_s: float) -> None:
        """Drop the history older than device time ``t_s`` (one row before it is kept, to interpolate from).

        The service calls it once a run's report is made: nothing reads that run's history again.
        """
        self._history.forget_before(t_s)

    def history_rows(self) -> dict[str, int]:
        """Rows kept and rows allocated, of the full time series and of the plate's trail (what they cost)."""
        return self._history.rows()

    # ---- what can be read back -------------------------------------------------------------

    @property
    def records(self) -> KernelRecords:
        """The kernel's records as they are now (for tests of its steps and for tools; the kernel owns them).

        Raises:
            RuntimeError: nothing was played yet (the records depend on the channels and the rate).
        """
        rec = self._drive.records
        if rec is None:
            raise RuntimeError("the plant has not been given any samples yet")
        return rec

    def plate_position_um(self, plate: str | None = None) -> tuple[float, float]:
        """True position (mass centre) of a plate (default: the first), µm, relative to where it started."""
        return self._plates.position_um(self._plates.index(plate))

    def plate_rotation_mrad(self, plate: str | None = None) -> float:
        """A plate's turn about z since its start, mrad, counter-clockwise positive (0 with ``rotation = false``)."""
        return self._plates.rotation_mrad(self._plates.index(plate))

    def plate_pose(self, plate: str | None = None) -> tuple[float, float, float]:
        """True pose of a plate (default: the first): x, y (µm, from its start) and turn about z (mrad)."""
        x, y = self.plate_position_um(plate)
        return x, y, self.plate_rotation_mrad(plate)

    def plate_centre_um(self, plate: str | None = None) -> tuple[float, float]:
        """Where a plate's mass centre is in the array's frame, µm (not relative to its start)."""
        c = self._plates.state[self._plates.index(plate)]["pos"] / 1e-6
        return float(c[0]), float(c[1])

    def camera_position_um(self, plate: str | None = None) -> tuple[float, float]:
        """What the camera measures of a plate: the true position plus seeded noise, quantised to its pixels."""
        return self._plates.camera_position_um(self._plates.index(plate))

    def supports(self) -> dict[str, list[str]]:
        """The MPMs each plate rests on now (as of the last support solve), by plate name, in rig order."""
        under = self._mpms.work["plate"]
        return {
            name: [a for a, q in zip(self.actuators, under, strict=True) if q == p]
            for p, name in enumerate(self.plate_names)
        }

    def plate_gaps(self) -> list[dict[str, object]]:
        """Each pair of plates: ``plates``, ``touching``, ``gap_um`` (at the last step; ``None`` when far apart),
        ``smallest_gap_um`` (since the start).

        Measured by the kernel on the simulated plates (their turned footprints), every step they are near.
        """
        return self._plates.gaps_um()

    def plates_touched(self, since_s: float = -np.inf, until_s: float = np.inf) -> list[dict[str, object]]:
        """Every first touch of two plates (they were stopped there) between two device times, oldest first.

        Each: ``plates`` [name, name], ``t_s`` device time, ``at_um`` [x, y] the contact point in the
        array's frame, µm.
        """
        t, pairs, at = self._history.touches()
        out: list[dict[str, object]] = []
        for k in range(t.shape[0]):
            if since_s <= t[k] <= until_s:
                a, b = int(pairs[k, 0]), int(pairs[k, 1])
                out.append(
                    {
                        "plates": [self.plate_names[a], self.plate_names[b]],
                        "t_s": float(t[k]),
                        "at_um": [float(at[k, 0] / 1e-6), float(at[k, 1] / 1e-6)],
                    }
                )
        return out

    def mpm_positions_um(self) -> dict[str, tuple[float, float]]:
        """Each MPM's offset from the centre of its cavity, µm."""
        return self._mpms.positions_um()

    def corners(self) -> dict[str, str]:
        """Each MPM's corner (the nearest one), e.g. ``{"A1": "x+y-"}``."""
        return self._mpms.corners()

    def history(self, plate: str | None = None) -> tuple[F64, F64, F64]:
        """A plate's trail: ``(t_s, x_um, y_um)`` relative to its start, rows at ≥ 1 kHz where a plate moved.

        Where the plates stood still only the ends of the stretch are kept: interpolate linearly
        between rows (:meth:`positions_at_um`) for a position at any time.
        """
        p = self._plates.index(plate)
        return self._history.trail_um(self._plates.start_m[p], p)

    def mpm_history(self) -> dict[str, F64]:
        """Full time series at the history rate, over the last ``detail_s`` device seconds at most.

        Returns:
            ``t_s`` (rows,); ``plate_um`` (rows, 2); ``mpm_um`` (rows, actuators, 2): MPM
            offsets in their cavities; ``coil_a`` (rows, actuators, 2): x and y coil currents
            after the converters; ``glass_normal_n`` (rows, actuators): smallest normal force
            on the glass layer since the previous row (0: the MPM jumped; NaN before the first
            step). Actuators in rig order (``self.actuators``). ``plates_um`` (rows, plates, 2): every
            plate's, ``plate_um`` the first's.
        """
        return self._history.detail(self._plates.start_m)

    def counters(self) -> dict[str, int]:
        """Integrator work so far: steps integrated (the others were skipped at rest), support solves, sweeps,
        MPMs solved, plate-steps held by their quiet MPMs (and tries that were not)."""
        c = self._drive.integrator[0]
        return {
            "steps": int(c["steps"]),
            "support_solves": int(c["support_solves"]),
            "pgs_sweeps": int(c["sweeps"]),
            "mpm_solves": int(c["mpm_solves"]),
            "held_plate_steps": int(c["held_plate_steps"]),
            "held_plate_misses": int(c["held_plate_misses"]),
            "pinned_plate_steps": int(c["pinned_plate_steps"]),
            "pinned_plate_misses": int(c["pinned_plate_misses"]),
            "rest_steps": int(c["rest_steps"]),
        }

    @property
    def end_s(self) -> float | None:
        """Device time of the end of the last block the plant was given (``None`` before any)."""
        return self._t_end_s

    @property
    def first_block_s(self) -> float | None:
        """Device time of the first sample the plant was given (``None`` before any)."""
        return self._t0_s

    def positions_at_um(self, times_s: F64, plate: str | None = None) -> tuple[F64, F64]:
        """A plate's positions at device times (linear between history samples; the current pose at the end)."""
        t, x, y = self.history(plate)
        now = self.plate_position_um(plate)
        if t.size == 0:
            return np.full(times_s.shape, now[0]), np.full(times_s.shape, now[1])
        end = self._t_end_s if self._t_end_s is not None else float(t[-1])
        t = np.append(t, end)
        x = np.append(x, now[0])
        y = np.append(y, now[1])
        return np.interp(times_s, t, x), np.interp(times_s, t, y)

    def position_at_um(self, t_s: float, plate: str | None = None) -> tuple[float, float]:
        """A plate's position at device time ``t_s`` (linear between history samples; the current pose after)."""
        px, py = self.positions_at_um(np.array([t_s]), plate)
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
        All of the first plate; on a rig of several plates also ``plates`` (the same, by plate
        name) and ``plates_touched`` (:meth:`ArrayPlant.plates_touched` over the sequence).
    """
    t0 = plant.first_block_s if t0_s is None else t0_s
    if t0 is None:
        raise ValueError("the plant has not been given any samples")
    if isinstance(plant, ArrayPlant) and len(plant.plate_names) > 1:
        end = t0 + compiled.samples_per_channel / compiled.sample_rate_hz
        plates = {name: _one_plate_motion(plant, compiled, t0, name) for name in plant.plate_names}
        return {**plates[plant.plate_names[0]], "plates": plates, "plates_touched": plant.plates_touched(t0, end)}
    return _one_plate_motion(plant, compiled, t0, None)


def _one_plate_motion(
    plant: PlateSource, compiled: CompiledSequence, t0: float, plate: str | None
) -> dict[str, object]:
    """:func:`plate_motion` of one plate (``None``: the first, the only one a :class:`PlateSource` need know)."""
    rate = compiled.sample_rate_hz
    starts = step_boundaries(compiled)
    times = np.array([t0] + [t0 + s / rate for s in starts] + [t0 + compiled.samples_per_channel / rate])
    if plate is None:
        px, py = plant.positions_at_um(times)
        x, y, turn = plant.plate_pose()
        camera = plant.camera_position_um()
    else:
        assert isinstance(plant, ArrayPlant)
        px, py = plant.positions_at_um(times, plate)
        x, y, turn = plant.plate_pose(plate)
        camera = plant.camera_position_um(plate)
    p0 = (px[0], py[0])
    p_end = (px[-1], py[-1])
    steps: list[list[float]] = []
    for i in range(len(starts)):
        steps.append([float(px[i + 2] - px[i + 1]), float(py[i + 2] - py[i + 1])])
    return {
        "displacement_um": [float(p_end[0] - p0[0]), float(p_end[1] - p0[1])],
        "steps_um": steps,
        "final_position_um": [x, y],
        "camera_position_um": list(camera),
        "final_rotation_mrad": turn,
    }
