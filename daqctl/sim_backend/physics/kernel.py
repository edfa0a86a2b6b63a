# mypy: disable-error-code="misc,untyped-decorator"
# (numba's @njit is untyped: "untyped-decorator" and "misc" are the only codes relaxed here.)
"""The integrator of the array and its plate: numba-compiled steps over the played samples.

:func:`advance` is the entry point (one call per played block); per integrator step it runs
named steps (converter lag, support forces, map forces, normal forces, friction and wall
contacts solved at velocity level by projected Gauss–Seidel, motion, rest test), each a
function below whose docstring cites the paper and equation it implements. The list of steps,
what each reads and writes, and why every numba function lives in this one file:
docs/physics.md, "The kernel, step by step", and docs/decisions/0004-one-file-numba-kernel.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from daqctl.sim_backend.physics.records import SUPPORT_POINT

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B1 = NDArray[np.bool_]
#: One record of :mod:`.records` (a numpy structured scalar, ``np.void``, whose fields numba reads by
#: name: numpy's stubs cannot type them), and an array of them.
Rec = Any
Recs = NDArray[np.void]

#: Speeds below this (m/s) count as rest for skipping quiescent steps.
V_REST = 1e-7
#: Steps with every speed below V_REST after which the state counts as at rest anyway.
QUIET_STEPS = 50
#: Impact speeds below this (m/s) stop instead of bouncing.
V_BOUNCE = 1e-4
#: Distance from a wall (m) within which it is a contact of the MPM.
WALL_NEAR = 2e-6
#: Plate or MPM travel (m) after which the support forces are solved again (10 µm: the load shifts by
#: well under 0.1 % of the plate weight per 10 µm on a 9.9 mm pitch).
SUPPORT_RESOLVE_M = 1e-5
PGS_ITERATIONS = 16
#: Sweep cap with MPM yaw on: corner contacts couple translation and rotation, and 16 sweeps leave
#: the y drift of a step sequence unconverged (daa-2x2, six +x steps: −4.2 µm at 16, −9.1 at 64, −9.4 at 256).
PGS_ITERATIONS_YAW = 64
#: A converter output this close to its target (A) counts as settled and snaps to it.
SETTLED_A = 1e-9
#: At rest, steps are skipped until some converter output has moved this far (A) since the
#: rest began (0.1 mA: a force change of ~0.2 µN, a thousandth of the friction that holds it).
REST_DRIFT_A = 1e-4
#: Gauss–Seidel stops when the impulses changed by less than this over a sweep, N·s.
PGS_TOL = 1e-11
#: An impulse strictly inside its disc by this fraction counts as stuck.
STICK_MARGIN = 1e-9
#: An MPM this close (m) to a wall rests on it: a push into the wall moves it by at most this much.
SEATED_M = 1e-9
#: Plates this close (m) are checked for contact every step (a plate moves well under 10 µm a step).
NEAR_PLATE_M = 5e-5
#: Plates this close (m) touch (a touch is reported once) ...
TOUCH_M = 1e-6
#: ... until they are this far apart again.
RELEASE_M = 1e-5

# how a plate was solved this step (PLATE_WORK.mode)
HELD_ASLEEP = 0  # still, every MPM under it quiet: nothing to solve
HELD_BY_QUIET = 1  # still, held by its quiet MPMs while the others were solved alone against it
SOLVED_WHOLE = 2  # Gauss–Seidel over the plate and every MPM under it
SLID_ON_PINNED = 3  # Gauss–Seidel over the plate and its awake MPMs, its pinned ones fixed supports

MODEL_COULOMB = 0
MODEL_STRIBECK = 1
MODEL_LUGRE = 2

# contact slots per MPM
C_GLASS = 0
C_PLATE = 1
C_WALL = 2

#: Every kernel function: cached on disk, numpy's float semantics (no ZeroDivisionError checks), and
#: no reference counting (``_nrt=False``). numba's refcount pruning cannot remove the increfs and
#: decrefs of an array argument passed to a helper with branches, and those atomic operations cost
#: ~90 ns a call (measured here), more than the helper itself: without the runtime the named
#: steps cost what one monolithic function did. The price: these functions allocate nothing (all
#: scratch lives in the plant's records; :func:`solve_support`, the public form of the support
#: solve, allocates its scratch in Python).
_JIT: dict[str, Any] = {"cache": True, "error_model": "numpy", "_nrt": False}
#: Small helpers of the hot loops are also inlined by numba itself (LLVM does not always, and a call
#: per contact and sweep costs as much as the contact).
_INLINE: dict[str, Any] = {**_JIT, "inline": "always"}


# ==== small maths =====================================================================================


@njit(**_INLINE)
def _clip_disc(px: float, py: float, r: float) -> tuple[float, float, bool]:
    """``(px, py)`` projected onto the disc of radius ``r`` (the friction cone at impulse level).

    Clearly inside (|P|² below r² by a margin far above rounding) needs no square root; near
    the rim and outside, |P| is taken as ``sqrt(px² + py²)``, so the answer is the same to the bit.
    """
    m2 = px * px + py * py
    if m2 < r * r * (1.0 - 1e-12):
        return px, py, False
    m = math.sqrt(m2)
    if m > r:
        if m > 0.0:
            s = r / m
            return px * s, py * s, True
        return 0.0, 0.0, True
    return px, py, False


@njit(**_INLINE)
def _clip(v: float, r: float) -> float:
    """``v`` clipped to ``[−r, r]``."""
    return min(max(v, -r), r)


@njit(**_JIT)
def _det3(m: F64) -> float:
    return float(
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )


@njit(**_JIT)
def _solve3(m: F64, r: F64, det: float) -> tuple[float, float, float]:
    """Cramer's rule for the 3×3 support system (symmetric, positive definite when it is called)."""
    x0 = (
        r[0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (r[1] * m[2, 2] - m[1, 2] * r[2])
        + m[0, 2] * (r[1] * m[2, 1] - m[1, 1] * r[2])
    ) / det
    x1 = (
        m[0, 0] * (r[1] * m[2, 2] - m[1, 2] * r[2])
        - r[0] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * r[2] - r[1] * m[2, 0])
    ) / det
    x2 = (
        m[0, 0] * (m[1, 1] * r[2] - r[1] * m[2, 1])
        - m[0, 1] * (m[1, 0] * r[2] - r[1] * m[2, 0])
        + r[0] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    ) / det
    return x0, x1, x2


@njit(**_INLINE)
def _mu_slip(model: int, mus: float, muk: float, v: float, v0: float, zeta: float) -> float:
    """Friction coefficient of a slipping contact at relative speed ``v``."""
    if model == MODEL_STRIBECK:
        # Bengisu–Akay ([DAA2x2] Eq. 3): F_c + (F_s − F_c) e^{−ζ(|v| − v0)} above v0. Below v0
        # Eq. 3's parabola (0 at rest, F_s at v0) is a smooth stand-in for stiction; here the
        # velocity-level stick test is the stiction, so a contact that slow may hold up to F_s
        # (taking the parabola literally, a contact could never stick again).
        if v < v0 or mus == muk:  # (μ_s = μ_k: the curve is flat, and e^{…} ≤ 1 adds exactly 0)
            return mus
        return muk + (mus - muk) * math.exp(-zeta * (v - v0))
    return muk


@njit(**_INLINE)
def _mu(md: Rec, stuck: int, mus: float, muk: float, v: float) -> float:
    """μ of a contact this step: μ_s while it sticks, else the kinetic law at the last step's speed."""
    if stuck == 1:
        return mus
    mu: float = _mu_slip(md.friction_model, mus, muk, v, md.stribeck_v0, md.stribeck_zeta)
    return mu


# ==== converters and coils ============================================================================


@njit(**_INLINE)
def converter_lag(chans: Recs, cs: Recs, ck: Rec) -> tuple[float, bool]:
    """Advance every converter by one step; the largest drift from the current rest (A), and whether any output moved.

    The V→A converter ([DAA2x2] §4.1: ±10 A current sources) outputs ``gain·V + offset``,
    saturated at its maximum (the input: the held group mean ``cs.held``), through a first-order
    lag ``I += α (I* − I)`` with ``α = 1 − e^{−dt/τ}`` (the exact discretisation of
    τ İ = I* − I for a held input). An output within ``SETTLED_A`` of its target snaps to it;
    ``ck.settled`` says whether all did. An output on its target stays there (the update would
    add α × 0), so it is not computed.
    """
    drift = 0.0
    moved = False
    ck.settled = 1
    for c in range(cs.shape[0]):
        ch = chans[c]
        target = ch.gain * cs[c].held + ch.offset
        if target > ch.i_max:
            target = ch.i_max
        if target < -ch.i_max:
            target = -ch.i_max
        cur = cs[c].current
        if cur != target:
            cur += ch.alpha * (target - cur)
            if abs(target - cur) < SETTLED_A:
                cur = target
            else:
                ck.settled = 0
            cs[c].current = cur
            moved = True
        d = abs(cur - cs[c].rest_current)
        if d > drift:
            drift = d
    return drift, moved


@njit(**_INLINE)
def rest_targets(chans: Recs, cs: Recs) -> float:
    """At the start of a rest with converters still settling: each output's target, and the drift of those on it.

    The held input does not change through the rest, so neither does a target (:func:`converter_lag`'s,
    kept in ``cs.target``), nor the drift of an output already on it: only the outputs still moving
    need a step's work (:func:`rest_lag`).
    """
    still = 0.0
    for c in range(cs.shape[0]):
        ch = chans[c]
        target = ch.gain * cs[c].held + ch.offset
        if target > ch.i_max:
            target = ch.i_max
        if target < -ch.i_max:
            target = -ch.i_max
        cs[c].target = target
        if cs[c].current == target:
            still = max(still, abs(target - cs[c].rest_current))
    return still


@njit(**_INLINE)
def rest_lag(chans: Recs, cs: Recs, ck: Rec, still: float) -> tuple[float, bool, float]:
    """:func:`converter_lag` through a rest (targets from :func:`rest_targets`): the same outputs, drift and settling.

    ``still``: the largest drift of the outputs on their targets; returned updated with those that
    reached theirs this step.
    """
    drift = still
    moved = False
    ck.settled = 1
    for c in range(cs.shape[0]):
        target = cs[c].target
        cur = cs[c].current
        if cur == target:
            continue
        cur += chans[c].alpha * (target - cur)
        if abs(target - cur) < SETTLED_A:
            cur = target
        else:
            ck.settled = 0
        cs[c].current = cur
        moved = True
        d = abs(cur - cs[c].rest_current)
        if cur == target:
            still = max(still, d)
        drift = max(drift, d)
    return drift, moved, still


@njit(**_INLINE)
def coil_currents(mpms: Recs, cs: Recs, ms: Recs) -> None:
    """Each coil's current: its channel's converter output times its wiring sign (0 when unwired)."""
    for i in range(ms.shape[0]):
        for ax in range(2):
            ch = mpms[i].coil_channel[ax]
            ms[i].coil_current[ax] = cs[ch].current * mpms[i].coil_sign[ax] if ch >= 0 else 0.0


# ==== support forces ([Conveyor8] Eqs. 9–13) ===============================================================


def solve_support(
    px: float,
    py: float,
    half_w: float,
    half_h: float,
    weight: float,
    sx: F64,
    sy: F64,
    s_ok: B1,
    k_mpm: float,
    gap: float,
    out_mpm: F64,
    out_struct: F64,
    cos_t: float = 1.0,
    sin_t: float = 0.0,
) -> int:
    """Support forces on a rigid plate ([Conveyor8] Eqs. 9–13, generalised to any layout).

    The plate is a rigid plane over elastic MPMs (Hooke, Eq. 13: equal stiffness), so
    each compression is ``Δl_i = h + a·dx_i + b·dy_i`` (the coplanarity of Eq. 12) and
    force and moment balance about the mass centre (Eqs. 9–11) fix ``h, a, b``. Unilateral
    contacts: an MPM that would pull loses contact (active set). When the mass centre
    leaves the supporting MPMs the plate tips until its edge touches the structure,
    ``gap`` (the MPM protrusion) below; those touch points join as stiff supports.

    Args:
        px, py: Mass centre, m. half_w, half_h: Plate half sizes, m.
        sx, sy: Support point of each MPM (overlap centroid), m; s_ok: whether it is under the plate.
        out_mpm: Force on each MPM, N. out_struct: (4,) forces at the plate's corners on the structure, N.
        cos_t, sin_t: The plate's turn about z (its corners turn with it).

    Returns:
        Number of MPMs in contact.
    """
    # (a Python wrapper: the scratch's dtype is then an argument of the compiled function, so an
    # edit of records.py recompiles it)
    sp = np.zeros(sx.shape[0] + 4, dtype=SUPPORT_POINT)
    args = (px, py, half_w, half_h, weight, sx, sy, s_ok, k_mpm, gap, out_mpm, out_struct, cos_t, sin_t)
    return int(_solve_support(*args, sp, np.zeros((3, 3)), np.zeros(3)))


@njit(**_JIT)
def _solve_support(
    px: float,
    py: float,
    half_w: float,
    half_h: float,
    weight: float,
    sx: F64,
    sy: F64,
    s_ok: B1,
    k_mpm: float,
    gap: float,
    out_mpm: F64,
    out_struct: F64,
    cos_t: float,
    sin_t: float,
    sp: Recs,
    mat: F64,
    rhs: F64,
) -> int:
    """:func:`solve_support` on the caller's scratch: ``sp`` one support point per MPM then the
    plate's four corners (:data:`SUPPORT_POINT`), ``mat`` (3, 3) and ``rhs`` (3,)."""
    n = sx.shape[0]
    tot = n + 4
    dxs = sp["dx"]
    dys = sp["dy"]
    gaps = sp["gap"]
    active = sp["active"]
    for i in range(n):
        dxs[i] = sx[i] - px
        dys[i] = sy[i] - py
        gaps[i] = 0.0
        active[i] = s_ok[i]
    _corner_supports(half_w, half_h, cos_t, sin_t, gap, n, dxs, dys, gaps, active)
    h, a, b = _support_active_set(weight, k_mpm, n, s_ok, dxs, dys, gaps, active, mat, rhs)
    touching = 0
    for j in range(tot):
        f = 0.0
        if active[j]:
            f = k_mpm * (h + a * dxs[j] + b * dys[j] - gaps[j])
            if f < 0.0:
                f = 0.0
        if j < n:
            out_mpm[j] = f
            if f > 0.0:
                touching += 1
        else:
            out_struct[j - n] = f
    return touching


@njit(**_JIT)
def _corner_supports(
    half_w: float,
    half_h: float,
    cos_t: float,
    sin_t: float,
    gap: float,
    n: int,
    dxs: F64,
    dys: F64,
    gaps: F64,
    active: B1,
) -> None:
    """The plate's four corners (turned with it) as supports on the structure, ``gap`` below the MPM tops."""
    cx = (-1.0, 1.0, 1.0, -1.0)
    cy = (-1.0, -1.0, 1.0, 1.0)
    for j in range(4):
        if sin_t == 0.0:
            dxs[n + j] = cx[j] * half_w
            dys[n + j] = cy[j] * half_h
        else:
            dxs[n + j] = cos_t * cx[j] * half_w - sin_t * cy[j] * half_h
            dys[n + j] = sin_t * cx[j] * half_w + cos_t * cy[j] * half_h
        gaps[n + j] = gap
        active[n + j] = False


@njit(**_JIT)
def _support_active_set(
    weight: float, k_mpm: float, n: int, s_ok: B1, dxs: F64, dys: F64, gaps: F64, active: B1, mat: F64, rhs: F64
) -> tuple[float, float, float]:
    """The plane ``h + a dx + b dy`` over the active supports (Eqs. 9–12), by an active-set loop.

    Least squares of the active compressions against the weight (force and moment balance);
    the most stretched active support is dropped, then the most compressed inactive one added,
    until neither exists; with fewer than three non-collinear supports the structure's corners
    join (the plate tips onto the structure).
    """
    tot = dxs.shape[0]
    h = 0.0
    a = 0.0
    b = 0.0
    for _ in range(4 * tot):
        mat[:, :] = 0.0
        rhs[:] = 0.0
        rhs[0] = weight / k_mpm
        cnt = 0
        for j in range(tot):
            if active[j]:
                cnt += 1
                v1 = dxs[j]
                v2 = dys[j]
                mat[0, 0] += 1.0
                mat[0, 1] += v1
                mat[0, 2] += v2
                mat[1, 1] += v1 * v1
                mat[1, 2] += v1 * v2
                mat[2, 2] += v2 * v2
                rhs[0] += gaps[j]
                rhs[1] += gaps[j] * v1
                rhs[2] += gaps[j] * v2
        mat[1, 0] = mat[0, 1]
        mat[2, 0] = mat[0, 2]
        mat[2, 1] = mat[1, 2]
        scale = mat[0, 0] * mat[1, 1] * mat[2, 2] + 1e-300
        det = _det3(mat) if cnt >= 3 else 0.0
        if cnt < 3 or abs(det) < 1e-9 * abs(scale):
            added = False
            for j in range(n, tot):
                if not active[j]:
                    active[j] = True
                    added = True
            if added:
                continue
            break
        h, a, b = _solve3(mat, rhs, det)
        worst = -1
        worst_v = 0.0
        for j in range(tot):
            d = h + a * dxs[j] + b * dys[j] - gaps[j]
            if active[j] and d < worst_v:
                worst_v = d
                worst = j
        if worst >= 0:
            active[worst] = False
            continue
        worst_v = 1e-15
        for j in range(tot):
            d = h + a * dxs[j] + b * dys[j] - gaps[j]
            if (not active[j]) and d > worst_v and (j >= n or s_ok[j]):
                worst_v = d
                worst = j
        if worst >= 0:
            active[worst] = True
            continue
        break
    return h, a, b


@njit(**_INLINE)
def _support_moved(pls: Recs, ms: Recs, pst: Recs, ck: Rec) -> bool:
    """Whether a plate or an MPM moved (or a plate turned) ``SUPPORT_RESOLVE_M`` since the last solve."""
    r = SUPPORT_RESOLVE_M
    moved: bool = ck.support_valid == 0
    for p in range(pst.shape[0]):
        ps = pst[p]
        if abs(ps.pos[0] - ps.support_pos[0]) > r or abs(ps.pos[1] - ps.support_pos[1]) > r:
            moved = True
        # a turn of SUPPORT_RESOLVE_M over the plate's half diagonal moves its corners as far
        if pls[p].inv_inertia > 0.0 and abs(ps.turn - ps.support_turn) * pls[p].corner_lever > r:
            moved = True
    for i in range(ms.shape[0]):
        if abs(ms[i].pos[0] - ms[i].support_pos[0]) > r or abs(ms[i].pos[1] - ms[i].support_pos[1]) > r:
            moved = True
    return moved


@njit(**_JIT)
def _support_overlap(
    md: Rec, cav: F64, pos: F64, px: float, py: float, phw: float, phh: float, th: float
) -> tuple[float, float, float]:
    """Where a plate rests on one MPM: the centroid of its top's overlap with the plate, and the overlap's area (m²)."""
    cxi = cav[0] + pos[0]
    cyi = cav[1] + pos[1]
    mhx = md.mpm_half[0]
    mhy = md.mpm_half[1]
    if th == 0.0:
        lo_x = max(cxi - mhx, px - phw)
        hi_x = min(cxi + mhx, px + phw)
        lo_y = max(cyi - mhy, py - phh)
        hi_y = min(cyi + mhy, py + phh)
        area = max(hi_x - lo_x, 0.0) * max(hi_y - lo_y, 0.0)
        return 0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y), area
    # in the plate's frame (the MPM's square taken as aligned with it: a few mrad), centroid back in the array's
    ct = math.cos(th)
    sn = math.sin(th)
    pu = ct * (cxi - px) + sn * (cyi - py)
    pv = -sn * (cxi - px) + ct * (cyi - py)
    lo_u = max(pu - mhx, -phw)
    hi_u = min(pu + mhx, phw)
    lo_v = max(pv - mhy, -phh)
    hi_v = min(pv + mhy, phh)
    uc = 0.5 * (lo_u + hi_u)
    vc = 0.5 * (lo_v + hi_v)
    area = max(hi_u - lo_u, 0.0) * max(hi_v - lo_v, 0.0)
    return px + ct * uc - sn * vc, py + sn * uc + ct * vc, area


@njit(**_JIT)
def _assign_plates(md: Rec, mpms: Recs, ms: Recs, pls: Recs, pst: Recs, mw: Recs, pw: Recs, members: I64) -> None:
    """Which plate rests on each MPM, and each plate's members: the plate covering most of the MPM's top.

    Plates never overlap (they are stopped at contact), but a 2 × 2 mm top under the seam of two
    touching plates can lie under both: it carries the one covering more of it.
    """
    for p in range(pst.shape[0]):
        pw[p].members = 0
    for i in range(ms.shape[0]):
        w = mw[i]
        w.plate = -1
        w.overlap = 0.0
        for p in range(pst.shape[0]):
            ps = pst[p]
            sx, sy, area = _support_overlap(
                md, mpms[i].cavity, ms[i].pos, ps.pos[0], ps.pos[1], pls[p].half[0], pls[p].half[1], ps.turn
            )
            if area > w.overlap:
                w.plate = p
                w.overlap = area
                w.support_at[0] = sx
                w.support_at[1] = sy
        if w.plate >= 0:
            p = w.plate
            members[p, pw[p].members] = i
            pw[p].members += 1


@njit(**_JIT)
def refresh_support(
    md: Rec, mpms: Recs, ms: Recs, pls: Recs, pst: Recs, mw: Recs, pw: Recs, sp: Recs, members: I64, ck: Rec
) -> bool:
    """Each plate's weight on the MPMs under it and on the structure ([Conveyor8] Eqs. 9–13), when anything moved.

    As a plate moves, MPMs come under its footprint and leave it: each MPM carries the plate
    covering most of its top (at that overlap's centroid), an MPM under no plate carries
    nothing, and each plate's load is solved over its own MPMs (3–9 under a 22 mm plate on the
    9.9 mm pitch; fewer than three, or a mass centre outside them: the plate tips onto the
    structure). Solved again once a plate or an MPM has moved ``SUPPORT_RESOLVE_M``. Writes
    ``ms[i].support``, ``pst[p].struct_force``; returns whether it solved (the loads changed).
    """
    if not _support_moved(pls, ms, pst, ck):
        return False
    _assign_plates(md, mpms, ms, pls, pst, mw, pw, members)
    for i in range(ms.shape[0]):
        mw[i].support_n = 0.0
    for p in range(pst.shape[0]):
        ps = pst[p]
        for i in range(ms.shape[0]):
            mw[i].support_ok = mw[i].plate == p
        th = ps.turn
        ck.support_solves += 1
        _solve_support(
            ps.pos[0],
            ps.pos[1],
            pls[p].half[0],
            pls[p].half[1],
            pls[p].mass * md.gravity,
            mw["support_at"][:, 0],
            mw["support_at"][:, 1],
            mw["support_ok"],
            md.support_stiffness,
            md.protrusion,
            mw["support_n"],
            pw[p].struct_n,
            math.cos(th),
            math.sin(th),
            sp,
            pw[p].support_mat,
            pw[p].support_rhs,
        )
        # _solve_support wrote 0 for the MPMs not under this plate: keep what their own plate put on them
        for i in range(ms.shape[0]):
            if mw[i].plate == p:
                ms[i].support = mw[i].support_n
        for j in range(4):
            ps.struct_force[j] = pw[p].struct_n[j]
        ps.support_pos[0] = ps.pos[0]
        ps.support_pos[1] = ps.pos[1]
        ps.support_turn = th
    for i in range(ms.shape[0]):
        if mw[i].plate < 0:
            ms[i].support = 0.0
        ms[i].support_pos[0] = ms[i].pos[0]
        ms[i].support_pos[1] = ms[i].pos[1]
    ck.support_valid = 1
    return True


# ==== forces and free motion of each MPM ================================================================


@njit(**_INLINE)
def map_forces(table: F64, md: Rec, x: float, y: float, ix: float, iy: float, out: F64) -> None:
    """Force on an MPM at (x, y): its FPMs + ``ix`` × x coil + ``iy`` × y coil, N (x, y, z).

    The FPM force ([Conveyor8] Eq. 7, [DAA2x2] Eq. 1: the charge model summed over the MPM's
    pole faces) and each coil's Lorentz force per ampere ([Conveyor8] Eq. 3, [DAA2x2] Eq. 2:
    ``I ∫ dl × B``) are tabulated over the stroke by :mod:`.forcemap`, components ``[0:3]``,
    ``[3:6]``, ``[6:9]`` of the (n, n, 9) ``table``; bilinear between grid points.
    """
    n = table.shape[0]
    fx = (x - md.map_x0) / md.map_dx
    fy = (y - md.map_x0) / md.map_dx
    fx = min(max(fx, 0.0), n - 1.0)
    fy = min(max(fy, 0.0), n - 1.0)
    i = min(int(fx), n - 2)
    j = min(int(fy), n - 2)
    tx = fx - i
    ty = fy - j
    w00 = (1.0 - tx) * (1.0 - ty)
    w10 = tx * (1.0 - ty)
    w01 = (1.0 - tx) * ty
    w11 = tx * ty
    for c in range(3):
        v = 0.0
        for k, s in ((c, 1.0), (c + 3, ix), (c + 6, iy)):
            if s == 0.0:
                continue  # an idle coil: adding 0 × its force changes nothing
            v += s * (
                w00 * table[i, j, k]
                + w10 * table[i + 1, j, k]
                + w01 * table[i, j + 1, k]
                + w11 * table[i + 1, j + 1, k]
            )
        out[c] = v


@njit(**_INLINE)
def normal_forces(md: Rec, m: Rec, w: Rec, fz: float) -> None:
    """Glass and plate normal forces of one MPM ([Conveyor8] Fig. 3a) from the map's z force ``fz``.

    Bottom ``N_b = m g + S − F_z`` with ``S`` the plate's weight on it; when the magnetic and
    Lorentz z force exceeds weight and load the MPM lifts off the glass (``N_b = 0``, the
    "jump" of [DAA2x2] §5.2) and presses the plate with what is left (no plate over it: nothing).
    """
    s_i = m.support
    lift = fz - md.mpm_mass * md.gravity
    if lift > s_i:
        w.n_glass = 0.0
        w.n_plate = lift if w.plate >= 0 else 0.0
    else:
        w.n_glass = s_i - lift
        w.n_plate = s_i
    m.normal_glass = w.n_glass
    if w.n_glass < m.normal_glass_min:
        m.normal_glass_min = w.n_glass


@njit(**_JIT)
def lugre_forces(md: Rec, mpm: Rec, m: Rec, w: Rec, pl: Rec, ps: Rec, fx: float, fy: float) -> tuple[float, float]:
    """LuGre friction ([PiezoStage]) of the glass and plate contacts, as forces; returns the net (fx, fy).

    ``F = N (σ0 z + σ1 ż + σ2 v)``, ``ż = v − σ0 |v| z / g(v)``, the bristles ``z`` updated
    implicitly in ``|v|`` for stability, at the last step's velocities. The plate over it
    (``pl``, ``ps``; none when ``w.plate < 0``) takes the reaction of the plate contact at once.
    """
    dt = md.dt
    sig0 = md.lugre_sigma0
    sig1 = md.lugre_sigma1
    sig2 = md.lugre_sigma2
    vs = md.lugre_vs
    for c in range(2):
        if c == 0:
            vrx = m.vel[0]
            vry = m.vel[1]
            nn = w.n_glass
        else:
            if w.plate < 0:
                break
            vrx = m.vel[0] - ps.vel[0]
            vry = m.vel[1] - ps.vel[1]
            nn = w.n_plate
        sp = math.sqrt(vrx * vrx + vry * vry)
        gv = max(mpm.mu_k[c] + (mpm.mu_s[c] - mpm.mu_k[c]) * math.exp(-(sp / vs) * (sp / vs)), 1e-12)
        den = 1.0 + dt * sig0 * sp / gv
        zx0 = m.bristle[c, 0]
        zy0 = m.bristle[c, 1]
        zx = (zx0 + dt * vrx) / den
        zy = (zy0 + dt * vry) / den
        m.bristle[c, 0] = zx
        m.bristle[c, 1] = zy
        ffx = nn * (sig0 * zx + sig1 * (zx - zx0) / dt + sig2 * vrx)
        ffy = nn * (sig0 * zy + sig1 * (zy - zy0) / dt + sig2 * vry)
        fx -= ffx
        fy -= ffy
        if c == 1:
            ps.vel[0] += dt * ffx * pl.inv_mass
            ps.vel[1] += dt * ffy * pl.inv_mass
    return fx, fy


@njit(**_INLINE)
def _restitution(md: Rec, impact: float) -> float:
    """c_r of an impact at ``impact`` m/s: constant, or Weir & Tallon ([DAA2x2] Eq. 5, α = 1, capped)."""
    cr: float = md.restitution
    if md.collision_model == 1:
        cr = min(md.restitution, md.weir_tallon_c * impact**-0.25)
    return cr


@njit(**_INLINE)
def wall_contacts(md: Rec, m: Rec, w: Rec) -> None:
    """The nearer cavity wall of each axis as a contact of the MPM, and impacts on it.

    A wall within ``WALL_NEAR`` is a speculative constraint ``u·side ≤ gap/dt``: the MPM may
    close the gap, never cross it. An arrival faster than one step of applied force adds is an
    impact: [DAA2x2] Eq. 4 with the structure static (``u_b = 0``, ``m_b ≫ m_a``) gives
    ``v_a = −c_r u_a``. With yaw on the corner contacts replace these (``side = 0``).
    """
    for ax in range(2):
        if md.yaw:
            w.side[ax] = 0
            continue
        p = m.pos[ax]
        sd = 1 if p >= 0.0 else -1
        gp = md.half_stroke - p * sd
        if gp < 0.0:
            gp = 0.0
        w.side[ax] = sd if gp < WALL_NEAR else 0
        w.gap_rate[ax] = gp / md.dt
        u0 = m.vel[ax]
        impact = u0 * sd
        if gp <= 1e-12 and impact > V_BOUNCE + 2.0 * abs(w.dv[ax]):
            m.vel[ax] = -_restitution(md, impact) * u0


@njit(**_INLINE)
def friction_discs(md: Rec, mpm: Rec, m: Rec, w: Rec, ps: Rec) -> None:
    """Friction disc radii ``μ N dt`` of the glass and plate contacts, and the walls' μ, this step.

    μ_s while the contact stuck last step, else the kinetic law at the last step's sliding
    speed: Coulomb ([Conveyor8] Eq. 8) or Stribeck ([DAA2x2] Eq. 3). The plate contact slides at
    the MPM's velocity against the plate's at its top (``v + ω × r``, ``ps`` the plate over it)
    and spins with ``ω``. LuGre rigs carry their friction in :func:`lugre_forces` (discs 0).
    """
    if md.friction_model == MODEL_LUGRE:
        w.r_glass = 0.0
        w.r_plate = 0.0
        w.mu_wall = mpm.mu_k[C_WALL]
        return
    # (the sliding speeds are only needed by a contact that slipped)
    vg = 0.0
    if m.stuck[C_GLASS] != 1 or m.stuck[C_WALL] != 1:
        vg = math.sqrt(m.vel[0] ** 2 + m.vel[1] ** 2)
    mu = _mu(md, m.stuck[C_GLASS], mpm.mu_s[C_GLASS], mpm.mu_k[C_GLASS], vg)
    w.r_glass = mu * w.n_glass * md.dt
    w.r_plate = 0.0
    if w.plate >= 0 and w.n_plate > 0.0:
        vp = 0.0
        if m.stuck[C_PLATE] != 1:
            wp0 = ps.turn_rate
            vpx = m.vel[0] - (ps.vel[0] - wp0 * w.arm[1])
            vpy = m.vel[1] - (ps.vel[1] + wp0 * w.arm[0])
            vpw = wp0 * md.torsion_lever
            vp = math.sqrt(vpx * vpx + vpy * vpy + vpw * vpw)
        mu = _mu(md, m.stuck[C_PLATE], mpm.mu_s[C_PLATE], mpm.mu_k[C_PLATE], vp)
        w.r_plate = mu * w.n_plate * md.dt
    w.mu_wall = _mu(md, m.stuck[C_WALL], mpm.mu_s[C_WALL], mpm.mu_k[C_WALL], vg)


@njit(**_INLINE)
def warm_start(md: Rec, m: Rec, w: Rec, pl: Rec) -> tuple[float, float, float]:
    """Start the impulses from last step's, clipped to this step's discs; return the plate's share.

    The plate contact is the MPM's 2 × 2 mm top face, not a point: with the plate turning its
    friction also resists the plate's spin over it (torque T, lever r̄ = ``torsion_lever``),
    within what sliding leaves of μN: ``|P|² + (T/r̄)² ≤ (μN)²``, the ellipsoidal limit surface
    of a pressed patch (Goyal, Ruina & Papadopoulos 1991), sliding first.

    Returns:
        The velocity and turn-rate changes of the plate over it (``pl``) from this contact's
        warm-start impulse (0 with no plate over it: its disc is 0).
    """
    inv_m = md.inv_mpm_mass
    inv_ip = pl.inv_inertia
    gx, gy, _c = _clip_disc(m.p_glass[0], m.p_glass[1], w.r_glass)
    w.p_glass[0] = gx
    w.p_glass[1] = gy
    qx, qy, _c = _clip_disc(m.p_plate[0], m.p_plate[1], w.r_plate)
    qq = 0.0
    if inv_ip > 0.0:
        rq = math.sqrt(max(w.r_plate * w.r_plate - qx * qx - qy * qy, 0.0))
        qq = _clip(m.p_spin, rq)
    # The sliding rows' inverse effective mass is a I + j jᵀ / I_plate, j = (−ry, rx);
    # Gauss–Seidel uses its largest eigenvalue as one scalar, so that a clipped impulse
    # stays opposite the sliding velocity (with the full 2×2 block the projection onto the
    # disc would tilt it by ~2 % and give the plate a spurious torque).
    w.m_slide = 1.0 / (inv_m + pl.inv_mass + (w.arm[0] * w.arm[0] + w.arm[1] * w.arm[1]) * inv_ip)
    w.p_plate[0] = qx
    w.p_plate[1] = qy
    w.p_spin = qq
    w.u[0] += (gx + qx) * inv_m
    w.u[1] += (gy + qy) * inv_m
    for ax in range(2):
        sd = w.side[ax]
        if sd != 0:
            wn = m.p_wall_n[ax]
            wt = _clip(m.p_wall_t[ax], w.mu_wall * wn)
            w.p_wall_n[ax] = wn
            w.p_wall_t[ax] = wt
            w.u[ax] -= wn * sd * inv_m
            w.u[1 - ax] += wt * inv_m
        else:
            w.p_wall_n[ax] = 0.0
            w.p_wall_t[ax] = 0.0
    return (
        -qx * pl.inv_mass,
        -qy * pl.inv_mass,
        -(w.arm[0] * qy - w.arm[1] * qx + md.torsion_lever * qq) * inv_ip,
    )


# ==== experimental MPM yaw (docs/physics.md "MPM yaw") ==================================================

#: Corner sign pairs (body frame) of the MPM square.
_CORNERS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))


@njit(**_JIT)
def _corner(
    c: float, s: float, ex: float, ey: float, hx: float, hy: float, sx: float, sy: float
) -> tuple[float, float]:
    """Offset of one corner from the MPM centre in the cavity frame.

    Body frame: x faces ``x = ±hx + ex·y``, y faces ``y = ±hy + ey·x`` (face-angle errors
    ex, ey, first order: [Conveyor8] §2.4's size errors make a real MPM slightly out of square),
    rotated by the yaw ψ (``c, s = cos ψ, sin ψ``).
    """
    bx = sx * hx + ex * sy * hy
    by = sy * hy + ey * sx * hx
    return c * bx - s * by, s * bx + c * by


@njit(**_JIT)
def corner_contacts(md: Rec, mpm: Rec, m: Rec, w: Rec) -> None:
    """Corner contacts of a yawing MPM with the four cavity walls (speculative, velocity level).

    A corner ``r`` of an MPM at ``p`` moving at ``(u, ω)`` has the velocity ``u + ω ẑ × r``; each
    wall is a unilateral constraint on the normal component of that velocity at its corner,
    with an effective inverse mass ``1/m + l²/I`` (``l`` the lever of the impulse), so a
    normal or friction impulse at a corner both translates and spins the MPM. An impact
    ([DAA2x2] Eq. 4, u_b = 0, m_b ≫ m_a) reverses the corner's normal speed times c_r
    (constant or Weir–Tallon, Eq. 5).
    """
    hx = md.mpm_half[0]
    hy = md.mpm_half[1]
    dt = md.dt
    inv_m = md.inv_mpm_mass
    inv_i = md.inv_mpm_inertia
    cp = math.cos(m.yaw)
    sp = math.sin(m.yaw)
    w0 = m.yaw_rate
    spd = abs(m.vel[0]) + abs(m.vel[1]) + abs(w0) * 1.5 * (hx + hy) + abs(w.dv[0]) + abs(w.dv[1])
    reach = WALL_NEAR + 2.0 * dt * spd
    n = 0
    for ax in range(2):
        lim = md.half_stroke + (hx if ax == 0 else hy)  # cavity half width
        for sdi in range(2):
            sd = -1.0 if sdi == 0 else 1.0
            for k in range(4):
                rx, ry = _corner(cp, sp, mpm.face_error[0], mpm.face_error[1], hx, hy, _CORNERS[k][0], _CORNERS[k][1])
                pa = m.pos[ax] + (rx if ax == 0 else ry)
                gp = lim - sd * pa
                if gp >= reach:
                    continue
                if gp < 0.0:
                    gp = 0.0
                ln = -ry if ax == 0 else rx
                lt = rx if ax == 0 else -ry
                w.c_axis[n] = ax
                w.c_side[n] = sd
                w.c_ln[n] = ln
                w.c_lt[n] = lt
                w.c_kn[n] = inv_m + ln * ln * inv_i
                w.c_kt[n] = inv_m + lt * lt * inv_i
                impact = sd * (m.vel[ax] + w0 * ln)
                bias = gp / dt
                if gp <= 1e-12 and impact > V_BOUNCE + 2.0 * abs(w.dv[ax]):
                    bias = -_restitution(md, impact) * impact
                w.c_bias[n] = bias
                w.c_slot[n] = (2 * ax + sdi) * 4 + k
                n += 1
    w.n_corner = n


@njit(**_JIT)
def yaw_warm_start(md: Rec, m: Rec, w: Rec) -> None:
    """The free yaw rate of one MPM (FPM torque, glass and plate friction torques), then its corners' warm start.

    The FPMs' torque is ``−k ψ`` (small angle, magpylib; k < 0 on [DAA2x2]). The friction torques
    of the glass and the (non-turning) plate are Coulomb over the face ([Conveyor8] Eq. 8 /
    [DAA2x2] Eq. 3 per area element), lever r̄, with the translational discs' μ N dt, applied
    once on the free yaw rate before the contacts: in the Gauss–Seidel sweeps a torque row
    next to a face flush with a wall makes the impulses non-unique and the sweeps stop converging.
    """
    inv_m = md.inv_mpm_mass
    inv_i = md.inv_mpm_inertia
    w.w = m.yaw_rate - md.dt * md.fpm_yaw_stiffness * m.yaw * inv_i
    lim = (w.r_glass + w.r_plate) * md.torsion_lever
    w.w += _clip(-md.mpm_inertia * w.w, lim) * inv_i
    for j in range(w.n_corner):
        # from last step's impulse of the same wall and corner
        slot = w.c_slot[j]
        pn = m.p_corner[slot, 0]
        pt = _clip(m.p_corner[slot, 1], w.mu_wall * pn)
        w.c_pn[j] = pn
        w.c_pt[j] = pt
        ax = w.c_axis[j]
        w.u[ax] -= pn * w.c_side[j] * inv_m
        w.w -= pn * w.c_side[j] * w.c_ln[j] * inv_i
        w.u[1 - ax] += pt * inv_m
        w.w += pt * w.c_lt[j] * inv_i


@njit(**_INLINE)
def sweep_corners(w: Rec, inv_m: float, inv_i: float) -> float:
    """One Gauss–Seidel pass over the corner contacts of one MPM (normal, then wall friction F_f3).

    Returns the sum of the impulse changes, N·s.
    """
    change = 0.0
    for j in range(w.n_corner):
        ax = w.c_axis[j]
        sd = w.c_side[j]
        ln = w.c_ln[j]
        vn = sd * (w.u[ax] + w.w * ln) - w.c_bias[j]
        old = w.c_pn[j]
        new = max(old + vn / w.c_kn[j], 0.0)
        d = new - old
        w.c_pn[j] = new
        change += abs(d)
        w.u[ax] -= d * sd * inv_m
        w.w -= d * sd * ln * inv_i
        t = 1 - ax
        lt = w.c_lt[j]
        vt = w.u[t] + w.w * lt
        r = w.mu_wall * new
        old = w.c_pt[j]
        new = min(max(old - vt / w.c_kt[j], -r), r)
        d = new - old
        w.c_pt[j] = new
        change += abs(d)
        w.u[t] += d * inv_m
        w.w += d * lt * inv_i
    return change


@njit(**_JIT)
def yaw_project(m: Rec, face_error: F64, half: float, hx: float, hy: float) -> None:
    """Push the MPM back inside its cavity by what a corner overshot a wall (rounding of the solver)."""
    cp = math.cos(m.yaw)
    sp = math.sin(m.yaw)
    for ax in range(2):
        lim = half + (hx if ax == 0 else hy)
        lo = 0.0
        hi = 0.0
        for k in range(4):
            rx, ry = _corner(cp, sp, face_error[0], face_error[1], hx, hy, _CORNERS[k][0], _CORNERS[k][1])
            pa = m.pos[ax] + (rx if ax == 0 else ry)
            hi = max(hi, pa - lim)
            lo = max(lo, -lim - pa)
        m.pos[ax] += lo - hi


# ==== the contact solve: projected Gauss–Seidel ([Conveyor8] Eqs. 1–2, 8) ====================================


@njit(**_JIT)
def structure_contact(
    md: Rec, pl: Rec, ps: Rec, pw: Rec, vx: float, vy: float, wpl: float
) -> tuple[float, float, float]:
    """A plate tipped onto the structure: its friction there ([Conveyor8] Eq. 8 / [DAA2x2] Eq. 3), warm-started.

    The normal force is the support solve's corner forces; a turning plate's corners also
    resist its spin at their lever (the half diagonal). Returns the plate's free velocity and
    turn rate with last step's structure impulse applied.
    """
    if md.friction_model != MODEL_LUGRE:
        vpm = math.sqrt(ps.vel[0] ** 2 + ps.vel[1] ** 2 + (ps.turn_rate * pl.corner_lever) ** 2)
        mu = _mu(md, ps.struct_stuck, md.mu_s_structure, md.mu_k_structure, vpm)
    else:
        mu = md.mu_k_structure
    r_struct = mu * pw.n_struct * md.dt
    pw.r_struct = r_struct
    ps_x, ps_y, _c = _clip_disc(ps.p_struct[0], ps.p_struct[1], r_struct)
    vx += ps_x * pl.inv_mass
    vy += ps_y * pl.inv_mass
    ps_q = 0.0
    if pl.inv_inertia > 0.0:
        rq = math.sqrt(max(r_struct * r_struct - ps_x * ps_x - ps_y * ps_y, 0.0))
        ps_q = _clip(ps.p_struct_spin, rq)
        wpl += pl.corner_lever * ps_q * pl.inv_inertia
    pw.p_struct[0] = ps_x
    pw.p_struct[1] = ps_y
    pw.p_struct_spin = ps_q
    return vx, vy, wpl


@njit(**_INLINE)
def _wall_row(
    w: Rec, ax: int, un: float, ut: float, m: float, inv_m: float, change: float
) -> tuple[float, float, float]:
    """The wall of axis ``ax``: its unilateral normal impulse, then its friction along the wall (F_f3).

    ``un``, ``ut``: the MPM's velocity along the wall's normal axis and along the wall.
    """
    sd = w.side[ax]
    # impulse λ ≥ 0 pushes away from the wall until u·side ≤ gap/dt
    vn = un * sd - w.gap_rate[ax]
    old = w.p_wall_n[ax]
    new = old + m * vn
    if new < 0.0:
        new = 0.0
    d = new - old
    if d != 0.0:
        w.p_wall_n[ax] = new
        un -= d * sd * inv_m
        change += abs(d)
    old = w.p_wall_t[ax]
    r = w.mu_wall * w.p_wall_n[ax]
    new = old - m * ut
    if new > r:
        new = r
    if new < -r:
        new = -r
    d = new - old
    if d != 0.0:
        w.p_wall_t[ax] = new
        ut += d * inv_m
        change += abs(d)
    return un, ut, change


@njit(**_INLINE)
def sweep_walls(w: Rec, ux: float, uy: float, m: float, inv_m: float, change: float) -> tuple[float, float, float]:
    """One pass over an MPM's wall contacts (the x wall, then the y wall); returns its velocity and ``change``.

    ``change`` is the running sum of the impulse changes, N·s: each sweep function adds to it in
    the order of the rows, so the stopping test sees the same sum however the sweep is cut. The
    MPM's velocity is passed in and out as numbers (not through its record) so that it stays
    in registers through its rows.
    """
    if w.side[0] != 0:
        ux, uy, change = _wall_row(w, 0, ux, uy, m, inv_m, change)
    if w.side[1] != 0:
        uy, ux, change = _wall_row(w, 1, uy, ux, m, inv_m, change)
    return ux, uy, change


@njit(**_INLINE)
def sweep_glass(w: Rec, ux: float, uy: float, m: float, inv_m: float, change: float) -> tuple[float, float, float]:
    """One pass over an MPM's glass contact: the impulse that stops it, within its friction disc."""
    if not w.r_glass > 0.0:
        return ux, uy, change
    out: tuple[float, float, float] = _stop_against(w.p_glass, w.r_glass, ux, uy, m, inv_m, change)
    return out


@njit(**_INLINE)
def _stop_against(
    p: F64, r: float, ux: float, uy: float, m: float, inv_m: float, change: float
) -> tuple[float, float, float]:
    """The impulse ``p`` (updated in place) that stops an MPM against something that does not move, within ``r``."""
    ox = p[0]
    oy = p[1]
    nx, ny, _c = _clip_disc(ox - m * ux, oy - m * uy, r)
    ux += (nx - ox) * inv_m
    uy += (ny - oy) * inv_m
    p[0] = nx
    p[1] = ny
    change += abs(nx - ox) + abs(ny - oy)
    return ux, uy, change


@njit(**_INLINE)
def sweep_plate(
    md: Rec, pl: Rec, w: Rec, ux: float, uy: float, vx: float, vy: float, wpl: float, change: float
) -> tuple[float, float, float, float, float, float]:
    """One pass over a plate's contact with one MPM's top (the impulse on the MPM, the opposite on the plate ``pl``).

    Without rotation the relative velocity is the MPM's minus the plate's, effective mass
    ``1/(1/m + 1/m_plate)``. With it, the plate moves at ``v + ω × r`` at the contact and
    also spins over the face: a torsion row after the sliding rows, within what they leave
    of the disc (the limit surface of :func:`warm_start`).

    Returns:
        The MPM's velocity, the plate's velocity and turn rate after the pass, and ``change``.
    """
    if not w.r_plate > 0.0:
        return ux, uy, vx, vy, wpl, change
    inv_m = md.inv_mpm_mass
    inv_mp = pl.inv_mass
    inv_ip = pl.inv_inertia
    ox = w.p_plate[0]
    oy = w.p_plate[1]
    if inv_ip == 0.0:
        rvx = ux - vx
        rvy = uy - vy
        nx, ny, _c = _clip_disc(ox - pl.pair_mass * rvx, oy - pl.pair_mass * rvy, w.r_plate)
    else:
        rvx = ux - (vx - wpl * w.arm[1])
        rvy = uy - (vy + wpl * w.arm[0])
        ms = w.m_slide
        nx, ny, _c = _clip_disc(ox - ms * rvx, oy - ms * rvy, w.r_plate)
        wpl, change = _spin_row(md, pl, w, nx - ox, ny - oy, nx, ny, wpl, change)
    ux += (nx - ox) * inv_m
    uy += (ny - oy) * inv_m
    vx -= (nx - ox) * inv_mp
    vy -= (ny - oy) * inv_mp
    w.p_plate[0] = nx
    w.p_plate[1] = ny
    change += abs(nx - ox) + abs(ny - oy)
    return ux, uy, vx, vy, wpl, change


@njit(**_INLINE)
def _spin_row(
    md: Rec, pl: Rec, w: Rec, dx: float, dy: float, nx: float, ny: float, wpl: float, change: float
) -> tuple[float, float]:
    """A turning plate's contact with one MPM top, its sliding rows having moved the impulse by ``(dx, dy)``.

    The sliding impulse turns the plate (lever ``w.arm``); then the spin row stops the plate
    turning over the face, within what sliding left of the disc (the limit surface of
    :func:`warm_start`). Returns the plate's turn rate and ``change``.
    """
    inv_ip = pl.inv_inertia
    wpl -= (w.arm[0] * dy - w.arm[1] * dx) * inv_ip
    oq = w.p_spin
    rq = math.sqrt(max(w.r_plate * w.r_plate - nx * nx - ny * ny, 0.0))
    nq = min(max(oq + wpl * md.torsion_lever / pl.spin_k, -rq), rq)
    wpl -= md.torsion_lever * (nq - oq) * inv_ip
    w.p_spin = nq
    change += abs(nq - oq)
    return wpl, change


@njit(**_INLINE)
def sweep_held_plate(w: Rec, ux: float, uy: float, m: float, inv_m: float, change: float) -> tuple[float, float, float]:
    """One pass over the plate contact of an MPM under a plate held still: the impulse that stops it against the plate.

    The plate does not move (its quiet MPMs hold it, :func:`quiet_mpms_hold`), so the row is
    the glass's, against the plate's disc; no spin row (the plate does not turn).
    """
    if not w.r_plate > 0.0:
        return ux, uy, change
    w.p_spin = 0.0
    out: tuple[float, float, float] = _stop_against(w.p_plate, w.r_plate, ux, uy, m, inv_m, change)
    return out


@njit(**_INLINE)
def sweep_pinned(
    md: Rec, pl: Rec, w: Rec, vx: float, vy: float, wpl: float, change: float
) -> tuple[float, float, float, float]:
    """One pass over the contact of a plate with a pinned MPM (a fixed support): the plate's rows alone.

    The MPM does not move (its glass and walls hold it, checked after the solve by
    :func:`pinned_mpms_hold`), so the row's effective mass is the plate's at the contact,
    ``1/(1/m_plate + |r|²/I)``; then the spin row as in :func:`sweep_plate`.
    """
    if not w.r_plate > 0.0:
        return vx, vy, wpl, change
    inv_mp = pl.inv_mass
    inv_ip = pl.inv_inertia
    ox = w.p_plate[0]
    oy = w.p_plate[1]
    rvx = -(vx - wpl * w.arm[1])
    rvy = -(vy + wpl * w.arm[0])
    m_eff = 1.0 / (inv_mp + (w.arm[0] * w.arm[0] + w.arm[1] * w.arm[1]) * inv_ip)
    nx, ny, _c = _clip_disc(ox - m_eff * rvx, oy - m_eff * rvy, w.r_plate)
    vx -= (nx - ox) * inv_mp
    vy -= (ny - oy) * inv_mp
    change += abs(nx - ox) + abs(ny - oy)
    w.p_plate[0] = nx
    w.p_plate[1] = ny
    if inv_ip > 0.0:
        wpl, change = _spin_row(md, pl, w, nx - ox, ny - oy, nx, ny, wpl, change)
    return vx, vy, wpl, change


@njit(**_JIT)
def pinned_mpms_hold(md: Rec, pw: Rec, mw: Recs, members: I64) -> bool:
    """Whether every pinned MPM under a sliding plate takes the plate's impulse with its glass and walls still stuck."""
    for k in range(pw.members):
        w = mw[members[k]]
        if w.pinned and not _mpm_can_take(md, w, w.p_plate[0], w.p_plate[1]):
            return False
    return True


@njit(**_INLINE)
def sweep_structure(
    pl: Rec, pw: Rec, vx: float, vy: float, wpl: float, change: float
) -> tuple[float, float, float, float]:
    """One pass over a tipped plate's structure contact: friction, then (turning plate) its spin row."""
    r_struct = pw.r_struct
    if not r_struct > 0.0:
        return vx, vy, wpl, change
    mp = pl.mass
    inv_mp = pl.inv_mass
    ps_x = pw.p_struct[0]
    ps_y = pw.p_struct[1]
    nx, ny, _c = _clip_disc(ps_x - mp * vx, ps_y - mp * vy, r_struct)
    vx += (nx - ps_x) * inv_mp
    vy += (ny - ps_y) * inv_mp
    change += abs(nx - ps_x) + abs(ny - ps_y)
    pw.p_struct[0] = nx
    pw.p_struct[1] = ny
    if pl.inv_inertia > 0.0:
        ps_q = pw.p_struct_spin
        rq = math.sqrt(max(r_struct * r_struct - nx * nx - ny * ny, 0.0))
        nq = min(max(ps_q - wpl * pl.corner_lever / pl.corner_spin_k, -rq), rq)
        wpl += pl.corner_lever * (nq - ps_q) * pl.inv_inertia
        change += abs(nq - ps_q)
        pw.p_struct_spin = nq
    return vx, vy, wpl, change


@njit(**_INLINE)
def _own_rows(
    md: Rec, w: Rec, ux: float, uy: float, m: float, inv_m: float, inv_i: float, change: float
) -> tuple[float, float, float]:
    """One pass over an MPM's rows against the structure: its walls, its corners (yaw), its glass."""
    ux, uy, change = sweep_walls(w, ux, uy, m, inv_m, change)
    if md.yaw:
        w.u[0] = ux
        w.u[1] = uy
        change += sweep_corners(w, inv_m, inv_i)
        ux = w.u[0]
        uy = w.u[1]
    out: tuple[float, float, float] = sweep_glass(w, ux, uy, m, inv_m, change)
    return out


@njit(**_JIT)
def solve_plate_island(md: Rec, pl: Rec, pw: Rec, mw: Recs, members: I64, ck: Rec) -> None:
    """Projected Gauss–Seidel over one plate and the MPMs under it, until a sweep changes the impulses by < ``PGS_TOL``.

    Each impulse in turn is the one that makes its contact stick (or, for a wall, stop
    closing), projected onto its friction disc (Coulomb's law at impulse level, [Conveyor8]
    Eq. 8) or onto λ ≥ 0; the velocities follow (Newton, [Conveyor8] Eqs. 1–2). Order per sweep:
    each MPM's walls, corners (yaw), glass, plate; then the structure. An MPM's velocity is
    carried through its rows as numbers (registers), the plate's through the whole sweep.
    Plates are coupled only through their contacts with each other (:func:`plate_contacts`).
    """
    m = md.mpm_mass
    inv_m = md.inv_mpm_mass
    inv_i = md.inv_mpm_inertia
    vx = pw.v[0]
    vy = pw.v[1]
    wpl = pw.w
    sweeps = 0
    for _it in range(PGS_ITERATIONS_YAW if md.yaw else PGS_ITERATIONS):
        sweeps += 1
        change = 0.0
        for k in range(pw.members):
            w = mw[members[k]]
            if w.pinned:
                vx, vy, wpl, change = sweep_pinned(md, pl, w, vx, vy, wpl, change)
                continue
            ux, uy, change = _own_rows(md, w, w.u[0], w.u[1], m, inv_m, inv_i, change)
            ux, uy, vx, vy, wpl, change = sweep_plate(md, pl, w, ux, uy, vx, vy, wpl, change)
            w.u[0] = ux
            w.u[1] = uy
        vx, vy, wpl, change = sweep_structure(pl, pw, vx, vy, wpl, change)
        if change < PGS_TOL:
            break
    ck.sweeps += sweeps
    pw.v[0] = vx
    pw.v[1] = vy
    pw.w = wpl


@njit(**_JIT)
def solve_mpm_alone(md: Rec, w: Rec, held: bool, ck: Rec) -> None:
    """Projected Gauss–Seidel over one MPM's contacts: walls, corners (yaw), glass, and a held plate's (``held``).

    An MPM under no plate, or under a plate its quiet MPMs hold still, is not coupled to any
    other: its few rows converge in a few sweeps, alone.
    """
    m = md.mpm_mass
    inv_m = md.inv_mpm_mass
    inv_i = md.inv_mpm_inertia
    ux = w.u[0]
    uy = w.u[1]
    sweeps = 0
    for _it in range(PGS_ITERATIONS_YAW if md.yaw else PGS_ITERATIONS):
        sweeps += 1
        change = 0.0
        ux, uy, change = _own_rows(md, w, ux, uy, m, inv_m, inv_i, change)
        if held:
            ux, uy, change = sweep_held_plate(w, ux, uy, m, inv_m, change)
        if change < PGS_TOL:
            break
    ck.sweeps += sweeps
    w.u[0] = ux
    w.u[1] = uy


@njit(**_JIT)
def _mpm_can_take(md: Rec, w: Rec, ex: float, ey: float) -> bool:
    """Whether a quiet MPM stays stuck with the impulse ``(ex, ey)`` added to its own (walls, then glass).

    Its applied impulse over the step (``m dv``) plus ``e`` must be met by the walls it rests on
    (a wall pushes it away from itself only: λ ≥ 0) and, for what they cannot take, its glass
    contact within its disc (a wall counts when the MPM is within ``SEATED_M`` of it). The walls'
    friction is left out: a hold found without it holds with it.
    """
    m = md.mpm_mass
    gx = 0.0
    gy = 0.0
    for ax in range(2):
        t = m * w.dv[ax] + (ex if ax == 0 else ey)
        sd = w.side[ax]
        g = -t
        if sd != 0 and w.gap_rate[ax] * md.dt < SEATED_M:
            g = sd * max(0.0, -sd * t)
        if ax == 0:
            gx = g
        else:
            gy = g
    ok: bool = _inside(math.sqrt(gx * gx + gy * gy), w.r_glass)
    return ok


@njit(**_JIT)
def quiet_mpms_hold(md: Rec, pl: Rec, ps: Rec, pw: Rec, ms: Recs, mw: Recs, members: I64) -> bool:
    """Whether the quiet MPMs under a still plate hold it against what its active MPMs do to it this step.

    The active MPMs have been solved against the plate held (:func:`solve_mpm_alone`); their
    plate impulses (and the tilt's pull on the plate) must be met by the holders, every contact
    still stuck: the quiet MPMs that carry the plate and, for a plate tipped onto the structure,
    the structure (its friction resultant acts at the centre of its corner forces). A share is
    tried, not optimised: the force split in proportion to each holder's friction disc, the
    torque (a turning plate) spread as a rigid body's would be, ∝ disc × lever about their
    centre; each share within the holder's disc and, for an MPM, what its walls and glass can
    take (:func:`_mpm_can_take`). A hold found so is a hold (an equilibrium of the stuck
    contacts exists); one not found sends the plate to the whole solve.
    """
    qx = pl.mass * md.tilt_accel[0] * md.dt
    qy = pl.mass * md.tilt_accel[1] * md.dt
    torque = 0.0
    cap = 0.0
    rx = 0.0
    ry = 0.0
    for k in range(pw.members):
        w = mw[members[k]]
        if w.awake:
            px = w.p_plate[0]
            py = w.p_plate[1]
            qx -= px
            qy -= py
            torque -= w.arm[0] * py - w.arm[1] * px
        elif w.r_plate > 0.0:
            cap += w.r_plate
            rx += w.r_plate * w.arm[0]
            ry += w.r_plate * w.arm[1]
    # the structure under a tipped plate: its stuck friction disc at the centre of its corner forces
    r_s = md.mu_s_structure * pw.n_struct * md.dt if ps.struct_stuck == 1 else 0.0
    sx = 0.0
    sy = 0.0
    if r_s > 0.0:
        for j in range(4):
            f = ps.struct_force[j] / pw.n_struct
            sx += f * (-pl.half[0] if j == 0 or j == 3 else pl.half[0])
            sy += f * (-pl.half[1] if j < 2 else pl.half[1])
        c = math.cos(ps.turn)
        sn = math.sin(ps.turn)
        sx, sy = c * sx - sn * sy, sn * sx + c * sy
        cap += r_s
        rx += r_s * sx
        ry += r_s * sy
    if cap == 0.0:
        return False
    rx /= cap
    ry /= cap
    turning = pl.inv_inertia > 0.0
    tau = 0.0
    lever2 = 0.0
    if turning:
        # the torque left once the proportional split (acting at the holders' centre) is placed
        tau = -torque + (rx * qy - ry * qx)
        for k in range(pw.members):
            w = mw[members[k]]
            if not w.awake and w.r_plate > 0.0:
                lever2 += w.r_plate * ((w.arm[0] - rx) ** 2 + (w.arm[1] - ry) ** 2)
        lever2 += r_s * ((sx - rx) ** 2 + (sy - ry) ** 2)
        if lever2 == 0.0 and abs(tau) > 0.0:
            return False
    if r_s > 0.0 and not _holds_share(qx, qy, tau, lever2, r_s, sx - rx, sy - ry, cap, turning):
        return False
    for k in range(pw.members):
        w = mw[members[k]]
        if w.awake or not w.r_plate > 0.0:
            continue
        fx, fy = _share(qx, qy, tau, lever2, w.r_plate, w.arm[0] - rx, w.arm[1] - ry, cap, turning)
        if not _inside(math.sqrt(fx * fx + fy * fy), w.r_plate):
            return False
        if not _mpm_can_take(md, w, -fx, -fy):
            return False
    return True


@njit(**_INLINE)
def _share(
    qx: float, qy: float, tau: float, lever2: float, c: float, dx: float, dy: float, cap: float, turning: bool
) -> tuple[float, float]:
    """One holder's impulse on the plate: ``c/C`` of the load's opposite, plus its part of the torque ``τ``.

    ``(dx, dy)``: its lever about the holders' centre; ``lever2 = Σ c |d|²``. The parts sum to
    the load's opposite and the torque parts to ``τ`` about the centre (and to 0 as a force).
    """
    fx = -qx * c / cap
    fy = -qy * c / cap
    if turning and lever2 > 0.0:
        fx -= tau * c * dy / lever2
        fy += tau * c * dx / lever2
    return fx, fy


@njit(**_INLINE)
def _holds_share(
    qx: float, qy: float, tau: float, lever2: float, c: float, dx: float, dy: float, cap: float, turning: bool
) -> bool:
    """Whether a holder with disc ``c`` takes its :func:`_share` inside that disc."""
    fx, fy = _share(qx, qy, tau, lever2, c, dx, dy, cap, turning)
    ok: bool = _inside(math.sqrt(fx * fx + fy * fy), c)
    return ok


@njit(**_JIT)
def _plate_gap(pls: Recs, pst: Recs, a: int, b: int, pair: Rec) -> None:
    """Separation of two plates (turned rectangles) along their separating axis, its normal and contact point.

    Separating-axis test over the four edge normals: the axis of largest separation (least
    overlap) is the contact normal, from ``a`` to ``b``; the contact point is midway between
    the two faces, at the middle of their overlap along the face (plates side by side touch
    along an edge, not at a corner). Writes ``pair.gap``, ``pair.normal``, ``pair.point``.
    """
    pa = pst[a]
    pb = pst[b]
    dx = pb.pos[0] - pa.pos[0]
    dy = pb.pos[1] - pa.pos[1]
    best = -np.inf
    bnx = 1.0
    bny = 0.0
    for k in range(4):
        th = pa.turn if k < 2 else pb.turn
        c = math.cos(th)
        s = math.sin(th)
        nx = c if k % 2 == 0 else -s
        ny = s if k % 2 == 0 else c
        ra = _extent(pls[a], pa.turn, nx, ny)
        rb = _extent(pls[b], pb.turn, nx, ny)
        d = dx * nx + dy * ny
        sep = abs(d) - ra - rb
        if sep > best:
            best = sep
            sg = 1.0 if d >= 0.0 else -1.0
            bnx = sg * nx
            bny = sg * ny
    pair.gap = best
    pair.normal[0] = bnx
    pair.normal[1] = bny
    tx = -bny
    ty = bnx
    ta = pa.pos[0] * tx + pa.pos[1] * ty
    tb = pb.pos[0] * tx + pb.pos[1] * ty
    ea = _extent(pls[a], pa.turn, tx, ty)
    eb = _extent(pls[b], pb.turn, tx, ty)
    mid_t = 0.5 * (max(ta - ea, tb - eb) + min(ta + ea, tb + eb))
    face_a = pa.pos[0] * bnx + pa.pos[1] * bny + _extent(pls[a], pa.turn, bnx, bny)
    face_b = pb.pos[0] * bnx + pb.pos[1] * bny - _extent(pls[b], pb.turn, bnx, bny)
    mid_n = 0.5 * (face_a + face_b)
    pair.point[0] = mid_n * bnx + mid_t * tx
    pair.point[1] = mid_n * bny + mid_t * ty


@njit(**_INLINE)
def _far_apart(pls: Recs, pst: Recs, a: int, b: int) -> bool:
    """Whether two plates' bounding boxes are more than ``RELEASE_M`` apart (then they cannot touch this step)."""
    for ax in range(2):
        ea = pls[a].half[0] * abs(math.cos(pst[a].turn)) + pls[a].half[1] * abs(math.sin(pst[a].turn))
        eb = pls[b].half[0] * abs(math.cos(pst[b].turn)) + pls[b].half[1] * abs(math.sin(pst[b].turn))
        if ax == 1:
            ea = pls[a].half[0] * abs(math.sin(pst[a].turn)) + pls[a].half[1] * abs(math.cos(pst[a].turn))
            eb = pls[b].half[0] * abs(math.sin(pst[b].turn)) + pls[b].half[1] * abs(math.cos(pst[b].turn))
        if abs(pst[b].pos[ax] - pst[a].pos[ax]) - ea - eb > RELEASE_M:
            return True
    return False


@njit(**_INLINE)
def _extent(pl: Rec, turn: float, nx: float, ny: float) -> float:
    """Half the extent of a turned plate along the unit axis ``(nx, ny)``."""
    c = math.cos(turn)
    s = math.sin(turn)
    e: float = pl.half[0] * abs(c * nx + s * ny) + pl.half[1] * abs(-s * nx + c * ny)
    return e


@njit(**_JIT)
def plate_contacts(md: Rec, pls: Recs, pst: Recs, pw: Recs, pairs: Recs, touches: F64, ck: Rec) -> None:
    """Plates that would touch are stopped at contact, never pass through; each first touch is written down.

    Each pair near contact is a unilateral constraint on the normal velocity of the plates at
    their contact point (``v + ω × r``), speculative like the cavity walls: the gap may close,
    never be crossed. The impulse is inelastic (glass plates on a friction-dominated conveyor:
    no rebound) and frictionless along the edge (the 0.13 mm edges are not modelled), with the
    effective mass ``1/m_a + 1/m_b + (r_a × n)²/I_a + (r_b × n)²/I_b``. Applied after each
    plate's own solve (a splitting: the MPMs see the stopped plate from the next step). A pair
    touches from its first step within ``TOUCH_M`` until it is ``RELEASE_M`` apart; each touch
    goes to ``touches`` (sample index in the block, plate a, plate b, contact x, y in m).
    """
    dt = md.dt
    for q in range(pairs.shape[0]):
        pr = pairs[q]
        a = pr.a
        b = pr.b
        if _far_apart(pls, pst, a, b):
            pr.gap = np.inf  # not measured while they are this far apart
            pr.p_n = 0.0
            pr.touching = 0
            continue
        _plate_gap(pls, pst, a, b, pr)
        if pr.gap < pr.min_gap:
            pr.min_gap = pr.gap
        if pr.gap > RELEASE_M:
            pr.touching = 0
        if pr.gap > NEAR_PLATE_M:
            pr.p_n = 0.0
            continue
        nx = pr.normal[0]
        ny = pr.normal[1]
        rax = pr.point[0] - pst[a].pos[0]
        ray = pr.point[1] - pst[a].pos[1]
        rbx = pr.point[0] - pst[b].pos[0]
        rby = pr.point[1] - pst[b].pos[1]
        wa = pw[a].w
        wb = pw[b].w
        # normal velocity of b relative to a at the contact (positive: separating)
        vn = (pw[b].v[0] - wb * rby - pw[a].v[0] + wa * ray) * nx + (pw[b].v[1] + wb * rbx - pw[a].v[1] - wa * rax) * ny
        ca = rax * ny - ray * nx
        cb = rbx * ny - rby * nx
        k = pls[a].inv_mass + pls[b].inv_mass + ca * ca * pls[a].inv_inertia + cb * cb * pls[b].inv_inertia
        # the gap may close within the step, never be crossed; an overlap left by the turns' second-order
        # terms (the row is linear in ω) is opened again within the step
        lam = (-pr.gap / dt - vn) / k
        pr.p_n = 0.0
        if lam > 0.0:
            pr.p_n = lam
            pw[a].v[0] -= lam * nx * pls[a].inv_mass
            pw[a].v[1] -= lam * ny * pls[a].inv_mass
            pw[a].w -= lam * ca * pls[a].inv_inertia
            pw[b].v[0] += lam * nx * pls[b].inv_mass
            pw[b].v[1] += lam * ny * pls[b].inv_mass
            pw[b].w += lam * cb * pls[b].inv_inertia
            pw[a].mode = SOLVED_WHOLE
            pw[b].mode = SOLVED_WHOLE
        if pr.touching == 0 and pr.gap < TOUCH_M:
            pr.touching = 1
            t = ck.touches
            if t < touches.shape[0]:
                touches[t, 0] = ck.sample
                touches[t, 1] = a
                touches[t, 2] = b
                touches[t, 3] = pr.point[0]
                touches[t, 4] = pr.point[1]
            ck.touches = t + 1


# ==== after the solve ====================================================================================


@njit(**_JIT)
def store_impulses(md: Rec, m: Rec, w: Rec) -> None:
    """Keep one MPM's impulses of this step: its next step starts its Gauss–Seidel from them (warm start)."""
    for ax in range(2):
        m.p_glass[ax] = w.p_glass[ax]
        m.p_plate[ax] = w.p_plate[ax]
        m.p_wall_n[ax] = w.p_wall_n[ax]
        m.p_wall_t[ax] = w.p_wall_t[ax]
    m.p_spin = w.p_spin
    if md.yaw:
        m.p_corner[:, :] = 0.0
        for j in range(w.n_corner):
            m.p_corner[w.c_slot[j], 0] = w.c_pn[j]
            m.p_corner[w.c_slot[j], 1] = w.c_pt[j]


@njit(**_INLINE)
def _inside(p: float, r: float) -> bool:
    """An impulse of magnitude ``p`` strictly inside its disc of radius ``r``: the contact stuck."""
    return p < r * (1.0 - STICK_MARGIN)


@njit(**_JIT)
def stick_states(md: Rec, m: Rec, w: Rec) -> tuple[bool, bool]:
    """Which of one MPM's contacts stuck this step (impulse strictly inside the disc).

    Returns whether its loaded glass contact and its walls stuck, and whether its loaded plate contact did.

    A stuck contact uses μ_s next step, a slipping one the kinetic law (:func:`friction_discs`).
    LuGre rigs have no stick state (never all stuck).
    """
    if md.friction_model == MODEL_LUGRE:
        return False, False
    all_stuck = True
    plate_stuck = True
    mg = math.sqrt(w.p_glass[0] ** 2 + w.p_glass[1] ** 2)
    stuck = 1 if (w.r_glass > 0.0 and _inside(mg, w.r_glass)) else 0
    m.stuck[C_GLASS] = stuck
    if stuck == 0 and w.n_glass > 0.0:
        all_stuck = False
    mg = math.sqrt(w.p_plate[0] ** 2 + w.p_plate[1] ** 2 + w.p_spin**2)
    stuck = 1 if (w.r_plate > 0.0 and _inside(mg, w.r_plate)) else 0
    m.stuck[C_PLATE] = stuck
    if stuck == 0 and w.n_plate > 0.0:
        plate_stuck = False
    wstuck = 1
    for j in range(w.n_corner if md.yaw else 0):
        if w.c_pn[j] > 0.0 and not _inside(abs(w.c_pt[j]), w.mu_wall * w.c_pn[j]):
            wstuck = 0
    for ax in range(2):
        if w.side[ax] != 0 and not _inside(abs(w.p_wall_t[ax]), w.mu_wall * w.p_wall_n[ax]):
            wstuck = 0
    m.stuck[C_WALL] = wstuck
    return all_stuck and wstuck == 1, plate_stuck


@njit(**_JIT)
def structure_sticks(pw: Rec, ps: Rec) -> None:
    """Whether a plate's contact with the structure stuck this step (a tipped plate), and keep its impulse."""
    ps.p_struct[0] = pw.p_struct[0]
    ps.p_struct[1] = pw.p_struct[1]
    ps.p_struct_spin = pw.p_struct_spin
    px = pw.p_struct[0]
    py = pw.p_struct[1]
    pq = pw.p_struct_spin
    mg = math.sqrt(px * px + py * py + pq * pq)
    ps.struct_stuck = 1 if (pw.r_struct > 0.0 and _inside(mg, pw.r_struct)) else 0


@njit(**_JIT)
def move_mpm(md: Rec, mpm: Rec, m: Rec, w: Rec) -> bool:
    """One MPM's position from its solved velocity (symplectic Euler); whether it moved faster than ``V_REST``.

    The centre stays within ±``half_stroke`` (the wall constraint forbids crossing; the clip
    is rounding only). With yaw on the corners set the limits instead (a face error lets the
    centre pass ±half slightly): :func:`yaw_project`.
    """
    dt = md.dt
    half = md.half_stroke
    fast = False
    for ax in range(2):
        u = w.u[ax]
        p = m.pos[ax] + dt * u
        if (p > half or p < -half) and not md.yaw:
            p = half if p > half else -half
        m.pos[ax] = p
        m.vel[ax] = u
        if abs(u) > V_REST:
            fast = True
    if md.yaw:
        om = w.w
        m.yaw += dt * om
        m.yaw_rate = om
        if abs(om) * md.mpm_half[0] > V_REST:
            fast = True
        yaw_project(m, mpm.face_error, half, md.mpm_half[0], md.mpm_half[1])
    return fast


@njit(**_JIT)
def move_plate(md: Rec, pl: Rec, ps: Rec, pw: Rec) -> bool:
    """One plate's pose from its solved velocity and turn rate; whether it moved faster than ``V_REST``."""
    dt = md.dt
    vx = pw.v[0]
    vy = pw.v[1]
    ps.vel[0] = vx
    ps.vel[1] = vy
    ps.pos[0] += dt * vx
    ps.pos[1] += dt * vy
    fast: bool = abs(vx) > V_REST or abs(vy) > V_REST
    if pl.inv_inertia > 0.0:
        ps.turn += dt * pw.w
        ps.turn_rate = pw.w
        if abs(pw.w) * pl.half[0] > V_REST:
            fast = True
    return fast


@njit(**_JIT)
def settle_mpm(m: Rec, fast: bool, pinned: bool, plate_stuck: bool, plate_still: bool) -> None:
    """Whether an MPM is pinned, or quiet: not integrated again until its coil currents drift or its load changes.

    Pinned: it moved slower than ``V_REST`` with its glass and wall contacts stuck (or for
    ``QUIET_STEPS`` steps: Gauss–Seidel can leave a contact on the edge of its disc with a
    residual creep); a plate may slide over it. Quiet: pinned, its plate contact stuck too and
    the plate over it, if any, still. Its velocity is zeroed and its currents are kept.
    """
    m.quiet_steps = 0 if fast else m.quiet_steps + 1
    m.pinned = 1 if (not fast) and (pinned or m.quiet_steps >= QUIET_STEPS) else 0
    m.quiet = 1 if m.pinned == 1 and plate_still and (plate_stuck or m.quiet_steps >= QUIET_STEPS) else 0
    if m.pinned == 1:
        m.vel[0] = 0.0
        m.vel[1] = 0.0
        m.yaw_rate = 0.0
        m.quiet_current[0] = m.coil_current[0]
        m.quiet_current[1] = m.coil_current[1]


@njit(**_INLINE)
def currents_held(m: Rec) -> bool:
    """Whether an MPM's coil currents have not drifted ``REST_DRIFT_A`` since it was pinned (or fell quiet)."""
    quiet: bool = (
        abs(m.coil_current[0] - m.quiet_current[0]) < REST_DRIFT_A
        and abs(m.coil_current[1] - m.quiet_current[1]) < REST_DRIFT_A
    )
    return quiet


@njit(**_INLINE)
def stays_quiet(m: Rec) -> bool:
    """A quiet MPM whose coil currents held: a step cannot move it."""
    quiet: bool = m.quiet == 1 and currents_held(m)
    return quiet


# ==== one integrator step, one played sample, one block ====================================================


@njit(**_JIT)
def prepare_mpm(md: Rec, mpm: Rec, m: Rec, w: Rec, pl: Rec, ps: Rec, table: F64) -> tuple[float, float, float]:
    """One MPM before the solve: forces, normal forces, free velocity, contacts and their warm start.

    Newton's second law over the step ([Conveyor8] Eq. 1): the free velocity is the last one plus
    ``dt (F_em + F_m + m g θ) / m``; the friction forces of Eq. 1 are the contact impulses the
    solve adds. ``pl``, ``ps``: the plate over it (any plate's records when none is: its plate
    contact is then unloaded). Returns that plate's velocity and turn-rate change from this
    MPM's warm start.
    """
    x = m.pos[0]
    y = m.pos[1]
    # lever of the plate contact about the plate's mass centre (the MPM's top centre)
    if w.plate >= 0:
        w.arm[0] = mpm.cavity[0] + x - ps.pos[0]
        w.arm[1] = mpm.cavity[1] + y - ps.pos[1]
    else:
        w.arm[0] = 0.0
        w.arm[1] = 0.0
    frc = w.force
    map_forces(table, md, x, y, m.coil_current[0], m.coil_current[1], frc)
    normal_forces(md, m, w, frc[2])
    fx = frc[0] + md.mpm_mass * md.tilt_accel[0]
    fy = frc[1] + md.mpm_mass * md.tilt_accel[1]
    if md.friction_model == MODEL_LUGRE:
        fx, fy = lugre_forces(md, mpm, m, w, pl, ps, fx, fy)
    w.dv[0] = md.dt * fx * md.inv_mpm_mass
    w.dv[1] = md.dt * fy * md.inv_mpm_mass
    wall_contacts(md, m, w)
    w.u[0] = m.vel[0] + w.dv[0]
    w.u[1] = m.vel[1] + w.dv[1]
    friction_discs(md, mpm, m, w, ps)
    dvx, dvy, dw = warm_start(md, m, w, pl)
    if md.yaw:
        corner_contacts(md, mpm, m, w)
        yaw_warm_start(md, m, w)
    return dvx, dvy, dw


@njit(**_JIT)
def solve_free_mpms(md: Rec, mpms: Recs, table: F64, ms: Recs, pls: Recs, pst: Recs, mw: Recs, ck: Rec) -> None:
    """The awake MPMs under no plate: each prepared and solved alone (nothing couples them)."""
    for i in range(ms.shape[0]):
        w = mw[i]
        if w.plate < 0 and w.awake:
            prepare_mpm(md, mpms[i], ms[i], w, pls[0], pst[0], table)
            solve_mpm_alone(md, w, False, ck)
            ck.mpm_solves += 1


@njit(**_JIT)
def solve_plate(
    md: Rec, p: int, mpms: Recs, table: F64, ms: Recs, pls: Recs, pst: Recs, mw: Recs, pw: Recs, members: I64, ck: Rec
) -> None:
    """One plate and the MPMs under it, the cheapest way that is exact ([Conveyor8] Eqs. 1–2, 8).

    * Still plate, every MPM under it quiet: nothing can move (``HELD_ASLEEP``).
    * Still plate, some MPMs awake (their currents moved) and some quiet: the awake ones are
      solved alone against the plate held, and the quiet ones checked to hold it
      (:func:`quiet_mpms_hold`): a return phase, one MPM sliding under a plate the others hold
      (``HELD_BY_QUIET``). When they cannot, or the plate moves: the whole solve.
    * The whole solve (``SOLVED_WHOLE``): every MPM under it prepared, warm-started, and
      Gauss–Seidel over the plate and all of them (:func:`solve_plate_island`).
    """
    pl = pls[p]
    ps = pst[p]
    pwp = pw[p]
    pwp.n_struct = ps.struct_force[0] + ps.struct_force[1] + ps.struct_force[2] + ps.struct_force[3]
    awake = 0
    fresh = 0
    for k in range(pwp.members):
        w = mw[members[p, k]]
        if w.fresh and ps.still == 1 and not _mpm_can_take(md, w, 0.0, 0.0):
            # a support that cannot take even its own forces alone: it may lean on the plate (solved alone)
            w.awake = True
            ms[members[p, k]].quiet = 0
            ms[members[p, k]].pinned = 0
        if w.awake:
            awake += 1
        if mw[members[p, k]].fresh:
            fresh += 1
    pinned = 0
    for k in range(pwp.members):
        if mw[members[p, k]].pinned:
            pinned += 1
    mode = SOLVED_WHOLE
    row = members[p]
    if pinned > 0:
        _solve_plate_over(md, pl, ps, pwp, mpms, table, ms, mw, row, ck)
        if pinned_mpms_hold(md, pwp, mw, row):
            pwp.mode = SLID_ON_PINNED
            ck.pinned_plate_steps += 1
            return
        ck.pinned_plate_misses += 1
        for k in range(pwp.members):
            mw[row[k]].pinned = False
    elif ps.still == 1 and awake == 0 and fresh == 0:
        mode = HELD_ASLEEP
    elif ps.still == 1 and awake < pwp.members:
        for k in range(pwp.members):
            i = row[k]
            if mw[i].awake:
                prepare_mpm(md, mpms[i], ms[i], mw[i], pl, ps, table)
                solve_mpm_alone(md, mw[i], True, ck)
                ck.mpm_solves += 1
        if quiet_mpms_hold(md, pl, ps, pwp, ms, mw, row):
            mode = HELD_BY_QUIET
            ck.held_plate_steps += 1
        else:
            ck.held_plate_misses += 1
    pwp.mode = mode
    pwp.v[0] = 0.0
    pwp.v[1] = 0.0
    pwp.w = 0.0
    if mode != SOLVED_WHOLE:
        return
    for k in range(pwp.members):
        mw[row[k]].awake = True
    _solve_plate_over(md, pl, ps, pwp, mpms, table, ms, mw, row, ck)


@njit(**_JIT)
def _solve_plate_over(
    md: Rec, pl: Rec, ps: Rec, pwp: Rec, mpms: Recs, table: F64, ms: Recs, mw: Recs, row: I64, ck: Rec
) -> None:
    """Prepare every MPM under a plate, warm-start the plate, and Gauss–Seidel over them (pinned MPMs fixed)."""
    dvx = 0.0
    dvy = 0.0
    dw = 0.0
    for k in range(pwp.members):
        i = row[k]
        ax, ay, aw = prepare_mpm(md, mpms[i], ms[i], mw[i], pl, ps, table)
        if mw[i].awake:
            ck.mpm_solves += 1
        dvx += ax
        dvy += ay
        dw += aw
    vx = ps.vel[0] + md.dt * md.tilt_accel[0] + dvx
    vy = ps.vel[1] + md.dt * md.tilt_accel[1] + dvy
    vx, vy, wpl = structure_contact(md, pl, ps, pwp, vx, vy, ps.turn_rate + dw)
    pwp.v[0] = vx
    pwp.v[1] = vy
    pwp.w = wpl
    solve_plate_island(md, pl, pwp, mw, row, ck)


@njit(**_JIT)
def wake_mpms(md: Rec, mpms: Recs, table: F64, ms: Recs, pls: Recs, pst: Recs, mw: Recs, reloaded: bool) -> int:
    """Which MPMs are solved this step, and which stay put as supports that are only checked.

    An MPM pinned last step (at rest on its glass and walls) is not solved: quiet (under no plate,
    or under a still plate whose load did not change) with its currents unchanged, nothing about it
    changed; otherwise its forces
    are brought up to date (:func:`prepare_mpm`, without moving it) and it stays a support: of
    the still plate over it (checked by :func:`quiet_mpms_hold`), of the plate sliding over it
    (``pinned``, checked by :func:`pinned_mpms_hold`), or, under no plate, if it can take its
    own forces (:func:`_mpm_can_take`). Every other MPM is solved. LuGre rigs have no stick
    state: every MPM is solved. Returns how many MPMs under no plate are awake (:func:`solve_free_mpms`' work).
    """
    lugre = md.friction_model == MODEL_LUGRE
    free = 0
    for i in range(ms.shape[0]):
        w = mw[i]
        m = ms[i]
        p = w.plate
        still = p < 0 or pst[p].still == 1
        w.pinned = False
        w.fresh = False
        w.awake = lugre or m.pinned == 0
        if w.awake:
            m.quiet = 0
            m.pinned = 0
            free += p < 0
            continue
        if m.quiet == 1 and currents_held(m) and (p < 0 or (still and not reloaded)):
            continue  # quiet: nothing about it changed since it was last prepared
        q = max(p, 0)
        prepare_mpm(md, mpms[i], m, w, pls[q], pst[q], table)
        w.fresh = True
        m.quiet_current[0] = m.coil_current[0]
        m.quiet_current[1] = m.coil_current[1]
        if p < 0:
            w.awake = not _mpm_can_take(md, w, 0.0, 0.0)
        elif not still:
            w.pinned = True
        if w.awake:
            m.quiet = 0
            m.pinned = 0
            free += p < 0
    return free


@njit(**_JIT)
def finish_step(md: Rec, mpms: Recs, ms: Recs, pls: Recs, pst: Recs, mw: Recs, pw: Recs, cs: Recs, ck: Rec) -> None:
    """After the solves: the plates' and awake MPMs' motion, stick states, who falls quiet, and whether all rest.

    At rest (every MPM quiet, every plate still) whole steps are skipped until a converter
    output drifts ``REST_DRIFT_A`` from what it was when the rest began.
    """
    lugre = md.friction_model == MODEL_LUGRE
    rest = not lugre
    for p in range(pst.shape[0]):
        ps = pst[p]
        if pw[p].mode == SOLVED_WHOLE or pw[p].mode == SLID_ON_PINNED:
            structure_sticks(pw[p], ps)
            fast = move_plate(md, pls[p], ps, pw[p])
            ps.still = 0 if fast else 1
            if not fast:
                ps.vel[0] = 0.0
                ps.vel[1] = 0.0
                ps.turn_rate = 0.0
        if ps.still == 0:
            rest = False
    for i in range(ms.shape[0]):
        w = mw[i]
        m = ms[i]
        p = w.plate
        if w.awake:
            store_impulses(md, m, w)
            pinned, plate_stuck = stick_states(md, m, w)
            fast = move_mpm(md, mpms[i], m, w)
            settle_mpm(m, fast, pinned, plate_stuck, p < 0 or pst[p].still == 1)
        elif w.pinned:
            # a fixed support of its sliding plate: only its plate contact changed
            m.p_plate[0] = w.p_plate[0]
            m.p_plate[1] = w.p_plate[1]
            m.p_spin = w.p_spin
            mg = math.sqrt(w.p_plate[0] ** 2 + w.p_plate[1] ** 2 + w.p_spin**2)
            m.stuck[C_PLATE] = 1 if (w.r_plate > 0.0 and _inside(mg, w.r_plate)) else 0
            m.quiet = 1 if pst[p].still == 1 and m.stuck[C_PLATE] == 1 else 0
        else:
            # a support that held (under no plate, or holding its still plate): still at rest
            m.stuck[C_PLATE] = 1
            m.quiet = 1 if p < 0 or pst[p].still == 1 else 0
        if m.quiet == 0:
            rest = False
    ck.rest = 1 if rest else 0
    if rest:
        for c in range(cs.shape[0]):
            cs[c].rest_current = cs[c].current


@njit(**_JIT)
def integrator_step(
    md: Rec,
    mpms: Recs,
    table: F64,
    cs: Recs,
    ms: Recs,
    pls: Recs,
    pst: Recs,
    mw: Recs,
    pw: Recs,
    sp: Recs,
    members: I64,
    pairs: Recs,
    touches: F64,
    ck: Rec,
) -> None:
    """One step of ``dt`` of the MPMs and the plates (after the converters), in the order of docs/physics.md."""
    ck.steps += 1
    # (checked here first: most steps nothing moved that far, and the call is saved)
    reloaded = _support_moved(pls, ms, pst, ck) and refresh_support(md, mpms, ms, pls, pst, mw, pw, sp, members, ck)
    if wake_mpms(md, mpms, table, ms, pls, pst, mw, reloaded) > 0:
        solve_free_mpms(md, mpms, table, ms, pls, pst, mw, ck)
    for p in range(pst.shape[0]):
        solve_plate(md, p, mpms, table, ms, pls, pst, mw, pw, members, ck)
    if pairs.shape[0] > 0:
        plate_contacts(md, pls, pst, pw, pairs, touches, ck)
    finish_step(md, mpms, ms, pls, pst, mw, pw, cs, ck)


@njit(**_JIT)
def record_history(ms: Recs, pst: Recs, row: int, hist_plate: F64, hist_mpm: F64, hist_cur: F64, hist_nb: F64) -> None:
    """One history row: the state as of the last step (plates, MPMs, coil currents, glass normal forces).

    The glass normal force is the smallest since the last row, so that a sub-ms jump shows.
    """
    for p in range(pst.shape[0]):
        hist_plate[row, p, 0] = pst[p].pos[0]
        hist_plate[row, p, 1] = pst[p].pos[1]
    for i in range(ms.shape[0]):
        m = ms[i]
        hist_mpm[row, i, 0] = m.pos[0]
        hist_mpm[row, i, 1] = m.pos[1]
        hist_cur[row, i, 0] = m.coil_current[0]
        hist_cur[row, i, 1] = m.coil_current[1]
        nbm = m.normal_glass_min
        hist_nb[row, i] = nbm if nbm < np.inf else m.normal_glass
        m.normal_glass_min = np.inf


@njit(**_INLINE)
def history_tick(md: Rec, ck: Rec, ms: Recs, pst: Recs, hist: tuple[F64, F64, F64, F64]) -> None:
    """One played sample's history: a row every ``hist_every`` samples (while the block's rows last)."""
    if ck.hist_phase == 0 and ck.hist_rows < hist[0].shape[0]:
        record_history(ms, pst, ck.hist_rows, hist[0], hist[1], hist[2], hist[3])
        ck.hist_rows += 1
    ck.hist_phase += 1
    if ck.hist_phase >= md.hist_every:
        ck.hist_phase = 0


@njit(**_INLINE)
def take_sample(md: Rec, volts: F64, k: int, cs: Recs, ck: Rec) -> bool:
    """Add played sample ``k`` to the pending group; whether a group is complete and has input to step on.

    Integrator steps longer than the sample period average ``group`` samples (the
    group's mean input, kept in ``cs.held``). At rest with settled converters, samples equal to the held input are
    only counted: a whole group of them cannot change anything and is skipped.
    """
    nch = cs.shape[0]
    eq = ck.rest == 1 and ck.settled == 1
    if eq:
        for c in range(nch):
            if volts[c, k] != cs[c].held:
                eq = False
                break
    if eq:
        ck.held_samples += 1
    else:
        for c in range(nch):
            cs[c].acc += volts[c, k]
    ck.group_count += 1
    if ck.group_count < md.group:
        return False
    ck.group_count = 0
    if ck.held_samples == md.group:
        ck.held_samples = 0
        return False  # the whole group repeats the held input: nothing can change
    for c in range(nch):
        cs[c].held = (cs[c].acc + ck.held_samples * cs[c].held) / md.group
        cs[c].acc = 0.0
    ck.held_samples = 0
    return True


@njit(**_JIT)
def input_runs(volts: F64, n_samples: int, run_end: I64) -> None:
    """``run_end[k]``: the first sample after ``k`` whose input differs from sample ``k``'s on some channel.

    One pass a channel along its row (contiguous, no branch), then one backward over the samples:
    the kernel then knows how long the input holds without comparing every channel every sample.
    """
    for j in range(n_samples):
        run_end[j] = 0
    for c in range(volts.shape[0]):
        for j in range(1, n_samples):
            run_end[j] |= volts[c, j] != volts[c, j - 1]
    end = n_samples
    for j in range(n_samples - 1, -1, -1):
        changed = run_end[j]
        run_end[j] = end
        if changed:
            end = j


@njit(**_INLINE)
def held_run(volts: F64, k: int, run_end: I64, cs: Recs) -> int:
    """How many samples from ``k`` repeat the held input on every channel (0 unless sample ``k`` does)."""
    for c in range(cs.shape[0]):
        if volts[c, k] != cs[c].held:
            return 0
    span: int = run_end[k] - k
    return span


@njit(**_INLINE)
def history_span(md: Rec, ck: Rec, ms: Recs, pst: Recs, span: int, hist: tuple[F64, F64, F64, F64]) -> None:
    """:func:`history_tick` for ``span`` samples over which nothing steps, phase by phase."""
    he = md.hist_every
    left = span
    while left > 0:
        if ck.hist_phase == 0 and ck.hist_rows < hist[0].shape[0]:
            record_history(ms, pst, ck.hist_rows, hist[0], hist[1], hist[2], hist[3])
            ck.hist_rows += 1
        to_wrap = he - ck.hist_phase  # samples until the phase is 0 again, this one included
        if to_wrap > left:
            ck.hist_phase += left
            left = 0
        else:
            ck.hist_phase = 0
            left -= to_wrap


@njit(**_INLINE)
def _substep(
    md: Rec,
    chans: Recs,
    mpms: Recs,
    table: F64,
    cs: Recs,
    ms: Recs,
    plates: Recs,
    pst: Recs,
    mw: Recs,
    pw: Recs,
    sp: Recs,
    members: I64,
    pairs: Recs,
    touches: F64,
    ck: Rec,
    still: float,
) -> float:
    """One integrator substep: the converters, then a step unless at rest with the currents held.

    ``still < 0``: the converters' targets follow the held input (:func:`converter_lag`); else
    the rest's targets hold and ``still`` is :func:`rest_targets`' drift, returned updated
    (the coils' currents are then left for the caller to bring up to date: ``ck.stale``).
    """
    if still < 0.0:
        drift, moved = converter_lag(chans, cs, ck)
        if moved:
            coil_currents(mpms, cs, ms)
    else:
        drift, moved, still = rest_lag(chans, cs, ck, still)
        if moved:
            ck.stale = 1
    if ck.rest == 1 and drift < REST_DRIFT_A:
        return still  # at rest and the currents barely moved: the step would reproduce the state
    if ck.stale == 1:
        coil_currents(mpms, cs, ms)
        ck.stale = 0
    ck.rest_steps += ck.rest
    integrator_step(md, mpms, table, cs, ms, plates, pst, mw, pw, sp, members, pairs, touches, ck)
    return rest_targets(chans, cs) if still >= 0.0 else still  # a step at rest moves the rest currents


@njit(**_INLINE)
def _rest(
    k: int,
    span: int,
    md: Rec,
    chans: Recs,
    mpms: Recs,
    table: F64,
    cs: Recs,
    ms: Recs,
    plates: Recs,
    pst: Recs,
    mw: Recs,
    pw: Recs,
    sp: Recs,
    members: I64,
    pairs: Recs,
    touches: F64,
    ck: Rec,
    hist: tuple[F64, F64, F64, F64],
) -> int:
    """``span`` samples (whole groups) of a rest while the input repeats the held one: the samples used.

    With settled converters nothing can change (take_sample would skip each group): the samples are
    only counted, a run at a time. While the converters settle, what :func:`advance` does sample by
    sample, with the work that cannot change anything left out: the group means are the held input
    (a group of one or two equal samples averages to it exactly), so only the outputs still moving
    are stepped (:func:`rest_lag`), and the coils' currents are brought up to date only where they
    are read (a history row, a step). A step is integrated as soon as an output drifts
    ``REST_DRIFT_A`` from the rest; the window ends with the group in which everything settles or
    something wakes.
    """
    if ck.settled == 1:
        history_span(md, ck, ms, pst, span, hist)
        return span
    still = rest_targets(chans, cs)
    used = 0
    while used < span and ck.settled == 0 and ck.rest == 1:
        for _s in range(md.group):
            if ck.stale == 1 and ck.hist_phase == 0:
                coil_currents(mpms, cs, ms)
                ck.stale = 0
            history_tick(md, ck, ms, pst, hist)
        used += md.group
        ck.sample = k + used - 1
        for _sub in range(md.substeps):
            still = _substep(
                md, chans, mpms, table, cs, ms, plates, pst, mw, pw, sp, members, pairs, touches, ck, still
            )
    if ck.stale == 1:
        coil_currents(mpms, cs, ms)
        ck.stale = 0
    return used


@njit(**_JIT)
def advance(
    volts: F64,
    n_samples: int,
    run_end: I64,
    model: Recs,
    chans: Recs,
    mpms: Recs,
    table: F64,
    cs: Recs,
    ms: Recs,
    plates: Recs,
    pst: Recs,
    integrator: Recs,
    mw: Recs,
    pw: Recs,
    sp: Recs,
    members: I64,
    pairs: Recs,
    touches: F64,
    hist: tuple[F64, F64, F64, F64],
) -> int:
    """Advance the plant over ``n_samples`` played samples (rows of ``volts``: channels); the history rows written.

    The records are :mod:`.records`' (constants, state, per-step scratch: ``_drive.KernelRecords``);
    ``run_end`` is :func:`input_runs` of the block; ``touches`` receives the plates' first touches
    (:func:`plate_contacts`); ``hist`` the history rows (plates, MPMs, coil currents, glass normal forces).
    """
    md = model[0]
    ck = integrator[0]
    ck.touches = 0
    ck.hist_rows = 0
    k = 0
    while k < n_samples:
        span = held_run(volts, k, run_end, cs) if ck.rest == 1 and ck.group_count == 0 and md.group <= 2 else 0
        span -= span % md.group
        if span > 0:
            k += _rest(
                k, span, md, chans, mpms, table, cs, ms, plates, pst, mw, pw, sp, members, pairs, touches, ck, hist
            )
            continue
        history_tick(md, ck, ms, pst, hist)
        if take_sample(md, volts, k, cs, ck):
            ck.sample = k
            for _sub in range(md.substeps):
                _substep(md, chans, mpms, table, cs, ms, plates, pst, mw, pw, sp, members, pairs, touches, ck, -1.0)
        k += 1
    rows: int = ck.hist_rows
    return rows
