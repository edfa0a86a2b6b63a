# mypy: disable-error-code="misc,untyped-decorator"
# (numba's @njit is untyped: "untyped-decorator" and "misc" are the only codes relaxed here.)
"""The integrator of the array and its plate: one numba-compiled loop over played samples.

Everything per sample lives here so that one block of samples costs one call. The
physics, per integrator step of ``dt``:

1. converters: ``I* = clip(gain·V + offset, ±I_max)`` then the first-order lag
   ``I += (1 − e^{−dt/τ})(I* − I)`` (the current source as seen by the coil);
2. forces on each MPM from the tabulated maps: FPMs + Σ coil current × force per
   ampere (seed 000 Eqs. 3–7, seed 001 Eqs. 1–2), bilinear in (x, y);
3. normal forces (seed 000 Fig. 3a): plate share ``S_i`` from the support model,
   bottom ``N_b = m g + S_i − F_z``; when the magnetic and Lorentz z force exceeds
   weight and load the MPM lifts off the glass (``N_b = 0``, the "jump" of seed 001 §5.2)
   and presses the plate with what is left;
4. Newton's second law (seed 000 Eqs. 1–2) with the contacts solved at velocity level
   by projected Gauss–Seidel: each friction impulse is the one that makes the contact
   stick, clipped to the friction disc ``μ N dt``; μ_s while a contact sticks, the
   kinetic law (Coulomb Eq. 8 of seed 000, or the Stribeck curve Eq. 3 of seed 001)
   while it slips. Cavity walls are unilateral constraints whose normal impulse
   carries the wall friction (F_f3, raised by a holding current). LuGre (seed 002) is a
   force law with a bristle state per contact instead;
5. positions, then impacts on the walls: ``v_a = −c_r u_a`` (seed 001 Eq. 4 with the
   structure static, ``u_b = 0``, ``m_b ≫ m_a``), c_r constant or Weir–Tallon (Eq. 5).

A step whose inputs did not change, taken from a state at rest (every velocity
below ``V_REST``, every contact stuck, every converter settled) would reproduce
that state: it is skipped, which is most of the device time of a 20 ms pulse.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Speeds below this (m/s) count as rest for skipping quiescent steps.
V_REST = 1e-7
#: Impact speeds below this (m/s) stop instead of bouncing.
V_BOUNCE = 1e-4
#: Plate or MPM travel (m) after which the support forces are solved again.
SUPPORT_RESOLVE_M = 1e-6
PGS_ITERATIONS = 12
PGS_TOL = 1e-14

MODEL_COULOMB = 0
MODEL_STRIBECK = 1
MODEL_LUGRE = 2

# contact slots per MPM
C_GLASS = 0
C_PLATE = 1
C_WALL = 2


@njit(cache=True)
def _interp(grid, x0, dx, n, x, y, out, scale, add):
    """Bilinear interpolation of a (n, n, 3) map at (x, y), clamped to the grid."""
    fx = (x - x0) / dx
    fy = (y - x0) / dx
    if fx < 0.0:
        fx = 0.0
    if fy < 0.0:
        fy = 0.0
    if fx > n - 1.0:
        fx = n - 1.0
    if fy > n - 1.0:
        fy = n - 1.0
    ix = int(fx)
    iy = int(fy)
    if ix > n - 2:
        ix = n - 2
    if iy > n - 2:
        iy = n - 2
    tx = fx - ix
    ty = fy - iy
    for c in range(3):
        v = ((1.0 - tx) * (1.0 - ty) * grid[ix, iy, c] + tx * (1.0 - ty) * grid[ix + 1, iy, c]
             + (1.0 - tx) * ty * grid[ix, iy + 1, c] + tx * ty * grid[ix + 1, iy + 1, c])
        if add:
            out[c] += scale * v
        else:
            out[c] = scale * v


@njit(cache=True)
def solve_support(px, py, half_w, half_h, weight, sx, sy, s_ok, k_mpm, gap, out_mpm, out_struct):
    """Support forces on a rigid plate (seed 000 Eqs. 9–13, generalised to any layout).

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

    Returns:
        Number of MPMs in contact.
    """
    n = sx.shape[0]
    ns = 4
    tot = n + ns
    dxs = np.empty(tot)
    dys = np.empty(tot)
    gaps = np.zeros(tot)
    active = np.zeros(tot, dtype=np.bool_)
    for i in range(n):
        dxs[i] = sx[i] - px
        dys[i] = sy[i] - py
        active[i] = s_ok[i]
    cx = (-1.0, 1.0, 1.0, -1.0)
    cy = (-1.0, -1.0, 1.0, 1.0)
    for j in range(ns):
        dxs[n + j] = cx[j] * half_w
        dys[n + j] = cy[j] * half_h
        gaps[n + j] = gap
    h = 0.0
    a = 0.0
    b = 0.0
    for _ in range(4 * tot):
        mat = np.zeros((3, 3))
        rhs = np.zeros(3)
        rhs[0] = weight / k_mpm
        cnt = 0
        for j in range(tot):
            if active[j]:
                cnt += 1
                v0 = 1.0
                v1 = dxs[j]
                v2 = dys[j]
                mat[0, 0] += v0 * v0
                mat[0, 1] += v0 * v1
                mat[0, 2] += v0 * v2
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
        det = np.linalg.det(mat) if cnt >= 3 else 0.0
        if cnt < 3 or abs(det) < 1e-9 * abs(scale):
            added = False
            for j in range(n, tot):
                if not active[j]:
                    active[j] = True
                    added = True
            if added:
                continue
            break
        sol = np.linalg.solve(mat, rhs)
        h = sol[0]
        a = sol[1]
        b = sol[2]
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


@njit(cache=True)
def _mu_slip(model, mus, muk, v, v0, zeta):
    """Friction coefficient of a slipping contact at relative speed ``v``."""
    if model == MODEL_STRIBECK:
        # Bengisu–Akay (seed 001 Eq. 3): parabola up to F_s at v0, then decay to F_c.
        if v < v0:
            return mus * (1.0 - (v - v0) * (v - v0) / (v0 * v0))
        return muk + (mus - muk) * math.exp(-zeta * (v - v0))
    return muk


@njit(cache=True)
def _clip_disc(px, py, r):
    m = math.sqrt(px * px + py * py)
    if m > r:
        if m > 0.0:
            s = r / m
            return px * s, py * s, True
        return 0.0, 0.0, True
    return px, py, False


@njit(cache=True)
def advance(volts, n_samples, st, ist, maps_axis0, maps_dx, mag, cxm, cym, prm, iprm, mu_s, mu_k,
            cav, hist_every, hist_plate, hist_mpm, hist_cur, hist_nb):
    """Advance the plant over ``n_samples`` played samples (rows of ``volts`` are channels).

    ``st``/``ist`` hold the whole float/int state (layout in :mod:`.plant`); ``prm``/``iprm``
    the parameters. Returns the number of history rows written.
    """
    nch = volts.shape[0]
    n_mpm = cav.shape[0]
    ngrid = mag.shape[0]
    # ---- parameters
    dt = prm[0]
    m = prm[1]
    mp = prm[2]
    g = prm[3]
    half = prm[4]
    gtx = prm[5]
    gty = prm[6]
    plate_hw = prm[7]
    plate_hh = prm[8]
    mpm_hx = prm[9]
    mpm_hy = prm[10]
    k_sup = prm[11]
    gap = prm[12]
    v0 = prm[13]
    zeta = prm[14]
    restit = prm[15]
    wt_c = prm[16]
    sig0 = prm[17]
    sig1 = prm[18]
    sig2 = prm[19]
    vs = prm[20]
    mus_struct = prm[21]
    muk_struct = prm[22]
    model = iprm[0]
    group = iprm[1]
    substeps = iprm[2]
    collision_model = iprm[3]
    # channel parameters at prm[32 + 4*c ...]
    # coil wiring at iprm[8 + ...]: per MPM, x then y: channel index or -1, and sign
    # ---- state layout (see plant.py)
    o_ich = 0
    o_acc = o_ich + nch
    o_prev = o_acc + nch
    o_pos = o_prev + nch
    o_vel = o_pos + 2 * n_mpm
    o_plate = o_vel + 2 * n_mpm
    o_sup = o_plate + 4
    o_struct = o_sup + n_mpm
    o_ref = o_struct + 4
    o_z = o_ref + 2 + 2 * n_mpm
    o_cur = o_z + 6 * n_mpm
    o_nb = o_cur + 2 * n_mpm
    # int state: 0 acc count, 1 rest, 2 sample counter (mod hist_every), 3 support valid,
    # 4.. stuck flags (3 per MPM), then structure stuck
    F = np.zeros(3)
    sxp = np.empty(n_mpm)
    syp = np.empty(n_mpm)
    sok = np.zeros(n_mpm, dtype=np.bool_)
    sup_tmp = np.empty(n_mpm)
    str_tmp = np.empty(4)
    ustar = np.empty((n_mpm, 2))
    nb = np.empty(n_mpm)
    nt = np.empty(n_mpm)
    side = np.zeros((n_mpm, 2), dtype=np.int64)
    p_glass = np.zeros((n_mpm, 2))
    p_plate = np.zeros((n_mpm, 2))
    p_wn = np.zeros((n_mpm, 2))
    p_wt = np.zeros((n_mpm, 2))
    r_glass = np.empty(n_mpm)
    r_plate = np.empty(n_mpm)
    mu_wall = np.empty(n_mpm)
    vin = np.empty(nch)
    rows = 0
    inv_m = 1.0 / m
    inv_mp = 1.0 / mp
    m_eff = 1.0 / (inv_m + inv_mp)
    for k in range(n_samples):
        # ---- history at the sample clock (state as of the last step)
        if ist[2] == 0 and rows < hist_plate.shape[0]:
            hist_plate[rows, 0] = st[o_plate]
            hist_plate[rows, 1] = st[o_plate + 1]
            for i in range(n_mpm):
                hist_mpm[rows, i, 0] = st[o_pos + 2 * i]
                hist_mpm[rows, i, 1] = st[o_pos + 2 * i + 1]
                hist_cur[rows, i, 0] = st[o_cur + 2 * i]
                hist_cur[rows, i, 1] = st[o_cur + 2 * i + 1]
                hist_nb[rows, i] = st[o_nb + i]
            rows += 1
        ist[2] += 1
        if ist[2] >= hist_every:
            ist[2] = 0
        for c in range(nch):
            st[o_acc + c] += volts[c, k]
        ist[0] += 1
        if ist[0] < group:
            continue
        for c in range(nch):
            vin[c] = st[o_acc + c] / group
            st[o_acc + c] = 0.0
        ist[0] = 0
        same = True
        for c in range(nch):
            if vin[c] != st[o_prev + c]:
                same = False
            st[o_prev + c] = vin[c]
        if same and ist[1] == 1:
            continue  # at rest under unchanged inputs: the step would reproduce the state
        for _sub in range(substeps):
            # ---- 1. converters
            settled = True
            for c in range(nch):
                gain = prm[32 + 4 * c]
                off = prm[33 + 4 * c]
                imax = prm[34 + 4 * c]
                alpha = prm[35 + 4 * c]
                target = gain * vin[c] + off
                if target > imax:
                    target = imax
                if target < -imax:
                    target = -imax
                cur = st[o_ich + c]
                cur += alpha * (target - cur)
                if abs(target - cur) < 1e-12:
                    cur = target
                else:
                    settled = False
                st[o_ich + c] = cur
            # ---- 2. coil currents
            for i in range(n_mpm):
                for ax in range(2):
                    ch = iprm[8 + 4 * i + 2 * ax]
                    sg = iprm[9 + 4 * i + 2 * ax]
                    st[o_cur + 2 * i + ax] = st[o_ich + ch] * sg if ch >= 0 else 0.0
            px = st[o_plate]
            py = st[o_plate + 1]
            # ---- 3. support forces (re-solved when anything moved)
            moved = ist[3] == 0
            if abs(px - st[o_ref]) > SUPPORT_RESOLVE_M or abs(py - st[o_ref + 1]) > SUPPORT_RESOLVE_M:
                moved = True
            for i in range(n_mpm):
                if (abs(st[o_pos + 2 * i] - st[o_ref + 2 + 2 * i]) > SUPPORT_RESOLVE_M
                        or abs(st[o_pos + 2 * i + 1] - st[o_ref + 3 + 2 * i]) > SUPPORT_RESOLVE_M):
                    moved = True
            if moved:
                for i in range(n_mpm):
                    cxi = cav[i, 0] + st[o_pos + 2 * i]
                    cyi = cav[i, 1] + st[o_pos + 2 * i + 1]
                    lo_x = max(cxi - mpm_hx, px - plate_hw)
                    hi_x = min(cxi + mpm_hx, px + plate_hw)
                    lo_y = max(cyi - mpm_hy, py - plate_hh)
                    hi_y = min(cyi + mpm_hy, py + plate_hh)
                    sok[i] = hi_x > lo_x and hi_y > lo_y
                    sxp[i] = 0.5 * (lo_x + hi_x)
                    syp[i] = 0.5 * (lo_y + hi_y)
                solve_support(px, py, plate_hw, plate_hh, mp * g, sxp, syp, sok, k_sup, gap, sup_tmp, str_tmp)
                for i in range(n_mpm):
                    st[o_sup + i] = sup_tmp[i]
                    st[o_ref + 2 + 2 * i] = st[o_pos + 2 * i]
                    st[o_ref + 3 + 2 * i] = st[o_pos + 2 * i + 1]
                for j in range(4):
                    st[o_struct + j] = str_tmp[j]
                st[o_ref] = px
                st[o_ref + 1] = py
                ist[3] = 1
            n_struct = st[o_struct] + st[o_struct + 1] + st[o_struct + 2] + st[o_struct + 3]
            # ---- 4. forces, normal forces, free velocities
            for i in range(n_mpm):
                x = st[o_pos + 2 * i]
                y = st[o_pos + 2 * i + 1]
                _interp(mag, maps_axis0, maps_dx, ngrid, x, y, F, 1.0, False)
                _interp(cxm, maps_axis0, maps_dx, ngrid, x, y, F, st[o_cur + 2 * i], True)
                _interp(cym, maps_axis0, maps_dx, ngrid, x, y, F, st[o_cur + 2 * i + 1], True)
                s_i = st[o_sup + i]
                lift = F[2] - m * g
                if lift > s_i:
                    nb[i] = 0.0
                    nt[i] = lift
                else:
                    nb[i] = s_i - lift
                    nt[i] = s_i
                st[o_nb + i] = nb[i]
                fx = F[0] + m * gtx
                fy = F[1] + m * gty
                for ax in range(2):
                    p = st[o_pos + 2 * i + ax]
                    side[i, ax] = -1 if p <= -half + 1e-12 else (1 if p >= half - 1e-12 else 0)
                if model == MODEL_LUGRE:
                    # LuGre (seed 002): F = N (σ0 z + σ1 ż + σ2 v), ż = v − σ0 |v| z / g(v),
                    # z updated implicitly in |v| for stability; velocities of the last step.
                    for c in range(2):
                        if c == 0:
                            vrx = st[o_vel + 2 * i]
                            vry = st[o_vel + 2 * i + 1]
                            nn = nb[i]
                        else:
                            vrx = st[o_vel + 2 * i] - st[o_plate + 2]
                            vry = st[o_vel + 2 * i + 1] - st[o_plate + 3]
                            nn = nt[i]
                        sp = math.sqrt(vrx * vrx + vry * vry)
                        gv = mu_k[i, c] + (mu_s[i, c] - mu_k[i, c]) * math.exp(-(sp / vs) * (sp / vs))
                        den = 1.0 + dt * sig0 * sp / gv
                        zx0 = st[o_z + 6 * i + 2 * c]
                        zy0 = st[o_z + 6 * i + 2 * c + 1]
                        zx = (zx0 + dt * vrx) / den
                        zy = (zy0 + dt * vry) / den
                        st[o_z + 6 * i + 2 * c] = zx
                        st[o_z + 6 * i + 2 * c + 1] = zy
                        ffx = nn * (sig0 * zx + sig1 * (zx - zx0) / dt + sig2 * vrx)
                        ffy = nn * (sig0 * zy + sig1 * (zy - zy0) / dt + sig2 * vry)
                        fx -= ffx
                        fy -= ffy
                        if c == 1:
                            st[o_plate + 2] += dt * ffx * inv_mp
                            st[o_plate + 3] += dt * ffy * inv_mp
                ustar[i, 0] = st[o_vel + 2 * i] + dt * fx * inv_m
                ustar[i, 1] = st[o_vel + 2 * i + 1] + dt * fy * inv_m
                # friction disc radii (impulse), μ_s while stuck, the kinetic law while slipping
                if model != MODEL_LUGRE:
                    vg = math.sqrt(st[o_vel + 2 * i] ** 2 + st[o_vel + 2 * i + 1] ** 2)
                    mu = mu_s[i, C_GLASS] if ist[4 + 3 * i + C_GLASS] == 1 else _mu_slip(
                        model, mu_s[i, C_GLASS], mu_k[i, C_GLASS], vg, v0, zeta)
                    r_glass[i] = mu * nb[i] * dt
                    vpx = st[o_vel + 2 * i] - st[o_plate + 2]
                    vpy = st[o_vel + 2 * i + 1] - st[o_plate + 3]
                    vp = math.sqrt(vpx * vpx + vpy * vpy)
                    mu = mu_s[i, C_PLATE] if ist[4 + 3 * i + C_PLATE] == 1 else _mu_slip(
                        model, mu_s[i, C_PLATE], mu_k[i, C_PLATE], vp, v0, zeta)
                    r_plate[i] = mu * nt[i] * dt
                    vw = vg
                    mu_wall[i] = mu_s[i, C_WALL] if ist[4 + 3 * i + C_WALL] == 1 else _mu_slip(
                        model, mu_s[i, C_WALL], mu_k[i, C_WALL], vw, v0, zeta)
                else:
                    r_glass[i] = 0.0
                    r_plate[i] = 0.0
                    mu_wall[i] = mu_k[i, C_WALL]
                p_glass[i, 0] = 0.0
                p_glass[i, 1] = 0.0
                p_plate[i, 0] = 0.0
                p_plate[i, 1] = 0.0
                p_wn[i, 0] = 0.0
                p_wn[i, 1] = 0.0
                p_wt[i, 0] = 0.0
                p_wt[i, 1] = 0.0
            vpl_x = st[o_plate + 2] + dt * gtx
            vpl_y = st[o_plate + 3] + dt * gty
            ist_s = 4 + 3 * n_mpm
            if model != MODEL_LUGRE:
                vpm = math.sqrt(st[o_plate + 2] ** 2 + st[o_plate + 3] ** 2)
                mu = mus_struct if ist[ist_s] == 1 else _mu_slip(model, mus_struct, muk_struct, vpm, v0, zeta)
            else:
                mu = muk_struct
            r_struct = mu * n_struct * dt
            ps_x = 0.0
            ps_y = 0.0
            # ---- 4b. projected Gauss–Seidel on the contact impulses
            for _it in range(PGS_ITERATIONS):
                change = 0.0
                for i in range(n_mpm):
                    # walls: unilateral normal impulse, then friction along the wall
                    for ax in range(2):
                        sd = side[i, ax]
                        if sd != 0:
                            # impulse λ ≥ 0 pushes away from the wall until u·side ≤ 0
                            vn = ustar[i, ax] * sd
                            old = p_wn[i, ax]
                            new = old + m * vn
                            if new < 0.0:
                                new = 0.0
                            d = new - old
                            if d != 0.0:
                                p_wn[i, ax] = new
                                ustar[i, ax] -= d * sd * inv_m
                                change += abs(d)
                            t = 1 - ax
                            old = p_wt[i, ax]
                            r = mu_wall[i] * p_wn[i, ax]
                            new = old - m * ustar[i, t]
                            if new > r:
                                new = r
                            if new < -r:
                                new = -r
                            d = new - old
                            if d != 0.0:
                                p_wt[i, ax] = new
                                ustar[i, t] += d * inv_m
                                change += abs(d)
                    # glass layer under the MPM
                    if r_glass[i] > 0.0:
                        ox = p_glass[i, 0]
                        oy = p_glass[i, 1]
                        nx, ny, _c = _clip_disc(ox - m * ustar[i, 0], oy - m * ustar[i, 1], r_glass[i])
                        ustar[i, 0] += (nx - ox) * inv_m
                        ustar[i, 1] += (ny - oy) * inv_m
                        p_glass[i, 0] = nx
                        p_glass[i, 1] = ny
                        change += abs(nx - ox) + abs(ny - oy)
                    # plate on the MPM top (impulse on the MPM, the opposite on the plate)
                    if r_plate[i] > 0.0:
                        ox = p_plate[i, 0]
                        oy = p_plate[i, 1]
                        rvx = ustar[i, 0] - vpl_x
                        rvy = ustar[i, 1] - vpl_y
                        nx, ny, _c = _clip_disc(ox - m_eff * rvx, oy - m_eff * rvy, r_plate[i])
                        ustar[i, 0] += (nx - ox) * inv_m
                        ustar[i, 1] += (ny - oy) * inv_m
                        vpl_x -= (nx - ox) * inv_mp
                        vpl_y -= (ny - oy) * inv_mp
                        p_plate[i, 0] = nx
                        p_plate[i, 1] = ny
                        change += abs(nx - ox) + abs(ny - oy)
                if r_struct > 0.0:
                    nx, ny, _c = _clip_disc(ps_x - mp * vpl_x, ps_y - mp * vpl_y, r_struct)
                    vpl_x += (nx - ps_x) * inv_mp
                    vpl_y += (ny - ps_y) * inv_mp
                    change += abs(nx - ps_x) + abs(ny - ps_y)
                    ps_x = nx
                    ps_y = ny
                if change < PGS_TOL * dt:
                    break
            # ---- stick/slip states: stuck when the impulse stayed strictly inside its disc
            all_stuck = True
            for i in range(n_mpm):
                if model != MODEL_LUGRE:
                    mg = math.sqrt(p_glass[i, 0] ** 2 + p_glass[i, 1] ** 2)
                    stuck = 1 if (r_glass[i] > 0.0 and mg < r_glass[i] * (1.0 - 1e-9)) else 0
                    ist[4 + 3 * i + C_GLASS] = stuck
                    if stuck == 0 and nb[i] > 0.0:
                        all_stuck = False
                    mg = math.sqrt(p_plate[i, 0] ** 2 + p_plate[i, 1] ** 2)
                    stuck = 1 if (r_plate[i] > 0.0 and mg < r_plate[i] * (1.0 - 1e-9)) else 0
                    ist[4 + 3 * i + C_PLATE] = stuck
                    if stuck == 0 and nt[i] > 0.0:
                        all_stuck = False
                    wstuck = 1
                    for ax in range(2):
                        if side[i, ax] != 0:
                            r = mu_wall[i] * p_wn[i, ax]
                            if not (abs(p_wt[i, ax]) < r * (1.0 - 1e-9)):
                                wstuck = 0
                    ist[4 + 3 * i + C_WALL] = wstuck
                else:
                    all_stuck = False
            if model != MODEL_LUGRE:
                mg = math.sqrt(ps_x * ps_x + ps_y * ps_y)
                ist[ist_s] = 1 if (r_struct > 0.0 and mg < r_struct * (1.0 - 1e-9)) else 0
            # ---- 5. positions and wall impacts
            fast = False
            for i in range(n_mpm):
                for ax in range(2):
                    u = ustar[i, ax]
                    p = st[o_pos + 2 * i + ax] + dt * u
                    if p > half or p < -half:
                        sd = 1.0 if p > half else -1.0
                        p = half * sd
                        impact = u * sd
                        if impact > V_BOUNCE:
                            cr = restit
                            if collision_model == 1:
                                # Weir & Tallon (seed 001 Eq. 5) with α = 1 (plane–plane), capped
                                cr = min(restit, wt_c * impact ** -0.25)
                            u = -cr * u  # seed 001 Eq. 4 with u_b = 0 and m_b ≫ m_a
                        else:
                            u = 0.0
                    st[o_pos + 2 * i + ax] = p
                    st[o_vel + 2 * i + ax] = u
                    if abs(u) > V_REST:
                        fast = True
            st[o_plate + 2] = vpl_x
            st[o_plate + 3] = vpl_y
            st[o_plate] += dt * vpl_x
            st[o_plate + 1] += dt * vpl_y
            if abs(vpl_x) > V_REST or abs(vpl_y) > V_REST:
                fast = True
            rest = settled and all_stuck and not fast and model != MODEL_LUGRE
            if rest:
                for i in range(n_mpm):
                    st[o_vel + 2 * i] = 0.0
                    st[o_vel + 2 * i + 1] = 0.0
                st[o_plate + 2] = 0.0
                st[o_plate + 3] = 0.0
            ist[1] = 1 if rest else 0
    return rows
