"""The kernel's plate steps, one by one: a plate held by its resting MPMs, a plate sliding over them, plates
meeting plates, and which plate each MPM carries.

As in ``test_kernel.py``, each step of :mod:`daqctl.sim_backend.physics.kernel` is called on its own with a
hand-set state, on records a real plant built (daa-2x2: one plate on four MPMs; daa-4x4: two plates side by
side), and checked against the law its docstring states.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daqctl.rig.config import Rig, load_rig
from daqctl.sim_backend.physics import kernel
from daqctl.sim_backend.physics.plant import KernelRecords
from tests.unit.sim_backend.physics.test_kernel import _model, _records, _translating_plate

ROOT = Path(__file__).resolve().parents[4]
RIGS = ROOT / "deploy" / "rigs"
MM = 1e-3
UM = 1e-6

pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")


@pytest.fixture(scope="module")
def daa() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


@pytest.fixture(scope="module")
def two_plates() -> Rig:
    """daa-4x4: two 22 mm plates ("left", "right") side by side over the middle rows, 1.1 mm apart."""
    rig = load_rig(RIGS / "daa-4x4.toml")
    assert rig.physics is not None and [p.name for p in rig.physics.all_plates] == ["left", "right"]
    return rig


@pytest.fixture
def rec(daa: Rig) -> KernelRecords:
    return _records(daa)


@pytest.fixture
def rec2(two_plates: Rig) -> KernelRecords:
    return _records(two_plates)


def _under_one_plate(rec: KernelRecords) -> tuple[np.void, np.ndarray[Any, Any]]:
    """daa-2x2's four MPMs as the members of its plate, their scratch zeroed, their tops' levers at (±d, ±d).

    Returns the plate's work record and its member row. The levers are the MPMs' top centres about the
    plate's mass centre, d = 4.95 mm (a plate centred over the 9.9 mm square); MPM ``i`` sits at
    ``(±d, ±d)`` in the order (−, −), (+, −), (−, +), (+, +).
    """
    mw, pw = rec.mpm_work, rec.plate_work[0]
    mw[:] = np.zeros(1, dtype=mw.dtype)
    d = 4.95 * MM
    mw["arm"] = [(-d, -d), (d, -d), (-d, d), (d, d)]
    pw["members"] = 4
    pw["n_struct"] = 0.0  # on its MPMs, not tipped onto the structure
    pw["r_struct"] = 0.0
    return pw, np.arange(mw.shape[0], dtype=np.int64)


# ---- a still plate held by its quiet MPMs ------------------------------------------------------------------


def test_quiet_mpms_hold_a_still_plate_against_a_small_load_and_refuse_one_they_cannot_take(rec: KernelRecords) -> None:
    """:func:`quiet_mpms_hold`, plate not turning: the load one awake MPM puts on the plate is split over the
    three quiet ones in proportion to their plate discs; each share must lie inside its plate disc and be
    taken by its walls and glass (:func:`_mpm_can_take`)."""
    md = _model(rec, tilt_accel=(0.0, 0.0))  # no tilt: the awake MPM's impulse is the plate's only load
    pl, ps, ms, mw = _translating_plate(rec), rec.plate_state[0], rec.mpm_state, rec.mpm_work
    pw, row = _under_one_plate(rec)
    r = 1e-9  # each holder's plate disc μ N dt, N s

    def holds(push: float, glass: float = 10.0, seated: bool = False) -> bool:
        """MPM 0 awake, its plate contact's impulse ``push`` r along +x; MPMs 1–3 hold (glass disc ``glass`` r)."""
        mw["awake"] = [True, False, False, False]
        mw["p_plate"] = 0.0
        mw[0]["p_plate"] = (push * r, 0.0)
        mw["r_plate"] = r
        mw["r_glass"] = glass * r
        mw["side"] = (-1, 0) if seated else (0, 0)  # seated on its x− wall (gap 0) or free of its walls
        return bool(kernel.quiet_mpms_hold(md, pl, ps, pw, ms, mw, row))

    # the plate is pushed with −push r along x; each holder pushes it back with push r / 3 (the MPM gets −push r / 3)
    assert holds(0.0) and holds(2.9) and not holds(3.1)  # each share inside its plate disc r: push < 3
    assert holds(1.4, glass=0.5) and not holds(1.6, glass=0.5)  # a glass disc of 0.5 r under each: push < 1.5
    assert holds(1.6, glass=0.5, seated=True) and holds(2.9, glass=0.5, seated=True)  # pushed into their x− walls
    assert not holds(3.1, glass=0.5, seated=True)  # the plate disc still bounds what a holder can take
    assert holds(-1.4, glass=0.5, seated=True) and not holds(-1.6, glass=0.5, seated=True)  # pulled off the walls
    mw["awake"] = True  # no quiet MPM under the plate: nothing holds it
    assert not kernel.quiet_mpms_hold(md, pl, ps, pw, ms, mw, row)


def test_quiet_mpms_hold_a_turning_plate_only_when_each_takes_its_share_of_the_torque(rec: KernelRecords) -> None:
    """A turning plate: the holders also meet the torque of the load, spread as a rigid body's would be
    (∝ disc × lever about their centre), so one push off the plate's centre line asks more of some than a
    third.

    By hand, MPM 0 at (−d, −d) pushing the plate with −P x̂ (torque −dP about the mass centre); holders at
    (d, −d), (−d, d), (d, d), equal discs r: their centre is (d/3, d/3), the torque left about it is
    τ = 4dP/3, Σ r |lever|² = 16 d² r / 3, so each holder's share is (P/3, 0) + (P/4d) ẑ × lever:
    (2P/3, P/6), (P/6, −P/3), (P/6, P/6); together (P, 0) and a torque dP about the mass centre (the
    load balanced). The largest, √17 P / 6, must stay inside r: P < 6 r / √17 = 1.455 r (3 r without the turn).
    """
    md = _model(rec, tilt_accel=(0.0, 0.0))
    pl, ps, ms, mw = rec.plates[0], rec.plate_state[0], rec.mpm_state, rec.mpm_work
    assert pl["inv_inertia"] > 0.0
    pw, row = _under_one_plate(rec)
    r = 1e-9
    p_star = 6.0 * r / math.sqrt(17.0)

    def holds(push: float, plate: np.void) -> bool:
        mw["awake"] = [True, False, False, False]
        mw["p_plate"] = 0.0
        mw[0]["p_plate"] = (push, 0.0)  # the plate's impulse on MPM 0: the plate gets −push x̂
        mw["r_plate"] = r
        mw["r_glass"] = 10.0 * r
        return bool(kernel.quiet_mpms_hold(md, plate, ps, pw, ms, mw, row))

    # 1 % either side: the threshold is exact arithmetic (rounding ~1e-16 of it)
    assert holds(0.99 * p_star, pl) and not holds(1.01 * p_star, pl)
    assert holds(1.01 * p_star, _translating_plate(rec))  # the same push on a plate that cannot turn: held
    # by symmetry a push along +y from the same corner loads the mirror holder alike
    mw["p_plate"] = 0.0
    mw[0]["p_plate"] = (0.0, 1.01 * p_star)
    assert not kernel.quiet_mpms_hold(md, pl, ps, pw, ms, mw, row)


# ---- a plate sliding over pinned MPMs ------------------------------------------------------------------------


def _pinned_under_sliding_plate(rec: KernelRecords) -> tuple[np.void, np.void, np.ndarray[Any, Any]]:
    """Every MPM pinned under the plate, each carrying a quarter of its weight: plate disc μ_s N dt."""
    md, mpms, mw = rec.model[0], rec.mpms, rec.mpm_work
    pw, row = _under_one_plate(rec)
    weight = rec.plates[0]["mass"] * md["gravity"]
    mw["pinned"] = True
    mw["n_plate"] = weight / 4
    mw["r_plate"] = mpms["mu_s"][:, kernel.C_PLATE] * (weight / 4) * md["dt"]
    return md, pw, row


@pytest.mark.parametrize("turning", [False, True])
def test_a_plate_sliding_over_pinned_mpms_decelerates_by_mu_n_and_changes_momentum_by_the_impulses(
    rec: KernelRecords, turning: bool
) -> None:
    """:func:`sweep_pinned` in :func:`solve_plate_island`: the pinned MPMs are fixed supports; the plate's
    momentum changes by exactly the impulses they give it, and sliding (no stick) that is μ N dt each:
    the plate decelerates at μ g ([Conveyor8] Eq. 8 on the plate's contacts)."""
    md, pw, row = _pinned_under_sliding_plate(rec)
    mw, ck = rec.mpm_work, rec.integrator[0]
    pl = rec.plates[0] if turning else _translating_plate(rec)
    mu = rec.mpms["mu_s"][:, kernel.C_PLATE]
    assert np.all(mu == mu[0])  # daa-2x2: no friction spread, one μ for the four contacts
    v0, w0 = (1e-3, -2e-4), (0.05 if turning else 0.0)  # 1 mm/s: the plate slides (m v ≫ Σ μ N dt)
    pw["v"] = v0
    pw["w"] = w0
    mw["u"] = 0.0
    kernel.solve_plate_island(md, pl, pw, mw, row, ck)
    assert np.all(mw["u"] == 0.0)  # the pinned MPMs are not moved by the solve
    p = mw["p_plate"]  # the plate's impulse on each MPM; the MPM's on the plate is −p
    np.testing.assert_allclose(pl["mass"] * (pw["v"] - np.array(v0)), -p.sum(axis=0), rtol=1e-12, atol=1e-24)
    torque = (mw["arm"][:, 0] * p[:, 1] - mw["arm"][:, 1] * p[:, 0] + md["torsion_lever"] * mw["p_spin"]).sum()
    if turning:
        assert pl["inertia"] * (pw["w"] - w0) == pytest.approx(-torque, rel=1e-12)
    else:
        assert pw["w"] == 0.0
    # every contact slides: its impulse on the rim of its disc, |P|² + (T/r̄)² = (μ N dt)²
    rim = np.hypot(np.hypot(p[:, 0], p[:, 1]), mw["p_spin"])
    np.testing.assert_allclose(rim, mw["r_plate"], rtol=1e-12)
    if not turning:  # along the sliding direction, by μ g dt in all (Σ μ N = μ m g)
        dv = np.array(pw["v"]) - np.array(v0)
        # rtol: Δv = μ g dt ≈ 7e-5 m/s is the difference of two ~1e-3 m/s speeds: rounding ~2e-19 m/s, 3e-15 of it;
        # 1e-9 leaves room and is far below any change of the law (one contact's share is 0.25 of it)
        np.testing.assert_allclose(dv, -mu[0] * md["gravity"] * md["dt"] * np.array(v0) / np.hypot(*v0), rtol=1e-9)


def test_a_slow_plate_over_pinned_mpms_is_stopped_and_they_hold_it_only_if_their_glass_and_walls_can(
    rec: KernelRecords,
) -> None:
    """A plate whose momentum the pinned MPMs' discs can take stops; :func:`pinned_mpms_hold` then asks
    whether each MPM takes the plate's drag with its glass and walls still stuck."""
    md, pw, row = _pinned_under_sliding_plate(rec)
    mw, ck = rec.mpm_work, rec.integrator[0]
    pl = _translating_plate(rec)
    r_total = float(mw["r_plate"].sum())
    for direction in (1.0, -1.0):
        mw["p_plate"] = 0.0
        pw["v"] = (direction * 0.5 * r_total / pl["mass"], 0.0)  # half of what the discs take
        pw["w"] = 0.0
        kernel.solve_plate_island(md, pl, pw, mw, row, ck)
        assert abs(pw["v"][0]) < 1e-15 and pw["v"][1] == 0.0  # stopped: 1e-15 m/s is 6e-11 of its 18 µm/s
        assert mw["p_plate"][:, 0].sum() == pytest.approx(direction * 0.5 * r_total, rel=1e-12)
        drag = float(np.abs(mw["p_plate"][:, 0]).max())  # the largest drag on one MPM
        mw["side"] = (-1, -1)  # seated in their x−y− corners (gap 0)
        mw["gap_rate"] = 0.0
        mw["dv"] = 0.0
        mw["r_glass"] = 1.1 * drag
        assert kernel.pinned_mpms_hold(md, pw, mw, row)
        mw["r_glass"] = 0.9 * drag
        # dragged +x (off its x− wall) only the glass holds it; dragged −x the wall takes it
        assert kernel.pinned_mpms_hold(md, pw, mw, row) == (direction < 0)
        mw["pinned"][np.abs(mw["p_plate"][:, 0]) >= 0.5 * drag] = False  # the dragged ones awake: not checked
        assert kernel.pinned_mpms_hold(md, pw, mw, row)
        mw["pinned"] = True


# ---- plates meeting plates -----------------------------------------------------------------------------


def _place(rec2: KernelRecords, a: tuple[float, float, float], b: tuple[float, float, float]) -> None:
    """Plate poses (x mm, y mm, turn rad) of "left" (a) and "right" (b)."""
    for p, (x, y, th) in enumerate((a, b)):
        rec2.plate_state[p]["pos"] = (x * MM, y * MM)
        rec2.plate_state[p]["turn"] = th


def _gap(rec2: KernelRecords) -> tuple[float, tuple[float, float], tuple[float, float]]:
    pair = rec2.pairs[0]
    kernel._plate_gap(rec2.plates, rec2.plate_state, 0, 1, pair)
    return float(pair["gap"]), (float(pair["normal"][0]), float(pair["normal"][1])), tuple(pair["point"] / MM)


def test_the_gap_of_two_plates_side_by_side_its_normal_from_a_to_b_and_the_contact_on_the_seam(
    rec2: KernelRecords,
) -> None:
    """:func:`_plate_gap`: separating axes of two 22 mm squares; tolerance 1e-12 mm (rounding of mm-sized sums)."""
    assert tuple(rec2.pairs[0][["a", "b"]]) == (0, 1)
    tol = 1e-12
    _place(rec2, (3.3, 14.85, 0.0), (26.4, 14.85, 0.0))  # daa-4x4's start: 23.1 mm apart, 1.1 mm gap
    gap, n, pt = _gap(rec2)
    assert gap / MM == pytest.approx(1.1, abs=tol) and n == (1.0, 0.0)
    assert pt == pytest.approx((14.85, 14.85), abs=tol)  # midway across the gap, mid-edge
    _place(rec2, (3.3, 14.85, 0.0), (26.4, 19.85, 0.0))  # b 5 mm higher: the edges overlap over y 8.85..25.85
    gap, n, pt = _gap(rec2)
    assert gap / MM == pytest.approx(1.1, abs=tol) and n == (1.0, 0.0)
    assert pt == pytest.approx((14.85, 17.35), abs=tol)  # the middle of the shared stretch of the seam
    _place(rec2, (26.4, 14.85, 0.0), (3.3, 14.85, 0.0))  # b to the left of a: the normal still from a to b
    assert _gap(rec2)[1] == (-1.0, 0.0)
    _place(rec2, (3.3, 3.3, 0.0), (3.3, 27.0, 0.0))  # b above a: 23.7 mm, gap 1.7 mm along +y
    gap, n, pt = _gap(rec2)
    assert gap / MM == pytest.approx(1.7, abs=tol) and n == (0.0, 1.0) and pt == pytest.approx((3.3, 15.15), abs=tol)
    _place(rec2, (3.3, 14.85, 0.0), (26.4, 14.85, 0.0))
    rec2.plate_state[1]["pos"] = (3.3 * MM + 20.0 * MM, 14.85 * MM)  # 2 mm overlap: a negative gap
    assert _gap(rec2)[0] / MM == pytest.approx(-2.0, abs=tol)


def test_the_gap_of_turned_plates(rec2: KernelRecords) -> None:
    """Turned squares: one turned by θ meets the other with a corner, (D − 11 − 11 (cos θ + sin θ)) mm
    from it; both turned by θ face each other along (cos θ, sin θ), D cos θ − 22 mm apart, the contact
    halfway between their centres (symmetry)."""
    tol = 1e-12
    th, d = 0.05, 26.0  # 50 mrad, centres 26 mm apart along x
    _place(rec2, (0.0, 0.0, 0.0), (d, 0.0, th))
    gap, n, _ = _gap(rec2)
    assert gap / MM == pytest.approx(d - 11.0 - 11.0 * (math.cos(th) + math.sin(th)), abs=tol) and n == (1.0, 0.0)
    _place(rec2, (0.0, 0.0, th), (d, 0.0, th))
    gap, n, pt = _gap(rec2)
    assert gap / MM == pytest.approx(d * math.cos(th) - 22.0, abs=tol)
    assert n == pytest.approx((math.cos(th), math.sin(th)), abs=1e-15)
    assert pt == pytest.approx((d / 2, 0.0), abs=tol)


def _closing(rec2: KernelRecords, gap_um: float, dy_mm: float, speed: float) -> None:
    """The two plates ``gap_um`` apart along x (b ``dy_mm`` higher), closing at ``speed`` m/s each, turning."""
    _place(rec2, (3.3, 14.85, 0.0), (3.3 + 22.0 + gap_um * 1e-3, 14.85 + dy_mm, 0.0))
    pw = rec2.plate_work
    pw[0]["v"] = (speed, 0.3 * speed)
    pw[1]["v"] = (-speed, 0.0)
    pw[0]["w"] = 2.0
    pw[1]["w"] = -1.0
    pw["mode"] = kernel.HELD_BY_QUIET


def _momenta(rec2: KernelRecords) -> tuple[np.ndarray[Any, Any], float]:
    """Total linear momentum, and angular momentum about the origin (spin + orbital), of the plates."""
    pls, pst, pw = rec2.plates, rec2.plate_state, rec2.plate_work
    lin = (pls["mass"][:, None] * pw["v"]).sum(axis=0)
    orbit = pls["mass"] * (pst["pos"][:, 0] * pw["v"][:, 1] - pst["pos"][:, 1] * pw["v"][:, 0])
    return lin, float((pls["inertia"] * pw["w"] + orbit).sum())


def test_plates_closing_are_stopped_at_contact_with_momentum_conserved_and_the_touch_written_once(
    rec2: KernelRecords,
) -> None:
    """:func:`plate_contacts`: an inelastic, frictionless impulse at the contact point leaves the plates'
    normal speed there at −gap/dt (the gap closes in one step, never crossed); it acts on both plates equal
    and opposite at one point, so linear and angular momentum are conserved; the first touch is written down
    once, with its sample index and contact point."""
    md, pls, pst, pw, pairs, ck = (
        rec2.model[0],
        rec2.plates,
        rec2.plate_state,
        rec2.plate_work,
        rec2.pairs,
        rec2.integrator[0],
    )
    assert np.all(pls["inv_inertia"] > 0.0)  # daa-4x4's plates turn: the contact's lever counts
    dt = md["dt"]
    touches = np.zeros((4, 5))
    ck["touches"] = 0
    ck["sample"] = 7
    _closing(rec2, gap_um=0.5, dy_mm=5.0, speed=0.05)  # 1 µm a step against a 0.5 µm gap
    lin0, ang0 = _momenta(rec2)
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    pr = pairs[0]
    assert pr["p_n"] > 0.0 and pr["touching"] == 1
    assert tuple(pw["mode"]) == (kernel.SOLVED_WHOLE, kernel.SOLVED_WHOLE)  # their MPMs see the stopped plates
    # normal speed of b relative to a at the contact point (v + ω × r of each)
    n, pt = pr["normal"], pr["point"]
    ra, rb = pt - pst[0]["pos"], pt - pst[1]["pos"]
    va = pw[0]["v"] + pw[0]["w"] * np.array((-ra[1], ra[0]))
    vb = pw[1]["v"] + pw[1]["w"] * np.array((-rb[1], rb[0]))
    vn = float((vb - va) @ n)
    gap = float(pr["gap"])
    assert gap == pytest.approx(
        0.5 * UM, rel=1e-6
    )  # the 0.5 µm placed, from ~25 mm coordinates (rounding ~1e-11 of it)
    # exactly at the limit (the impulse is the one that stops it there): rounding only, 1e-9 of 5 cm/s
    assert vn == pytest.approx(-gap / dt, rel=1e-9) and vn >= -gap / dt * (1 + 1e-9)
    lin, ang = _momenta(rec2)
    np.testing.assert_allclose(lin, lin0, rtol=1e-12, atol=1e-20)
    assert ang == pytest.approx(ang0, rel=1e-12, abs=1e-22)
    assert ck["touches"] == 1
    np.testing.assert_array_equal(touches[0, :3], (7, 0, 1))
    np.testing.assert_array_equal(touches[0, 3:], pt)  # on the seam, mid-way along the shared edge
    assert touches[0, 4] == pytest.approx(17.35 * MM, abs=1e-15)
    # in contact over the next steps: no new touch
    ck["sample"] = 8
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    _closing(rec2, gap_um=0.2, dy_mm=5.0, speed=0.05)
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert ck["touches"] == 1 and np.all(touches[1] == 0.0)
    # plates separating stay free: no impulse
    _closing(rec2, gap_um=0.5, dy_mm=5.0, speed=-0.05)
    v_before = pw["v"].copy()
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert pr["p_n"] == 0.0 and np.array_equal(pw["v"], v_before)


def test_plates_far_apart_are_released_and_touch_again(rec2: KernelRecords) -> None:
    """Well apart (beyond the near-contact band), a pair is released; its next touch is written again."""
    md, pls, pst, pw, pairs, ck = (
        rec2.model[0],
        rec2.plates,
        rec2.plate_state,
        rec2.plate_work,
        rec2.pairs,
        rec2.integrator[0],
    )
    touches = np.zeros((4, 5))
    ck["touches"] = 0
    ck["sample"] = 3
    _closing(rec2, gap_um=0.5, dy_mm=0.0, speed=0.0)
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert pairs[0]["touching"] == 1 and ck["touches"] == 1
    _closing(rec2, gap_um=2.0 * kernel.NEAR_PLATE_M / UM, dy_mm=0.0, speed=0.0)
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert pairs[0]["touching"] == 0 and pairs[0]["p_n"] == 0.0
    ck["sample"] = 11
    _closing(rec2, gap_um=0.5, dy_mm=0.0, speed=0.0)
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert ck["touches"] == 2 and touches[1, 0] == 11


def test_plates_are_released_once_release_m_apart(rec2: KernelRecords) -> None:
    """A pair touches from its first step within TOUCH_M until it is RELEASE_M apart (kernel's docstring)."""
    md, pls, pst, pw, pairs, ck = (
        rec2.model[0],
        rec2.plates,
        rec2.plate_state,
        rec2.plate_work,
        rec2.pairs,
        rec2.integrator[0],
    )
    touches = np.zeros((4, 5))
    ck["touches"] = 0
    _closing(rec2, gap_um=0.5, dy_mm=0.0, speed=0.0)
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert pairs[0]["touching"] == 1
    _closing(rec2, gap_um=0.5 * kernel.RELEASE_M / UM, dy_mm=0.0, speed=0.0)  # 5 µm: still touching
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert pairs[0]["touching"] == 1
    _closing(rec2, gap_um=2.0 * kernel.RELEASE_M / UM, dy_mm=0.0, speed=0.0)  # 20 µm: released
    kernel.plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    assert pairs[0]["touching"] == 0


# ---- which plate each MPM carries ------------------------------------------------------------------------


@pytest.mark.parametrize(("seam_mm", "a6_plate", "covered_mm"), [(10.2, 0, 1.3), (9.6, 1, 1.3)])
def test_an_mpm_under_the_seam_of_two_plates_carries_the_one_covering_more_of_its_top(
    rec2: KernelRecords, seam_mm: float, a6_plate: int, covered_mm: float
) -> None:
    """:func:`_assign_plates` / :func:`refresh_support` on daa-4x4: the two plates touching along x = seam,
    over A6's 2 × 2 mm top (x 8.9..10.9 mm with the MPMs centred in their cavities). A6 goes to the plate
    covering more of it; A1–A4 and A13–A16 (tops at y = 0 and 29.7 mm, the plates over y 3.85..25.85) are
    under no plate (−1) and carry nothing; each plate's weight is carried by its own MPMs ([Conveyor8] Eq. 9)."""
    md, ms, mw, pw, pls, ck = (
        rec2.model[0],
        rec2.mpm_state,
        rec2.mpm_work,
        rec2.plate_work,
        rec2.plates,
        rec2.integrator[0],
    )
    ms["pos"] = 0.0
    _place(rec2, (seam_mm - 11.0, 14.85, 0.0), (seam_mm + 11.0, 14.85, 0.0))
    ms["support"] = 1.0  # stale loads, to be overwritten
    ck["support_valid"] = 0
    args = (md, rec2.mpms, ms, pls, rec2.plate_state, mw, pw, rec2.support_points, rec2.members, ck)
    assert kernel.refresh_support(*args)
    a6 = 5  # A<n> is index n − 1
    assert mw[a6]["plate"] == a6_plate
    assert mw[a6]["overlap"] == pytest.approx(covered_mm * MM * 2.0 * MM, rel=1e-9)  # 1e-9: mm sums' rounding
    left = sorted(int(i) for i in rec2.members[0][: pw[0]["members"]])
    right = sorted(int(i) for i in rec2.members[1][: pw[1]["members"]])
    core_left, core_right = {4, 8}, {6, 7, 10, 11}  # A5, A9 | A7, A8, A11, A12 (A10 shares A6's seam)
    assert core_left <= set(left) and core_right <= set(right) and not set(left) & set(right)
    assert (a6 in left) == (a6_plate == 0) and (a6 in right) == (a6_plate == 1)
    for i in range(ms.shape[0]):
        assert (mw[i]["plate"] == 0) == (i in left) and (mw[i]["plate"] == 1) == (i in right)
    outside = [0, 1, 2, 3, 12, 13, 14, 15]
    assert all(mw[i]["plate"] == -1 for i in outside)
    assert all(ms[i]["support"] == 0.0 for i in outside)  # no load on an MPM under no plate
    # "left"'s mass centre (x = seam − 11 mm) lies outside its MPMs' supports (x ≥ 0 and up to the seam): it tips
    # onto the structure, whose corners then carry part of it
    assert rec2.plate_state[0]["struct_force"].sum() > 0.0
    for p, members in ((0, left), (1, right)):  # force balance, Eq. 9: its MPMs and the structure carry its weight
        carried = sum(ms[i]["support"] for i in members) + rec2.plate_state[p]["struct_force"].sum()
        # tolerance: a support's force is k (h − gap) with h ≈ gap = 0.2 mm for the structure's corners, so
        # the rounding of h (2e-16 × 0.2 mm) times k = E A / H = 5.3e8 N/m is ~2e-11 N a support; 1e-10 N
        # is 2.5e-8 of the 4.1 mN weight
        assert carried == pytest.approx(pls[p]["mass"] * md["gravity"], rel=0.0, abs=1e-10)
