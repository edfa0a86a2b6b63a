"""Force maps: magpylib's charge-model forces against the papers' equations, and the disk cache.

The cross-checks compute the field of a cuboid magnet with [Conveyor8] Eqs. 4–6 (the
Gilbert charge model written out, independent of magpylib), then the magnet–magnet
force with the surface sum of [Conveyor8] Eq. 7 / [DAA2x2] Eq. 1, and the Lorentz force
with the thin-filament integral of [DAA2x2] Eq. 2, and compare them with one point of
the maps the simulator uses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daqctl.rig.config import load_rig
from daqctl.rig.physics import ForceMapConfig, PhysicsConfig
from daqctl.sim_backend.physics import forcemap

RIGS = Path(__file__).resolve().parents[4] / "deploy" / "rigs"
MM = 1e-3
MU0 = 4e-7 * np.pi


# Every physics module builds its force maps from an empty cache, as a fresh CI machine does.
pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")


def b_cuboid(p: np.ndarray, dims: tuple[float, float, float], j_t: float, centre: np.ndarray) -> np.ndarray:
    """[Conveyor8] Eqs. 4–6: field (T) outside a cuboid magnetised along z with polarisation ``j_t``."""
    x = p[..., 0] - centre[0]
    y = p[..., 1] - centre[1]
    z = p[..., 2] - centre[2]
    a, b, c = dims
    xs, ys, zs = (-a / 2, a / 2), (-b / 2, b / 2), (-c / 2, c / 2)

    def r(xi: float, yj: float, zk: float) -> np.ndarray:
        return np.sqrt((x - xi) ** 2 + (y - yj) ** 2 + (z - zk) ** 2)

    bx = np.zeros_like(x)
    by = np.zeros_like(x)
    bz = np.zeros_like(x)
    for k in (1, 2):
        zk = zs[k - 1]
        for m in (1, 2):
            s = (-1) ** (k + m)
            bx += s * np.log(((y - ys[0]) + r(xs[m - 1], ys[0], zk)) / ((y - ys[1]) + r(xs[m - 1], ys[1], zk)))
            by += s * np.log(((x - xs[0]) + r(xs[0], ys[m - 1], zk)) / ((x - xs[1]) + r(xs[1], ys[m - 1], zk)))
            for n in (1, 2):
                s3 = (-1) ** (k + n + m)
                bz += s3 * np.arctan((x - xs[n - 1]) * (y - ys[m - 1]) / ((z - zk) * r(xs[n - 1], ys[m - 1], zk)))
    return np.stack([bx, by, bz], axis=-1) * j_t / (4 * np.pi)


def _physics() -> PhysicsConfig:
    rig = load_rig(RIGS / "daa-2x2.toml")
    assert rig.physics is not None
    return rig.physics


@pytest.mark.slow
def test_magnet_force_matches_charge_model_surface_sum() -> None:
    ph = _physics()
    maps = forcemap.load_maps(ph)
    a, b, h = (d * MM for d in ph.mpm.dimensions_mm)
    half = ph.geometry.stroke_mm / 2 * MM
    centre = np.array([-half, -half, h / 2])  # grid point [0, 0]: the x-y- corner
    d = ph.geometry.fpm_center_distance_mm * MM
    zf = ph.geometry.fpm_z_center_mm * MM
    fdims = tuple(v * MM for v in ph.fpm.dimensions_mm)
    fpms = [np.array([sx * d, sy * d, zf]) for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1))]
    # Eq. 7: F = Σ_p σ_m(x_p) B_FPM(x_p) ΔA_p over the MPM's two pole faces (σ_m = ±J/µ0).
    n = 40
    u = (np.arange(n) + 0.5) / n - 0.5
    gx, gy = np.meshgrid(centre[0] + u * a, centre[1] + u * b, indexing="ij")
    d_area = (a / n) * (b / n)
    force = np.zeros(3)
    sigma_m = ph.mpm.polarization_t / MU0
    for face_z, sigma in ((centre[2] + h / 2, sigma_m), (centre[2] - h / 2, -sigma_m)):
        pts = np.stack([gx, gy, np.full_like(gx, face_z)], axis=-1)
        bsum = sum(b_cuboid(pts, fdims, -ph.fpm.polarization_t, c) for c in fpms)
        force += sigma * bsum.reshape(-1, 3).sum(axis=0) * d_area
    got = maps.magnetic_n[0, 0]
    # The FPMs pull the MPM into its corner ([DAA2x2] §2.1: four stable corners).
    assert force[0] < 0 and force[1] < 0
    np.testing.assert_allclose(got[:2], force[:2], rtol=0.02)
    assert abs(got[2] - force[2]) < 0.02 * abs(force[0])


@pytest.mark.slow
def test_lorentz_force_matches_thin_filament_integral() -> None:
    ph = _physics()
    maps = forcemap.load_maps(ph)
    a, b, h = (d * MM for d in ph.mpm.dimensions_mm)
    half = ph.geometry.stroke_mm / 2 * MM
    n_grid = maps.axis_m.size
    for ix, iy in ((0, 0), (n_grid - 1, n_grid // 2)):
        centre = np.array([maps.axis_m[ix], maps.axis_m[iy], h / 2])
        # Eq. 2: F_wire = I ∫ dl × B_MPM over thin filaments along y (the x coil), I = 1 A.
        seg = 4000
        length = 2 * ph.geometry.wire_half_length_mm * MM
        ys = -length / 2 + (np.arange(seg) + 0.5) * length / seg
        dl = np.array([0.0, length / seg, 0.0])
        f_wire = np.zeros(3)
        for off in ph.geometry.wire_offsets_mm:
            pts = np.stack([np.full(seg, off * MM), ys, np.full(seg, -ph.geometry.x_wire_depth_mm * MM)], axis=-1)
            bb = b_cuboid(pts, (a, b, h), ph.mpm.polarization_t, centre)
            f_wire += np.cross(dl, bb).sum(axis=0)
        f_mpm = -f_wire
        # the rig's sign rule: positive coil current pushes the MPM towards +x (checked at the centre)
        c_mid = np.array([0.0, 0.0, h / 2])
        mid = np.zeros(3)
        for off in ph.geometry.wire_offsets_mm:
            pts = np.stack([np.full(seg, off * MM), ys, np.full(seg, -ph.geometry.x_wire_depth_mm * MM)], axis=-1)
            mid -= np.cross(dl, b_cuboid(pts, (a, b, h), ph.mpm.polarization_t, c_mid)).sum(axis=0)
        if mid[0] < 0:
            f_mpm = -f_mpm
        got = maps.coil_x_n_per_a[ix, iy]
        np.testing.assert_allclose(got[[0, 2]], f_mpm[[0, 2]], rtol=0.02)
        assert abs(got[1]) < 1e-3 * abs(got[0])
    assert half > 0


def test_x_coil_pushes_harder_than_y_coil_because_its_wires_are_closer() -> None:
    ph = _physics()
    maps = forcemap.load_maps(ph)
    c = maps.axis_m.size // 2
    assert ph.geometry.x_wire_depth_mm < ph.geometry.y_wire_depth_mm
    assert maps.coil_x_n_per_a[c, c, 0] > maps.coil_y_n_per_a[c, c, 1] > 0


def test_maps_are_cached_by_parameters(tmp_path: Path) -> None:
    ph = _physics().model_copy(update={"force_map": ForceMapConfig(grid=5, magnet_mesh=3, wire_segments=50)})
    first = forcemap.load_maps(ph, directory=tmp_path)
    files = list(tmp_path.glob("forcemap-*.npz"))
    assert [f.name for f in files] == [f"forcemap-{first.key}.npz"]
    again = forcemap.load_maps(ph, directory=tmp_path)
    np.testing.assert_array_equal(again.magnetic_n, first.magnetic_n)
    other = ph.model_copy(update={"geometry": ph.geometry.model_copy(update={"y_wire_depth_mm": 0.3})})
    assert forcemap.map_key(other) != first.key
    forcemap.load_maps(other, directory=tmp_path)
    assert len(list(tmp_path.glob("forcemap-*.npz"))) == 2


def test_fpm_yaw_torque_is_a_small_negative_stiffness() -> None:
    """magpylib's FPM torque about z on a yawed MPM: linear in small angles, and destabilising.

    Attracting side magnets pull the square's corners towards them, so the FPMs alone would
    turn the MPM away from square (the walls keep it square): ``τ_z = −k ψ`` with ``k < 0``.
    """
    ph = load_rig(RIGS / "daa-2x2.toml").physics
    assert ph is not None
    k = forcemap.fpm_yaw_stiffness(ph)
    assert -6e-6 < k < -2e-6  # N·m/rad; the FPM hold (2 mN at 1 mm) gives 2e-6 N·m, 40× the torque at 0.01 rad
    assert forcemap.fpm_yaw_stiffness(ph) == k  # memoised
