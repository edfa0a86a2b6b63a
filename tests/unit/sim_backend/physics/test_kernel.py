"""The kernel's named steps, one by one, on the records a daa-2x2 plant builds.

Each step of :mod:`daqctl.sim_backend.physics.kernel` is called on its own with a hand-set
state and checked against the law it implements (the paper's equation in its docstring).
The plant tests check what the steps do together.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daqctl.rig.config import Rig, load_rig
from daqctl.sim_backend.physics import kernel, records
from daqctl.sim_backend.physics.plant import ArrayPlant, KernelRecords

ROOT = Path(__file__).resolve().parents[4]
RIGS = ROOT / "deploy" / "rigs"

pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")


@pytest.fixture(scope="module")
def daa() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


def _records(rig: Rig) -> KernelRecords:
    """The records a plant builds for the rig's channels at its sample rate (nothing played yet)."""
    plant = ArrayPlant(rig)
    ch = tuple(rig.daq.channels)
    plant.on_played(0.0, rig.daq.sample_rate_hz, ch, np.zeros((len(ch), 0)))
    return plant.records


@pytest.fixture
def rec(daa: Rig) -> KernelRecords:
    return _records(daa)


def _model(rec: KernelRecords, **update: Any) -> np.void:
    md = rec.model.copy()
    for k, v in update.items():
        md[0][k] = v
    return md[0]


def _translating_plate(rec: KernelRecords) -> np.void:
    """The first plate's constants with its turn locked (``inv_inertia`` 0: ``rotation = false``)."""
    pl = rec.plates.copy()
    pl[0]["inv_inertia"] = 0.0
    pl[0]["inertia"] = 0.0
    return pl[0]


# ---- converters and coils ---------------------------------------------------------------------


def test_converter_lag_is_a_first_order_lag_that_saturates_and_settles(rec: KernelRecords) -> None:
    ch, cs, ck = rec.channels, rec.channel_state, rec.integrator[0]
    alpha = float(ch[0]["alpha"])
    assert 0.0 < alpha < 0.1  # 10 µs steps through a 0.5 ms lag
    cs["held"][0] = 3.0  # V on ao0: 3 A at 1 A/V
    cs["held"][1] = 25.0  # beyond the converter's 10 A
    drift, moved = kernel.converter_lag(ch, cs, ck)
    assert moved
    assert cs["current"][0] == pytest.approx(alpha * 3.0, rel=1e-12)
    assert cs["current"][1] == pytest.approx(alpha * 10.0, rel=1e-12)
    assert drift == pytest.approx(alpha * 10.0, rel=1e-12)  # the largest move from the rest's currents
    assert ck["settled"] == 0
    for n in range(2, 2000):
        kernel.converter_lag(ch, cs, ck)
        if n == 50:  # one time constant: 1 − 1/e of the way
            assert cs["current"][0] == pytest.approx(3.0 * (1 - (1 - alpha) ** 50), rel=1e-9)
    assert cs["current"][0] == 3.0 and cs["current"][1] == 10.0  # snapped to the target
    assert ck["settled"] == 1
    assert kernel.converter_lag(ch, cs, ck) == (10.0, False)  # on target: nothing moves (drift from rest 0 A)


def test_coil_currents_follow_the_wiring(rec: KernelRecords) -> None:
    cs, mpms, ms = rec.channel_state, rec.mpms.copy(), rec.mpm_state
    cs["current"] = np.arange(1.0, 1.0 + cs.shape[0])
    mpms[1]["coil_sign"][0] = -1
    mpms[2]["coil_channel"][1] = -1  # not wired
    kernel.coil_currents(mpms, cs, ms)
    for i in range(ms.shape[0]):
        for ax in range(2):
            c = mpms[i]["coil_channel"][ax]
            want = 0.0 if c < 0 else cs["current"][c] * mpms[i]["coil_sign"][ax]
            assert ms[i]["coil_current"][ax] == want
    assert ms[1]["coil_current"][0] < 0.0 and ms[2]["coil_current"][1] == 0.0


# ---- forces ----------------------------------------------------------------------------------------


def test_map_forces_is_bilinear_clamps_at_the_stroke_and_scales_with_the_currents(rec: KernelRecords) -> None:
    md = rec.model[0]
    n = rec.table.shape[0]
    axis = md["map_x0"] + md["map_dx"] * np.arange(n)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    table = np.empty((n, n, 9))
    for k in range(9):  # affine in x and y: bilinear interpolation is exact
        table[:, :, k] = (k + 1) * 1e-3 + (k - 4) * gx + (2 * k - 3) * gy
    out = np.zeros(3)
    x, y, ix, iy = 0.3 * axis[-1], -0.7 * axis[-1], 2.0, -1.5
    kernel.map_forces(table, md, x, y, ix, iy, out)
    for c in range(3):
        want = sum(s * ((k + 1) * 1e-3 + (k - 4) * x + (2 * k - 3) * y) for k, s in ((c, 1), (c + 3, ix), (c + 6, iy)))
        assert out[c] == pytest.approx(want, rel=1e-12, abs=1e-15)
    inside = np.zeros(3)
    kernel.map_forces(table, md, axis[-1], y, 0.0, 0.0, inside)
    kernel.map_forces(table, md, 2 * axis[-1], y, 0.0, 0.0, out)  # past the wall: the wall's value
    np.testing.assert_array_equal(out, inside)


def test_normal_forces_lift_the_mpm_off_the_glass_when_the_z_force_beats_weight_and_load(rec: KernelRecords) -> None:
    md, m, w = rec.model[0], rec.mpm_state[0], rec.mpm_work[0]
    weight = md["mpm_mass"] * md["gravity"]
    m["support"] = 1e-3
    w["plate"] = 0  # under the plate (what the first support solve finds on daa-2x2)
    kernel.normal_forces(md, m, w, -2e-4)  # pulled down: N_b = m g + S − F_z
    assert w["n_glass"] == pytest.approx(weight + 1e-3 + 2e-4) and w["n_plate"] == 1e-3
    kernel.normal_forces(md, m, w, weight + 3e-3)  # lifted: presses the plate with what is left
    assert w["n_glass"] == 0.0 and w["n_plate"] == pytest.approx(3e-3)
    kernel.normal_forces(md, m, w, 0.0)
    assert m["normal_glass"] == pytest.approx(weight + 1e-3)
    assert m["normal_glass_min"] == 0.0  # the jump stays visible until the history row
    w["plate"] = -1  # under no plate: a lifted MPM presses nothing
    kernel.normal_forces(md, m, w, weight + 3e-3)
    assert w["n_glass"] == 0.0 and w["n_plate"] == 0.0


def test_an_mpm_hitting_a_wall_rebounds_with_the_coefficient_of_restitution(rec: KernelRecords) -> None:
    md, m, w = rec.model[0], rec.mpm_state[0], rec.mpm_work[0]
    half = md["half_stroke"]
    m["pos"] = (half, 0.0)
    m["vel"] = (0.2, 0.0)
    w["dv"] = (0.0, 0.0)
    kernel.wall_contacts(md, m, w)
    assert w["side"][0] == 1 and w["side"][1] == 0  # the +x wall is a contact, the y walls are far
    cr = min(md["restitution"], md["weir_tallon_c"] * 0.2**-0.25) if md["collision_model"] == 1 else md["restitution"]
    assert m["vel"][0] == pytest.approx(-cr * 0.2)  # [DAA2x2] Eq. 4 with a static wall
    m["vel"] = (-0.2, 0.0)  # leaving the wall: no impact
    kernel.wall_contacts(md, m, w)
    assert m["vel"][0] == -0.2


def test_friction_discs_use_mu_s_while_stuck_and_the_stribeck_curve_while_slipping(rec: KernelRecords) -> None:
    md, m, w, ps = rec.model[0], rec.mpm_state[0], rec.mpm_work[0], rec.plate_state[0]
    mpm = rec.mpms.copy()[0]
    mpm["mu_s"] = (0.3, 0.8, 0.6)
    mpm["mu_k"] = (0.1, 0.5, 0.4)
    w["n_glass"], w["n_plate"] = 1e-3, 2e-3
    w["plate"] = 0  # under the plate (what the first support solve finds on daa-2x2)
    m["stuck"] = 1
    kernel.friction_discs(md, mpm, m, w, ps)
    assert w["r_glass"] == pytest.approx(0.3 * 1e-3 * md["dt"]) and w["r_plate"] == pytest.approx(0.8 * 2e-3 * md["dt"])
    assert w["mu_wall"] == 0.6
    m["stuck"] = 0
    m["vel"] = (0.05, 0.0)  # 50 mm/s, far above v0
    kernel.friction_discs(md, mpm, m, w, ps)
    v0, zeta = md["stribeck_v0"], md["stribeck_zeta"]
    mu_glass = 0.1 + 0.2 * math.exp(-zeta * (0.05 - v0))  # [DAA2x2] Eq. 3
    assert md["friction_model"] == kernel.MODEL_STRIBECK
    assert w["r_glass"] == pytest.approx(mu_glass * 1e-3 * md["dt"], rel=1e-12)
    coulomb = _model(rec, friction_model=kernel.MODEL_COULOMB)
    kernel.friction_discs(coulomb, mpm, m, w, ps)
    assert w["r_glass"] == pytest.approx(0.1 * 1e-3 * md["dt"])  # [Conveyor8] Eq. 8
    w["plate"] = -1  # under no plate: no plate contact, whatever its normal force
    kernel.friction_discs(coulomb, mpm, m, w, ps)
    assert w["r_plate"] == 0.0 and w["r_glass"] == pytest.approx(0.1 * 1e-3 * md["dt"])


def test_warm_start_clips_last_steps_impulses_to_this_steps_discs(rec: KernelRecords) -> None:
    md, m, w, pl = rec.model[0], rec.mpm_state[0], rec.mpm_work[0], rec.plates[0]
    assert pl["inv_inertia"] > 0.0  # daa-2x2's plate turns: the spin row is warm-started too
    m["p_glass"] = (3e-9, 4e-9)  # |P| = 5e-9 against a disc of 1e-9
    m["p_plate"] = (1e-10, 0.0)
    m["p_spin"] = 1e-8  # more than what sliding leaves of the plate's disc
    w["r_glass"], w["r_plate"] = 1e-9, 5e-10
    w["u"] = (0.0, 0.0)
    w["side"] = (0, 0)
    w["arm"] = (2e-3, -3e-3)  # the contact's lever about the plate's mass centre
    dvx, dvy, dw = kernel.warm_start(md, m, w, pl)
    assert w["p_glass"][0] == pytest.approx(0.6e-9) and w["p_glass"][1] == pytest.approx(0.8e-9)
    assert w["p_plate"][0] == 1e-10
    assert w["p_spin"] == pytest.approx(math.sqrt(5e-10**2 - 1e-10**2))  # the limit surface |P|² + (T/r̄)² ≤ (μN)²
    assert w["u"][0] == pytest.approx((0.6e-9 + 1e-10) * md["inv_mpm_mass"])
    assert dvx == pytest.approx(-1e-10 * pl["inv_mass"]) and dvy == 0.0
    # the plate takes the opposite impulse: its torque r × P about the mass centre plus the spin row's r̄ P_spin
    spin = w["arm"][0] * 0.0 - w["arm"][1] * 1e-10 + md["torsion_lever"] * w["p_spin"]
    assert dw == pytest.approx(-spin * pl["inv_inertia"], rel=1e-12) and dw != 0.0
    inv_m_slide = md["inv_mpm_mass"] + pl["inv_mass"] + (2e-3**2 + 3e-3**2) * pl["inv_inertia"]
    assert w["m_slide"] == pytest.approx(1.0 / inv_m_slide, rel=1e-12)  # the sliding rows' effective mass


# ---- the contact solve ----------------------------------------------------------------------------


def test_glass_sweep_stops_a_slow_mpm_and_only_brakes_a_fast_one(rec: KernelRecords) -> None:
    md, w = rec.model[0], rec.mpm_work[0]
    m_kg = md["mpm_mass"]
    w["p_glass"] = (0.0, 0.0)
    w["r_glass"] = 1.0  # anything
    ux, uy, change = kernel.sweep_glass(w, 1e-4, -2e-4, m_kg, md["inv_mpm_mass"], 0.0)
    assert abs(ux) < 1e-18 and abs(uy) < 1e-18  # stuck
    assert change == pytest.approx(m_kg * 3e-4)
    w["p_glass"] = (0.0, 0.0)
    w["r_glass"] = 1e-9  # μ N dt
    ux, _, _ = kernel.sweep_glass(w, 0.1, 0.0, m_kg, md["inv_mpm_mass"], 0.0)
    assert ux == pytest.approx(0.1 - 1e-9 / m_kg)  # slides, braked by μ N dt / m
    assert w["p_glass"][0] == pytest.approx(-1e-9)


def test_wall_sweep_stops_motion_into_the_wall_and_lets_the_mpm_leave(rec: KernelRecords) -> None:
    md, w = rec.model[0], rec.mpm_work[0]
    m_kg = md["mpm_mass"]
    w["side"] = (1, 0)
    w["gap_rate"] = (0.0, 0.0)
    w["p_wall_n"] = (0.0, 0.0)
    w["p_wall_t"] = (0.0, 0.0)
    w["mu_wall"] = 0.5
    ux, uy, _ = kernel.sweep_walls(w, 0.01, 0.001, m_kg, md["inv_mpm_mass"], 0.0)
    assert abs(ux) < 1e-15  # the wall stopped it
    assert w["p_wall_n"][0] == pytest.approx(m_kg * 0.01)
    assert abs(uy) < 1e-15  # and its friction (F_f3) the sliding along it (0.5 × N is enough)
    w["p_wall_n"] = (0.0, 0.0)
    w["p_wall_t"] = (0.0, 0.0)
    assert kernel.sweep_walls(w, -0.01, 0.0, m_kg, md["inv_mpm_mass"], 0.0) == (-0.01, 0.0, 0.0)  # no pull


def test_plate_sweep_conserves_momentum_and_sticks_mpm_to_plate(rec: KernelRecords) -> None:
    md, w = rec.model[0], rec.mpm_work[0]
    pl = _translating_plate(rec)  # the pair's effective mass
    m_kg, mp = md["mpm_mass"], pl["mass"]
    w["p_plate"] = (0.0, 0.0)
    w["r_plate"] = 1.0
    ux, _, vx, vy, wpl, _ = kernel.sweep_plate(md, pl, w, 0.02, 0.0, -0.001, 0.0, 0.0, 0.0)
    assert ux == pytest.approx(vx, abs=1e-15)  # one velocity: stuck
    assert m_kg * ux + mp * vx == pytest.approx(m_kg * 0.02 + mp * -0.001, rel=1e-12)
    assert vy == 0.0 and wpl == 0.0


def test_the_island_solve_holds_an_mpm_within_static_friction_and_lets_it_slide_beyond(rec: KernelRecords) -> None:
    """Gauss–Seidel over a plate and its one loaded MPM: stuck below μ N dt of applied impulse, braked by it above."""
    md, mw, pw, ck = rec.model[0], rec.mpm_work, rec.plate_work[0], rec.integrator[0]
    pl = _translating_plate(rec)
    mw[:] = np.zeros(1, dtype=mw.dtype)  # no contact but one MPM's glass
    dt, m_kg = md["dt"], md["mpm_mass"]
    r = 0.02 * 5e-4 * dt  # μ N dt
    row = np.zeros(mw.shape[0], dtype=np.int64)  # members: MPM 0 only
    pw["members"] = 1
    pw["r_struct"] = 0.0
    for push, slides in ((0.9, False), (1.5, True)):  # applied force over μ N
        mw[0]["r_glass"] = r
        mw[0]["p_glass"] = (0.0, 0.0)
        mw[0]["u"] = (push * r / m_kg, 0.0)  # the free velocity: applied impulse / m
        pw["v"] = (0.0, 0.0)
        pw["w"] = 0.0
        sweeps = ck["sweeps"]
        kernel.solve_plate_island(md, pl, pw, mw, row, ck)
        assert ck["sweeps"] > sweeps  # counted
        if slides:
            assert mw[0]["u"][0] == pytest.approx((push - 1.0) * r / m_kg)
        else:
            assert abs(mw[0]["u"][0]) < 1e-18
        assert tuple(pw["v"]) == (0.0, 0.0)  # no plate contact (r_plate 0): the plate is not touched


def test_an_mpm_alone_is_held_by_its_glass_within_mu_n_and_by_a_held_plate_within_the_plates_disc(
    rec: KernelRecords,
) -> None:
    """:func:`solve_mpm_alone`: glass, then (``held``) a plate held still as a second fixed friction disc."""
    md, w, ck = rec.model[0], rec.mpm_work[0], rec.integrator[0]
    m_kg = md["mpm_mass"]
    r_glass, r_plate = 1e-10, 4e-10  # μ N dt of each
    for held, push, u_after in (
        (False, 0.9, 0.0),  # the glass alone holds 0.9 of its disc
        (False, 1.5, 0.5 * r_glass / m_kg),  # and brakes by its disc beyond
        (True, 4.5, 0.0),  # with the held plate: up to r_glass + r_plate = 5e-10
        (True, 6.0, 1.0 * r_glass / m_kg),  # beyond both: braked by both discs
    ):
        rec.mpm_work[0] = np.zeros(1, dtype=rec.mpm_work.dtype)[0]  # (w views it)
        w["r_glass"], w["r_plate"] = r_glass, r_plate
        w["p_spin"] = 1.0  # any: a held plate does not turn, so its spin impulse is 0
        w["u"] = (push * r_glass / m_kg, 0.0)
        kernel.solve_mpm_alone(md, w, held, ck)
        assert w["u"][0] == pytest.approx(u_after, abs=1e-9 * r_glass / m_kg)  # tolerance: PGS_TOL / m ≈ 3e-10 m/s
        assert w["u"][1] == 0.0
        # Newton: the MPM's momentum changed by exactly the impulses of its contacts
        p_total = w["p_glass"][0] + (w["p_plate"][0] if held else 0.0)
        assert m_kg * (w["u"][0] - push * r_glass / m_kg) == pytest.approx(p_total, rel=1e-12, abs=1e-24)
        if held:
            assert w["p_spin"] == 0.0
            assert math.hypot(*w["p_plate"]) <= r_plate  # within the plate's disc
        else:
            assert tuple(w["p_plate"]) == (0.0, 0.0) and w["p_spin"] == 1.0  # no plate row


def test_the_held_plate_sweep_stops_an_mpm_against_the_plate_within_its_disc(rec: KernelRecords) -> None:
    """One :func:`sweep_held_plate` pass: the impulse ``−m u`` clipped to the plate's disc."""
    md, w = rec.model[0], rec.mpm_work[0]
    m_kg, inv_m = md["mpm_mass"], md["inv_mpm_mass"]
    w["p_plate"] = (0.0, 0.0)
    w["r_plate"] = 1e-9
    ux, uy, change = kernel.sweep_held_plate(w, 0.6e-9 / m_kg, -0.7e-9 / m_kg, m_kg, inv_m, 0.0)  # |m u| < r
    assert abs(ux) < 1e-15 and abs(uy) < 1e-15  # stopped against the plate
    assert change == pytest.approx(1.3e-9)
    w["p_plate"] = (0.0, 0.0)
    ux, uy, _ = kernel.sweep_held_plate(w, 3e-9 / m_kg, 4e-9 / m_kg, m_kg, inv_m, 0.0)  # |m u| = 5 r
    assert w["p_plate"][0] == pytest.approx(-0.6e-9) and w["p_plate"][1] == pytest.approx(-0.8e-9)  # on the rim
    assert ux == pytest.approx(2.4e-9 / m_kg) and uy == pytest.approx(3.2e-9 / m_kg)  # braked by r along u
    w["r_plate"] = 0.0  # no load on the plate contact: no row
    assert kernel.sweep_held_plate(w, 1.0, 2.0, m_kg, inv_m, 0.5) == (1.0, 2.0, 0.5)


def test_stick_states_count_an_impulse_strictly_inside_its_disc_as_stuck(rec: KernelRecords) -> None:
    """Per MPM: (glass and walls stuck, plate contact stuck); an impulse on its disc's rim is slipping."""
    md, mw = rec.model[0], rec.mpm_work
    w, m = mw[0], rec.mpm_state[0]

    def stuck(**fields: Any) -> tuple[bool, bool]:
        mw[0] = np.zeros(1, dtype=mw.dtype)[0]  # (w views it)
        w["r_glass"] = w["r_plate"] = 1e-9
        w["n_glass"] = w["n_plate"] = 1e-3
        w["mu_wall"] = 0.5
        for k, v in fields.items():
            w[k] = v
        return kernel.stick_states(md, m, w)  # type: ignore[no-any-return]

    assert stuck(p_glass=(0.5e-9, 0.0), p_plate=(0.0, 0.3e-9)) == (True, True)
    assert tuple(m["stuck"]) == (1, 1, 1)
    assert stuck(p_glass=(0.6e-9, 0.8e-9)) == (False, True)  # on the edge of its disc: slipping
    assert m["stuck"][kernel.C_GLASS] == 0 and m["stuck"][kernel.C_PLATE] == 1
    assert stuck(p_plate=(0.6e-9, 0.0), p_spin=0.8e-9) == (True, False)  # the limit surface |P|² + (T/r̄)²
    assert m["stuck"][kernel.C_PLATE] == 0
    # a wall whose friction is at μ_wall × its normal impulse: sliding along it
    assert stuck(side=(1, 0), p_wall_n=(2e-9, 0.0), p_wall_t=(1e-9, 0.0)) == (False, True)
    assert m["stuck"][kernel.C_WALL] == 0
    assert stuck(side=(1, 0), p_wall_n=(2e-9, 0.0), p_wall_t=(0.9e-9, 0.0)) == (True, True)
    # an unloaded contact (no normal force: the MPM jumped off the glass) does not count against rest
    assert stuck(n_glass=0.0, r_glass=0.0, p_glass=(0.0, 0.0)) == (True, True)
    assert m["stuck"][kernel.C_GLASS] == 0  # (it is not "stuck" either: next step starts it kinetic)
    lugre = _model(rec, friction_model=kernel.MODEL_LUGRE)
    assert stuck() == (True, True) and kernel.stick_states(lugre, m, w) == (False, False)  # no stick state


def test_a_resting_mpm_takes_a_push_into_its_wall_and_the_rest_with_its_glass_disc(rec: KernelRecords) -> None:
    """:func:`_mpm_can_take`: a seated wall pushes back (λ ≥ 0) without limit, never pulls; the glass takes
    what is left within its disc, the applied impulse of the step (``m dv``) included."""
    md, w = rec.model[0], rec.mpm_work[0]
    m_kg, dt, r = md["mpm_mass"], md["dt"], 1e-9  # r: the glass disc μ N dt, N s
    rec.mpm_work[0] = np.zeros(1, dtype=rec.mpm_work.dtype)[0]  # (w views it)
    w["r_glass"] = r
    w["side"] = (-1, 0)  # seated on its x− wall (the daa-2x2 start corner x−y−), no y wall
    w["gap_rate"] = (0.0, 0.0)

    def takes(ex: float, ey: float) -> bool:
        return bool(kernel._mpm_can_take(md, w, ex, ey))

    assert takes(-1e3 * r, 0.0)  # into the wall: the wall takes any push
    assert takes(0.9 * r, 0.0) and not takes(1.1 * r, 0.0)  # away from it: the glass alone, within its disc
    assert takes(0.0, 0.9 * r) and not takes(0.0, 1.1 * r)  # along the wall: the glass (the wall's friction left out)
    assert takes(-1e3 * r, 0.9 * r) and not takes(-1e3 * r, 1.1 * r)  # the wall takes x, the glass still y
    assert takes(0.6 * r, 0.6 * r) and not takes(0.75 * r, 0.75 * r)  # a disc, not a square: |0.85 r|, |1.06 r|
    w["gap_rate"] = (2.0 * kernel.SEATED_M / dt, 0.0)  # 2 nm off the wall: not seated, it would move into it
    assert not takes(-1.1 * r, 0.0) and takes(-0.9 * r, 0.0)
    w["gap_rate"] = (0.0, 0.0)
    w["dv"] = (0.0, 0.7 * r / m_kg)  # its own forces over the step: an applied impulse of 0.7 r along +y
    assert takes(0.0, 0.25 * r) and not takes(0.0, 0.35 * r) and takes(0.0, -1.6 * r)
    # the FPMs hold it into its wall with 5 r: a pull away from the wall is met by that hold, then by the glass
    w["dv"] = (-5.0 * r / m_kg, 0.0)
    assert takes(4.9 * r, 0.0) and takes(5.8 * r, 0.0) and not takes(6.2 * r, 0.0)


def test_a_resting_mpm_whose_currents_held_is_not_prepared_and_one_whose_current_moved_is(rec: KernelRecords) -> None:
    """:func:`wake_mpms`: a quiet MPM under a still plate with its currents held is left as it was (not solved,
    not prepared); one whose coil current drifted ``REST_DRIFT_A`` has its forces brought up to date and stays a
    support to check; one not at rest is solved. :func:`finish_step` then moves only the solved one."""
    md, mpms, ms, mw, ck = rec.model[0], rec.mpms, rec.mpm_state, rec.mpm_work, rec.integrator[0]
    pls, pst, pw, cs = rec.plates, rec.plate_state, rec.plate_work, rec.channel_state
    mw[:] = np.zeros(1, dtype=mw.dtype)  # every MPM under plate 0
    pst["still"] = 1
    ms["quiet"], ms["pinned"] = 1, 1
    ms["vel"] = 0.0
    ms["coil_current"] = (0.0, 0.0)
    ms["quiet_current"] = (0.0, 0.0)
    ms[1]["coil_current"] = (2.0 * kernel.REST_DRIFT_A, 0.0)  # its x current moved since it fell quiet
    ms[2]["coil_current"] = (0.5 * kernel.REST_DRIFT_A, 0.0)  # a drift under REST_DRIFT_A: held
    ms[3]["quiet"], ms[3]["pinned"] = 0, 0  # moving: solved
    mw["force"] = np.nan  # what prepare_mpm writes first (the map forces)
    kernel.wake_mpms(md, mpms, rec.table, ms, pls, pst, mw, False)
    for i in (0, 2):
        assert not mw[i]["awake"] and not mw[i]["fresh"] and not mw[i]["pinned"]
        assert np.all(np.isnan(mw[i]["force"]))  # not prepared
    assert not mw[1]["awake"] and mw[1]["fresh"] and not mw[1]["pinned"]  # a support of its still plate, to check
    want = np.zeros(3)
    kernel.map_forces(rec.table, md, ms[1]["pos"][0], ms[1]["pos"][1], 2.0 * kernel.REST_DRIFT_A, 0.0, want)
    np.testing.assert_array_equal(mw[1]["force"], want)  # its forces at the new current
    assert tuple(ms[1]["quiet_current"]) == (2.0 * kernel.REST_DRIFT_A, 0.0)  # the drift counts from here
    assert mw[3]["awake"] and np.all(np.isnan(mw[3]["force"]))  # solved (prepared by the solve, not here)
    kernel.wake_mpms(md, mpms, rec.table, ms, pls, pst, mw, True)  # the loads were solved again: every support
    assert mw[0]["fresh"] and np.all(np.isfinite(mw[0]["force"]))
    # the plate over them starts sliding: its resting MPMs become fixed supports (pinned), still not solved
    pst["still"] = 0
    kernel.wake_mpms(md, mpms, rec.table, ms, pls, pst, mw, False)
    assert all(mw[i]["pinned"] and not mw[i]["awake"] for i in (0, 1, 2)) and mw[3]["awake"]
    # finish_step integrates only the solved MPM
    pst["still"] = 1
    kernel.wake_mpms(md, mpms, rec.table, ms, pls, pst, mw, False)
    pw["mode"] = kernel.HELD_BY_QUIET
    mw[3]["u"] = (1e-3, 0.0)
    pos = ms["pos"].copy()
    kernel.finish_step(md, mpms, ms, pls, pst, mw, pw, cs, ck)
    np.testing.assert_array_equal(ms["pos"][:3], pos[:3])
    assert ms[3]["pos"][0] == pytest.approx(pos[3][0] + 1e-3 * md["dt"])
    assert all(ms[i]["quiet"] == 1 for i in (0, 1, 2)) and ms[3]["quiet"] == 0 and ck["rest"] == 0


# ---- motion, rest, input, history ---------------------------------------------------------------


def test_motion_keeps_each_mpm_in_its_cavity_and_turns_the_plate(rec: KernelRecords) -> None:
    md, mpms, ms, mw = rec.model[0], rec.mpms, rec.mpm_state, rec.mpm_work
    pl, ps, pw = rec.plates[0], rec.plate_state[0], rec.plate_work[0]
    half, dt = md["half_stroke"], md["dt"]
    mw["u"] = 0.0
    ms["pos"] = 0.0
    mw[0]["u"] = (1.0, 0.0)  # 10 µm in one step from a 100 µm wall: fine; 2 m/s would cross it
    mw[1]["u"] = (2.0 * half / dt, 0.0)
    pw["v"] = (1e-3, 0.0)
    pw["w"] = 0.1
    turn0, x0 = ps["turn"], ps["pos"][0]
    assert kernel.move_mpm(md, mpms[0], ms[0], mw[0]) and kernel.move_mpm(md, mpms[1], ms[1], mw[1])
    assert ms[0]["pos"][0] == pytest.approx(dt) and ms[1]["pos"][0] == half
    assert ms[0]["vel"][0] == 1.0  # the solved velocity is the new one (symplectic Euler)
    assert kernel.move_plate(md, pl, ps, pw)
    assert ps["pos"][0] == pytest.approx(x0 + 1e-3 * dt) and ps["turn"] == pytest.approx(turn0 + 0.1 * dt)
    assert ps["vel"][0] == 1e-3 and ps["turn_rate"] == 0.1
    mw["u"] = 0.0
    pw["v"] = (0.0, 0.0)
    pw["w"] = 0.0
    assert not kernel.move_mpm(md, mpms[0], ms[0], mw[0])
    assert not kernel.move_plate(md, pl, ps, pw)
    pw["w"] = 0.5 * kernel.V_REST / pl["half"][0]  # its edge turns slower than V_REST: still
    assert not kernel.move_plate(md, pl, ps, pw)
    pw["w"] = 2.0 * kernel.V_REST / pl["half"][0]
    assert kernel.move_plate(md, pl, ps, pw)
    turn = ps["turn"]
    assert not kernel.move_plate(md, _translating_plate(rec), ps, pw) and ps["turn"] == turn  # a plate that cannot turn


def test_an_mpm_is_pinned_then_quiet_after_quiet_steps_and_its_velocity_zeroed(rec: KernelRecords) -> None:
    """:func:`settle_mpm`: pinned (glass and walls at rest) at once when stuck, else after QUIET_STEPS slow steps;
    quiet when also its plate contact holds under a still plate."""
    m = rec.mpm_state[0]
    m["coil_current"] = (2.0, -1.0)
    m["quiet_steps"] = 0
    for _ in range(kernel.QUIET_STEPS - 1):
        m["vel"] = (1e-9, 0.0)
        kernel.settle_mpm(m, False, False, False, True)  # slow, but its contacts were slipping
        assert m["pinned"] == 0 and m["quiet"] == 0 and m["vel"][0] == 1e-9
    kernel.settle_mpm(m, False, False, False, True)  # the residual creep of a contact on its disc's edge
    assert m["pinned"] == 1 and m["quiet"] == 1
    assert tuple(m["vel"]) == (0.0, 0.0) and tuple(m["quiet_current"]) == (2.0, -1.0)
    kernel.settle_mpm(m, True, True, True, True)  # moving again
    assert m["pinned"] == 0 and m["quiet"] == 0 and m["quiet_steps"] == 0
    kernel.settle_mpm(m, False, True, True, True)  # slow with every contact stuck: at once
    assert m["pinned"] == 1 and m["quiet"] == 1
    kernel.settle_mpm(m, False, True, True, False)  # the plate over it moves: a fixed support only
    assert m["pinned"] == 1 and m["quiet"] == 0
    m["quiet_steps"] = 0
    kernel.settle_mpm(m, False, True, False, True)  # its plate contact slipped: pinned, not quiet
    assert m["pinned"] == 1 and m["quiet"] == 0


def test_finish_step_moves_only_the_awake_and_rests_when_every_mpm_is_quiet_and_every_plate_still(
    rec: KernelRecords,
) -> None:
    md, mpms, ms, mw, cs, ck = rec.model[0], rec.mpms, rec.mpm_state, rec.mpm_work, rec.channel_state, rec.integrator[0]
    pls, pst, pw = rec.plates, rec.plate_state, rec.plate_work
    cs["current"] = 2.0
    cs["rest_current"] = 0.0
    mw[:] = np.zeros(1, dtype=mw.dtype)  # every MPM a support that held (not awake, not pinned), under plate 0
    pw["mode"] = kernel.HELD_BY_QUIET
    pst["still"] = 1
    ms["quiet"] = 0
    pos = ms["pos"].copy()
    kernel.finish_step(md, mpms, ms, pls, pst, mw, pw, cs, ck)
    assert ck["rest"] == 1 and np.all(ms["quiet"] == 1) and np.all(cs["rest_current"] == 2.0)
    np.testing.assert_array_equal(ms["pos"], pos)  # nothing integrated
    mw[1]["awake"] = True  # one MPM solved this step, moving at 1 mm/s
    mw[1]["u"] = (1e-3, 0.0)
    kernel.finish_step(md, mpms, ms, pls, pst, mw, pw, cs, ck)
    assert ck["rest"] == 0 and ms[1]["quiet"] == 0 and ms[1]["pinned"] == 0
    assert ms[1]["pos"][0] == pytest.approx(pos[1][0] + 1e-3 * md["dt"])
    np.testing.assert_array_equal(ms["pos"][[0, 2, 3]], pos[[0, 2, 3]])
    mw[1]["awake"] = False
    pw["mode"] = kernel.SOLVED_WHOLE  # the plate solved and moving at 1 mm/s: no rest, its supports not quiet
    pw["v"] = (1e-3, 0.0)
    kernel.finish_step(md, mpms, ms, pls, pst, mw, pw, cs, ck)
    assert ck["rest"] == 0 and pst[0]["still"] == 0 and np.all(ms["quiet"] == 0)


def test_take_sample_steps_on_the_group_mean_and_skips_a_held_group(rec: KernelRecords) -> None:
    md = _model(rec, group=2)
    cs, ck = rec.channel_state, rec.integrator[0]
    nch = cs.shape[0]
    volts = np.zeros((nch, 4))
    volts[0] = (1.0, 3.0, 3.0, 3.0)
    assert not kernel.take_sample(md, volts, 0, cs, ck)
    assert kernel.take_sample(md, volts, 1, cs, ck)
    assert cs["held"][0] == 2.0  # the mean of the group
    ck["rest"], ck["settled"] = 1, 1
    assert not kernel.take_sample(md, volts, 2, cs, ck)
    assert kernel.take_sample(md, volts, 3, cs, ck)  # 3 V is not the held 2 V: a step
    assert cs["held"][0] == 3.0
    assert not kernel.take_sample(md, volts, 2, cs, ck)
    assert not kernel.take_sample(md, volts, 3, cs, ck)  # a whole group at the held input: skipped


def test_record_history_keeps_the_smallest_glass_normal_force_since_the_last_row(rec: KernelRecords) -> None:
    ms, pst = rec.mpm_state, rec.plate_state
    n = ms.shape[0]
    hp, hm, hc, hn = np.zeros((2, pst.shape[0], 2)), np.zeros((2, n, 2)), np.zeros((2, n, 2)), np.zeros((2, n))
    ms["normal_glass"] = 1e-3
    ms[0]["normal_glass_min"] = 0.0  # a jump since the last row
    kernel.record_history(ms, pst, 0, hp, hm, hc, hn)
    kernel.record_history(ms, pst, 1, hp, hm, hc, hn)
    assert hn[0, 0] == 0.0 and hn[0, 1] == 1e-3 and hn[1, 0] == 1e-3  # then the last step's again
    np.testing.assert_array_equal(hp[0], pst["pos"])
    np.testing.assert_array_equal(hm[1], ms["pos"])
    np.testing.assert_array_equal(hc[1], ms["coil_current"])


def test_a_centred_plate_weighs_equally_on_four_identical_mpms(daa: Rig) -> None:
    """[Conveyor8] Eqs. 9–13: a plate over the centroid of four MPMs loads each with a quarter of its weight."""
    assert daa.physics is not None
    centred = daa.model_copy(
        update={
            "physics": daa.physics.model_copy(
                update={"plate": daa.physics.plate.model_copy(update={"start_center_mm": (4.85, 4.85)})}
            )
        }
    )
    r = _records(centred)
    md, ps, ck = r.model[0], r.plate_state[0], r.integrator[0]
    args = (md, r.mpms, r.mpm_state, r.plates, r.plate_state, r.mpm_work, r.plate_work, r.support_points, r.members, ck)
    assert kernel.refresh_support(*args)
    weight = r.plates[0]["mass"] * md["gravity"]
    np.testing.assert_allclose(r.mpm_state["support"], weight / 4, rtol=1e-9)
    assert ck["support_solves"] == 1 and np.all(ps["struct_force"] == 0.0)
    assert r.plate_work[0]["members"] == 4 and sorted(r.members[0][:4]) == [0, 1, 2, 3]
    assert not kernel.refresh_support(*args)
    assert ck["support_solves"] == 1  # nothing moved: not solved again


def test_a_square_mpm_in_its_corner_touches_the_two_walls_of_that_corner(daa: Rig) -> None:
    assert daa.physics is not None
    yaw = daa.physics.yaw.model_copy(update={"enabled": True, "face_error_mrad": 0.0})
    plate = daa.physics.plate.model_copy(update={"rotation": False})
    r = _records(daa.model_copy(update={"physics": daa.physics.model_copy(update={"yaw": yaw, "plate": plate})}))
    md, mpm, m, w = r.model[0], r.mpms[0], r.mpm_state[0], r.mpm_work[0]
    assert md["yaw"] and tuple(m["pos"]) == (-md["half_stroke"], -md["half_stroke"])  # x−y−
    kernel.corner_contacts(md, mpm, m, w)
    walls = {(int(w["c_axis"][j]), float(w["c_side"][j])) for j in range(w["n_corner"])}
    assert w["n_corner"] == 4 and walls == {(0, -1.0), (1, -1.0)}  # two corners on each of x− and y−


# ---- shortcuts that must not change a bit ---------------------------------------------------------


def test_the_friction_disc_projection_skips_the_root_only_where_the_answer_cannot_change() -> None:
    """_clip_disc skips sqrt well inside the disc; near the rim and outside it must equal the plain formula."""
    rng = np.random.default_rng(13)
    r = 10.0 ** rng.uniform(-12, -6, 4000)
    scale = np.concatenate([1 + rng.uniform(-1e-9, 1e-9, 2000), rng.uniform(0, 2, 2000)])  # at the rim, anywhere
    ang = rng.uniform(0, 2 * np.pi, 4000)
    px, py = r * scale * np.cos(ang), r * scale * np.sin(ang)
    for x, y, rr in zip(px, py, r, strict=True):
        m = math.sqrt(x * x + y * y)
        want = ((x * (rr / m), y * (rr / m), True) if m > 0 else (0.0, 0.0, True)) if m > rr else (x, y, False)
        assert kernel._clip_disc(x, y, rr) == want
    assert kernel._clip_disc(0.0, 0.0, 0.0) == (0.0, 0.0, False)


def test_an_idle_coil_adds_nothing_to_the_map_force(rec: KernelRecords) -> None:
    md, table = rec.model[0], rec.table
    out0, out1 = np.zeros(3), np.zeros(3)
    kernel.map_forces(table, md, 3e-5, -7e-5, 2.5, 0.0, out0)
    kernel.map_forces(table, md, 3e-5, -7e-5, 2.5, 1e-300, out1)  # the same sum with the term computed
    np.testing.assert_array_equal(out0, out1)


def test_records_are_built_by_field_name_and_refuse_a_missing_or_unknown_one() -> None:
    ok = {"gain": 1.0, "offset": 0.0, "i_max": 10.0, "alpha": 0.5}
    rec = records.build(records.CHANNEL, [ok])
    assert rec[0]["i_max"] == 10.0 and rec[0]["alpha"] == 0.5
    with pytest.raises(KeyError, match="alpha"):
        records.build(records.CHANNEL, [{k: v for k, v in ok.items() if k != "alpha"}])
    with pytest.raises(KeyError, match="gian"):
        records.build(records.CHANNEL, [{**ok, "gian": 1.0}])


# ---- the shape of the kernel ----------------------------------------------------------------------


def test_no_kernel_function_is_longer_than_120_lines() -> None:
    tree = ast.parse((ROOT / "daqctl" / "sim_backend" / "physics" / "kernel.py").read_text(encoding="utf-8"))
    lengths = {f.name: f.end_lineno - f.lineno + 1 for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)}
    assert lengths and max(lengths.values()) <= 120, sorted(lengths.items(), key=lambda kv: -kv[1])[:3]
    assert lengths["advance"] <= 60
