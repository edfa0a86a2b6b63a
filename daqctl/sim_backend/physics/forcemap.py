"""Force maps of one EDA over its stroke, built with magpylib and cached on disk.

The FPMs' magnetic force ([Conveyor8] Eq. 7, [DAA2x2] Eq. 1) and each coil's Lorentz force per ampere
([Conveyor8] Eq. 3, [DAA2x2] Eq. 2), tabulated over the stroke so that the integrator interpolates, cached as
``.npz`` keyed by a hash of exactly what they depend on. How: docs/internals/simulator.md."""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daqctl.rig import MagnetConfig, PhysicsConfig

#: Bumped whenever the way a map is computed changes (invalidates every cached map).
MAP_VERSION = 1
MM = 1e-3

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ForceMaps:
    """Tabulated forces on one MPM over its stroke.

    Attributes:
        axis_m: Grid coordinates (the same along x and y), m, from ``-stroke/2`` to ``+stroke/2``.
        magnetic_n: FPM force on the MPM, N, shape ``(n, n, 3)`` indexed ``[ix, iy, component]``.
        coil_x_n_per_a: Lorentz force of the x coil per ampere of positive coil current, N/A.
        coil_y_n_per_a: Lorentz force of the y coil per ampere, N/A.
        key: The cache key (hash of the parameters).
    """

    axis_m: F64
    magnetic_n: F64
    coil_x_n_per_a: F64
    coil_y_n_per_a: F64
    key: str


def cache_dir() -> Path:
    """Directory of cached force maps: ``$DAQCTL_CACHE_DIR`` or ``~/.cache/daqctl``."""
    env = os.environ.get("DAQCTL_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "daqctl"


#: map_key of each configuration object seen (the hash is ~20 µs; a plant is built per run).
_KEYS: weakref.WeakKeyDictionary[PhysicsConfig, str] = weakref.WeakKeyDictionary()


def map_key(physics: PhysicsConfig) -> str:
    """Hash of every parameter a force map depends on (and of the map format version)."""
    hit = _KEYS.get(physics)
    if hit is not None:
        return hit
    key = _map_key(physics)
    _KEYS[physics] = key
    return key


def _map_key(physics: PhysicsConfig) -> str:
    doc = {
        "version": MAP_VERSION,
        "mpm": physics.mpm.model_dump(mode="json"),
        "fpm": physics.fpm.model_dump(mode="json"),
        "geometry": physics.geometry.model_dump(mode="json"),
        "force_map": physics.force_map.model_dump(mode="json"),
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]


def _magpylib() -> Any:
    """magpylib, imported when a map is built (its partial type hints would make every call untyped)."""
    return importlib.import_module("magpylib")


def _magnet(cfg: MagnetConfig, polarization_z: float, position: F64 | tuple[float, float, float]) -> object:
    magpy = _magpylib()

    a, b, h = cfg.dimensions_mm
    if cfg.shape == "cuboid":
        return magpy.magnet.Cuboid(
            dimension=(a * MM, b * MM, h * MM), polarization=(0.0, 0.0, polarization_z), position=position
        )
    return magpy.magnet.Cylinder(dimension=(a * MM, h * MM), polarization=(0.0, 0.0, polarization_z), position=position)


def mpm_center_z_m(physics: PhysicsConfig) -> float:
    """Height of the MPM's centre above the glass layer top, m (it rests on the glass)."""
    return physics.mpm.dimensions_mm[2] / 2 * MM


def _grid_positions(physics: PhysicsConfig) -> tuple[F64, F64]:
    n = physics.force_map.grid
    half = physics.geometry.stroke_mm / 2 * MM
    axis = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    pos = np.stack([gx.ravel(), gy.ravel(), np.full(n * n, mpm_center_z_m(physics))], axis=1)
    return axis, pos


def fpm_sources(physics: PhysicsConfig) -> list[object]:
    """The four FPMs of one EDA on ±x, ±y, magnetised against the MPM ([DAA2x2] §2.1: they attract)."""
    g = physics.geometry
    d = g.fpm_center_distance_mm * MM
    z = g.fpm_z_center_mm * MM
    return [
        _magnet(physics.fpm, -physics.fpm.polarization_t, (sx * d, sy * d, z))
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1))
    ]


def coil_wires(physics: PhysicsConfig, axis: str) -> list[object]:
    """Thin-filament wires of the x or y coil carrying +1 A (direction fixed later by the sign rule)."""
    magpy = _magpylib()

    g = physics.geometry
    half = g.wire_half_length_mm * MM
    wires = []
    for off in g.wire_offsets_mm:
        if axis == "x":  # x wires run along y, so their force on the MPM is along x
            z = -g.x_wire_depth_mm * MM
            verts = [(off * MM, -half, z), (off * MM, half, z)]
        else:
            z = -g.y_wire_depth_mm * MM
            verts = [(-half, off * MM, z), (half, off * MM, z)]
        wires.append(magpy.current.Polyline(current=1.0, vertices=verts))
    return wires


def build_maps(physics: PhysicsConfig) -> ForceMaps:
    """Compute the maps with magpylib (a few seconds on one core)."""
    magpy = _magpylib()

    fm = physics.force_map
    axis, pos = _grid_positions(physics)
    n = fm.grid
    a, b, h = physics.mpm.dimensions_mm
    cells = max(2, round(fm.magnet_mesh * h / max(a, b)))
    mpm = _magnet(physics.mpm, physics.mpm.polarization_t, pos)
    # Magnet–magnet: the MPM (meshed) is the target, on a path over the grid; sources summed.
    f_mag = np.zeros((n * n, 3))
    for src in fpm_sources(physics):
        f, _ = magpy.getFT(src, mpm, meshing=(fm.magnet_mesh, fm.magnet_mesh, cells), squeeze=False, eps=1e-5 * a * MM)
        f_mag += np.asarray(f, dtype=np.float64).reshape(n * n, 3)
    maps = []
    for ax in ("x", "y"):
        wires = coil_wires(physics, ax)
        f, _ = magpy.getFT(mpm, wires, meshing=fm.wire_segments, squeeze=False)
        # (sources, path, targets, 3): the force on the wires; the MPM feels the reaction (Eq. 2).
        f_mpm = -np.asarray(f, dtype=np.float64)[0].sum(axis=1)
        comp = 0 if ax == "x" else 1
        centre = (n * n) // 2
        # Sign rule of the rig: positive coil current pushes the MPM towards +axis.
        if f_mpm[centre, comp] < 0:
            f_mpm = -f_mpm
        maps.append(f_mpm.reshape(n, n, 3))
    return ForceMaps(axis, f_mag.reshape(n, n, 3), maps[0], maps[1], map_key(physics))


#: Yaw angle (rad) of the finite difference for the FPMs' torque stiffness.
YAW_PROBE_RAD = 0.01
_YAW_STIFFNESS: dict[str, float] = {}


def fpm_yaw_stiffness(physics: PhysicsConfig) -> float:
    """FPM torque about z on an MPM per radian of yaw, N·m/rad (``τ_z = −k ψ``), at its starting corner.

    The torque of the four FPMs on the meshed MPM (charge model, [DAA2x2] Eq. 1, through
    :func:`magpylib.getFT` about the MPM's centroid), by a central difference at ±``YAW_PROBE_RAD``.
    On the [DAA2x2] geometry ``k`` is *negative* (≈ −3.5 µN·m/rad, nearly the same at the
    centre and in a corner): attracting side magnets pull a square's corners towards them,
    so the square orientation is an unstable equilibrium of the FPMs alone and the walls
    (with the FPMs' pull towards them) are what keep the MPM square. Small-angle linear
    law, memoised per process (one build costs well under a second).
    """
    key = map_key(physics)
    hit = _YAW_STIFFNESS.get(key)
    if hit is not None:
        return hit
    magpy = _magpylib()
    rotation = importlib.import_module("scipy.spatial.transform").Rotation
    fm = physics.force_map
    a, b, h = physics.mpm.dimensions_mm
    cells = max(2, round(fm.magnet_mesh * h / max(a, b)))
    half = physics.geometry.stroke_mm / 2 * MM
    torque = []
    for ang in (YAW_PROBE_RAD, -YAW_PROBE_RAD):
        mpm = _magnet(physics.mpm, physics.mpm.polarization_t, (-half, -half, mpm_center_z_m(physics)))
        mpm.orientation = rotation.from_rotvec((0.0, 0.0, ang))  # type: ignore[attr-defined]
        tz = 0.0
        for src in fpm_sources(physics):
            _, t = magpy.getFT(src, mpm, meshing=(fm.magnet_mesh, fm.magnet_mesh, cells), eps=1e-5 * a * MM)
            tz += float(np.asarray(t, dtype=np.float64)[2])
        torque.append(tz)
    k = -(torque[0] - torque[1]) / (2 * YAW_PROBE_RAD)
    _YAW_STIFFNESS[key] = k
    return k


#: Maps already loaded in this process, by file (a plant per run must not re-read the disk).
_LOADED: dict[Path, ForceMaps] = {}
#: The same, by map key and where the cache directory came from.
_BY_KEY: dict[tuple[str, Path | None, str | None], ForceMaps] = {}


def load_maps(physics: PhysicsConfig, *, directory: Path | None = None) -> ForceMaps:
    """The maps for ``physics``: from memory, else read from the cache, else built and stored there."""
    key = map_key(physics)
    # (the memo is looked up before any path is built: a plant is built per run)
    memo = (key, directory, None if directory is not None else os.environ.get("DAQCTL_CACHE_DIR"))
    hit = _BY_KEY.get(memo)
    if hit is not None:
        return hit
    d = directory or cache_dir()
    path = d / f"forcemap-{key}.npz"
    hit = _LOADED.get(path)
    if hit is not None:
        _BY_KEY[memo] = hit
        return hit
    maps = _read_or_build(physics, path, key)
    for arr in (maps.axis_m, maps.magnetic_n, maps.coil_x_n_per_a, maps.coil_y_n_per_a):
        arr.flags.writeable = False  # shared by every plant of this process
    _LOADED[path] = maps
    _BY_KEY[memo] = maps
    return maps


#: The kernel's (n, n, 9) table of each map set loaded in this process, by key.
_TABLES: dict[str, F64] = {}


def force_table(maps: ForceMaps) -> F64:
    """The maps as the kernel reads them: one contiguous (n, n, 9) table, FPM force then the x and y
    coils' force per ampere (read-only, shared by every plant of this process)."""
    hit = _TABLES.get(maps.key)
    if hit is not None and hit.shape[0] == maps.axis_m.shape[0]:
        return hit
    table = np.ascontiguousarray(np.concatenate([maps.magnetic_n, maps.coil_x_n_per_a, maps.coil_y_n_per_a], axis=2))
    table.flags.writeable = False
    _TABLES[maps.key] = table
    return table


def _read_or_build(physics: PhysicsConfig, path: Path, key: str) -> ForceMaps:
    d = path.parent
    if path.exists():
        try:
            with np.load(path) as z:
                return ForceMaps(
                    np.array(z["axis_m"]),
                    np.array(z["magnetic_n"]),
                    np.array(z["coil_x_n_per_a"]),
                    np.array(z["coil_y_n_per_a"]),
                    key,
                )
        except (OSError, KeyError, ValueError):
            pass  # a corrupt or partial file is rebuilt below
    maps = build_maps(physics)
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(
                fh,
                axis_m=maps.axis_m,
                magnetic_n=maps.magnetic_n,
                coil_x_n_per_a=maps.coil_x_n_per_a,
                coil_y_n_per_a=maps.coil_y_n_per_a,
            )
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache only costs a rebuild next time
    return maps
