"""The typed records the kernel reads and writes: parameters, state and per-step scratch, by name.

Each is a numpy structured dtype the plant fills and the kernel reads by field name, so packing and unpacking
cannot disagree. Units are SI unless the field name says otherwise. How: docs/internals/simulator.md."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

F8 = np.float64
I8 = np.int64

#: Most corner contacts of a yawing MPM: 4 walls × 4 corners.
CORNER_SLOTS = 16

#: Model constants (one record): integrator, masses, geometry, friction and collision laws.
MODEL = np.dtype(
    [
        ("dt", F8),  # integrator step, s
        ("substeps", I8),  # integrator steps per played sample (sample period ≥ dt)
        ("group", I8),  # played samples averaged into one step (sample period < dt)
        ("hist_every", I8),  # played samples per history row
        ("map_x0", F8),  # first grid coordinate of the force maps, m (the same along x and y)
        ("map_dx", F8),  # grid spacing of the force maps, m
        ("mpm_mass", F8),  # kg
        ("gravity", F8),  # m/s²
        ("half_stroke", F8),  # travel of an MPM centre from its cavity centre to a wall, m
        ("tilt_accel", F8, (2,)),  # g × the array's tilt about y and x: the in-plane pull of gravity, m/s²
        ("mpm_half", F8, (2,)),  # half sides of the MPM's top face, m
        ("support_stiffness", F8),  # Hooke's k = E A / H of one MPM ([Conveyor8] Eq. 13), N/m
        ("protrusion", F8),  # height of an MPM's top above the structure, m
        ("friction_model", I8),  # MODEL_COULOMB, MODEL_STRIBECK or MODEL_LUGRE (kernel)
        ("stribeck_v0", F8),  # [DAA2x2] Eq. 3: v0, m/s
        ("stribeck_zeta", F8),  # [DAA2x2] Eq. 3: ζ, s/m
        ("collision_model", I8),  # 0: constant restitution, 1: Weir–Tallon ([DAA2x2] Eq. 5)
        ("restitution", F8),  # c_r (the cap of Weir–Tallon)
        ("weir_tallon_c", F8),  # Y^(5/8) E*^(-1/2) ρ^(-1/8): c_r = c · u^(-1/4)
        ("lugre_sigma0", F8),  # [PiezoStage]: bristle stiffness σ0, 1/m
        ("lugre_sigma1", F8),  # σ1, s/m
        ("lugre_sigma2", F8),  # σ2 (viscous), s/m
        ("lugre_vs", F8),  # Stribeck speed of LuGre, m/s
        ("mu_s_structure", F8),  # friction of a tipped plate on the structure
        ("mu_k_structure", F8),
        ("yaw", np.bool_),  # experimental MPM yaw on
        ("mpm_inertia", F8),  # MPM moment of inertia about z, kg m²
        ("fpm_yaw_stiffness", F8),  # k of the FPMs' torque −k ψ on a yawed MPM, N m/rad
        ("torsion_lever", F8),  # mean lever of a pressed square face's friction, a (√2 + asinh 1) / 6, m
        # derived from the above by the plant (once, not every step)
        ("inv_mpm_mass", F8),  # 1 / mpm_mass
        ("inv_mpm_inertia", F8),  # 1 / mpm_inertia with yaw on, else 0
    ],
    align=True,
)

#: Constants of one plate (one record per plate, rig order).
PLATE = np.dtype(
    [
        ("mass", F8),  # kg
        ("inv_mass", F8),  # 1 / mass
        ("half", F8, (2,)),  # half width and height, m
        ("inertia", F8),  # moment of inertia about z, kg m² (0: the plate does not turn)
        ("inv_inertia", F8),  # 1 / inertia when the plate turns, else 0
        ("pair_mass", F8),  # 1 / (1/m_mpm + 1/m_plate): effective mass of an MPM–plate contact, kg
        ("spin_k", F8),  # inverse effective mass of a plate contact's spin row, lever² / I
        ("corner_lever", F8),  # half diagonal: lever of its corners on the structure, m
        ("corner_spin_k", F8),  # inverse effective mass of the structure's spin row
    ],
    align=True,
)

#: One converter per played channel (zeros: nothing is wired to the channel).
CHANNEL = np.dtype(
    [
        ("gain", F8),  # A/V
        ("offset", F8),  # A
        ("i_max", F8),  # saturation, A (at most 10 A)
        ("alpha", F8),  # first-order lag over one step: 1 − e^(−dt/τ)
    ],
    align=True,
)

#: Constants of one EDA (rig order).
MPM = np.dtype(
    [
        ("cavity", F8, (2,)),  # centre of its cavity in the array, m
        ("mu_s", F8, (3,)),  # static friction of its glass, plate and wall contacts (seeded spread)
        ("mu_k", F8, (3,)),  # kinetic friction of the same
        ("face_error", F8, (2,)),  # face-angle errors of its x and y faces, rad (yaw only)
        ("coil_channel", I8, (2,)),  # channel index of its x and y coils, −1 when not wired
        ("coil_sign", I8, (2,)),  # +1 / −1: the coil's wiring sign
    ],
    align=True,
)

#: What each channel's converter holds between blocks.
CHANNEL_STATE = np.dtype(
    [
        ("current", F8),  # converter output, A
        ("acc", F8),  # sum of the pending group's inputs, V
        ("held", F8),  # the input of the current step: the last group's mean, V
        ("rest_current", F8),  # output when the current rest began, A
        ("target", F8),  # what the output settles on for the held input (kept through a rest), A
    ],
    align=True,
)

#: The mechanical state of one MPM, and what the next step warm-starts from.
MPM_STATE = np.dtype(
    [
        ("pos", F8, (2,)),  # centre's offset from the cavity centre, m
        ("vel", F8, (2,)),  # m/s
        ("support", F8),  # the plate's weight on it, N ([Conveyor8] Eqs. 9–13)
        ("support_pos", F8, (2,)),  # pos at the last support solve
        ("bristle", F8, (2, 2)),  # LuGre bristle deflection of its glass and plate contacts, m
        ("coil_current", F8, (2,)),  # x and y coil currents after the converters, A
        ("normal_glass", F8),  # glass normal force of the last step, N (NaN before the first)
        ("normal_glass_min", F8),  # smallest one since the last history row, N
        ("p_glass", F8, (2,)),  # last step's contact impulses (warm start), N s
        ("p_plate", F8, (2,)),
        ("p_wall_n", F8, (2,)),  # normal impulse of its x and y walls
        ("p_wall_t", F8, (2,)),  # friction impulse along them
        ("p_spin", F8),  # torsion impulse of its plate contact ÷ lever (plate rotation), N s
        ("yaw", F8),  # yaw angle ψ, rad
        ("yaw_rate", F8),  # rad/s
        ("p_corner", F8, (CORNER_SLOTS, 2)),  # corner impulses (normal, friction) by wall and corner
        ("stuck", I8, (3,)),  # 1 while its glass, plate, wall contact sticks
        ("quiet", I8),  # 1: at rest with every contact stuck; not integrated until its currents or load change
        ("pinned", I8),  # 1: at rest on its glass and walls (the plate over it may slide): a fixed support
        ("quiet_steps", I8),  # steps in a row it moved slower than V_REST
        ("quiet_current", F8, (2,)),  # its coil currents when it fell quiet, A
    ],
    align=True,
)

#: One plate's state and its contact with the structure (one record per plate).
PLATE_STATE = np.dtype(
    [
        ("pos", F8, (2,)),  # mass centre in the array, m
        ("vel", F8, (2,)),  # m/s
        ("turn", F8),  # about z, rad, counter-clockwise
        ("turn_rate", F8),  # rad/s
        ("struct_force", F8, (4,)),  # normal force at each corner resting on the structure, N
        ("support_pos", F8, (2,)),  # pos at the last support solve
        ("support_turn", F8),  # turn at the last support solve
        ("p_struct", F8, (2,)),  # last friction impulse of the structure, N s
        ("p_struct_spin", F8),  # its spin impulse (÷ the corners' lever), N s
        ("struct_stuck", I8),  # 1 while the structure contact sticks
        ("still", I8),  # 1: it did not move last step (its MPMs may then be solved against it held)
    ],
    align=True,
)

#: The integrator's own bookkeeping (one record per plant).
INTEGRATOR = np.dtype(
    [
        ("group_count", I8),  # samples of the pending group received
        ("held_samples", I8),  # samples of the pending group equal to the held input
        ("hist_phase", I8),  # samples since the last history row (mod hist_every)
        ("rest", I8),  # 1: everything at rest (whole steps are skipped while the currents hold)
        ("settled", I8),  # 1: every converter output reached its target
        ("support_valid", I8),  # 0 until the first support solve
        ("sample", I8),  # index of the played sample being integrated, in its block
        ("touches", I8),  # plate contacts written to the block's touch list
        ("hist_rows", I8),  # history rows written so far in the block
        ("stale", I8),  # 1: converter outputs moved since the coils' currents were last set from them
        ("steps", I8),  # counters: steps integrated,
        ("support_solves", I8),  # support solves,
        ("sweeps", I8),  # Gauss–Seidel sweeps,
        ("mpm_solves", I8),  # MPMs solved (a quiet one is not),
        ("held_plate_steps", I8),  # plate-steps solved with the plate held by its quiet MPMs,
        ("held_plate_misses", I8),  # and tries where they could not hold it (then solved whole),
        ("pinned_plate_steps", I8),  # plate-steps solved sliding over its pinned MPMs,
        ("pinned_plate_misses", I8),  # and tries where they could not stay pinned,
        ("rest_steps", I8),  # steps taken from rest: everything still, only coil currents drifting
    ],
    align=True,
)

#: A pair of plates and their contact (one record per pair a < b: (0, 1), (0, 2), …, (1, 2), …).
PLATE_PAIR = np.dtype(
    [
        ("a", I8),  # plate indices
        ("b", I8),
        ("touching", I8),  # 1 from the step they touch until they are apart again
        ("gap", F8),  # their separation along the contact normal, m (negative: overlap), when near
        ("min_gap", F8),  # the smallest gap seen since the plant started, m
        ("normal", F8, (2,)),  # unit normal from a to b
        ("point", F8, (2,)),  # contact point in the array, m
        ("p_n", F8),  # normal impulse of the last step, N s
    ],
    align=True,
)

#: Per-step scratch of one MPM (rebuilt every step; kept in the plant so a block allocates nothing).
MPM_WORK = np.dtype(
    [
        ("force", F8, (3,)),  # FPM + Lorentz force from the maps, N (x, y, z)
        ("u", F8, (2,)),  # velocity being solved for (free velocity + contact impulses / m), m/s
        ("dv", F8, (2,)),  # velocity change of this step's applied forces, m/s
        ("gap_rate", F8, (2,)),  # gap to the nearer wall of each axis ÷ dt, m/s
        ("side", I8, (2,)),  # −1 / +1: the wall of each axis in contact, 0: none
        ("n_glass", F8),  # normal force on the glass, N
        ("n_plate", F8),  # normal force between MPM and plate, N
        ("r_glass", F8),  # friction disc radii (impulse), N s
        ("r_plate", F8),
        ("mu_wall", F8),  # friction coefficient of its walls this step
        ("p_glass", F8, (2,)),  # impulses being solved for, N s
        ("p_plate", F8, (2,)),
        ("p_wall_n", F8, (2,)),
        ("p_wall_t", F8, (2,)),
        ("p_spin", F8),
        ("arm", F8, (2,)),  # lever of its plate contact from the plate's mass centre, m
        ("m_slide", F8),  # effective mass of its plate contact's sliding rows (plate rotation), kg
        ("support_at", F8, (2,)),  # where the plate rests on it (overlap centroid), m
        ("support_ok", np.bool_),  # whether its top is under the plate
        ("support_n", F8),  # solve_support's result, N
        ("plate", I8),  # the plate over it (the one covering most of its top), −1: none
        ("overlap", F8),  # area of its top under that plate, m²
        ("awake", np.bool_),  # solved and integrated this step
        ("pinned", np.bool_),  # a fixed support of the plate sliding over it this step (not integrated)
        ("fresh", np.bool_),  # a support whose forces were brought up to date this step (to be checked)
        # experimental yaw: the corner contacts of this step
        ("w", F8),  # yaw rate being solved for, rad/s
        ("n_corner", I8),
        ("c_slot", I8, (CORNER_SLOTS,)),  # wall and corner of each contact ((2 axis + side) 4 + corner)
        ("c_axis", I8, (CORNER_SLOTS,)),
        ("c_side", F8, (CORNER_SLOTS,)),
        ("c_ln", F8, (CORNER_SLOTS,)),  # lever of the normal impulse
        ("c_lt", F8, (CORNER_SLOTS,)),  # lever of the friction impulse
        ("c_kn", F8, (CORNER_SLOTS,)),  # effective inverse masses, 1/m + l²/I
        ("c_kt", F8, (CORNER_SLOTS,)),
        ("c_bias", F8, (CORNER_SLOTS,)),  # target normal speed (gap closing, or −c_r × impact speed)
        ("c_pn", F8, (CORNER_SLOTS,)),
        ("c_pt", F8, (CORNER_SLOTS,)),
    ],
    align=True,
)

#: Per-step scratch of one plate (one record per plate).
PLATE_WORK = np.dtype(
    [
        ("members", I8),  # how many MPMs are under it (their indices: its row of the member table)
        ("mode", I8),  # this step: HELD_ASLEEP, HELD_BY_QUIET, SLID_ON_PINNED or SOLVED_WHOLE (kernel)
        ("v", F8, (2,)),  # plate velocity being solved for, m/s
        ("w", F8),  # plate turn rate being solved for, rad/s
        ("n_struct", F8),  # total normal force of the structure, N
        ("r_struct", F8),  # its friction disc radius, N s
        ("p_struct", F8, (2,)),  # its impulses being solved for
        ("p_struct_spin", F8),
        ("struct_n", F8, (4,)),  # solve_support's corner forces
        ("support_mat", F8, (3, 3)),  # its normal equations
        ("support_rhs", F8, (3,)),
    ],
    align=True,
)

#: Scratch of the support solve: one point per MPM, then the plate's four corners (reused plate by plate).
SUPPORT_POINT = np.dtype(
    [
        ("dx", F8),  # offset from the plate's mass centre, m
        ("dy", F8),
        ("gap", F8),  # how far below the MPM tops it is (the structure: the protrusion), m
        ("active", np.bool_),  # in the active set
    ],
    align=True,
)


def build(dtype: np.dtype[Any], rows: Sequence[Mapping[str, Any]]) -> NDArray[np.void]:
    """Records of ``dtype`` from one mapping per record, field by field name.

    Every field must be given, and no other: a misspelt or forgotten field is an error here,
    not a zero (or a neighbour's value) read by the kernel.

    Raises:
        KeyError: a field is missing, or a name is not a field of ``dtype``.
    """
    names = dtype.names or ()
    for row in rows:
        if set(row) != set(names):
            missing = sorted(set(names) - set(row))
            extra = sorted(set(row) - set(names))
            raise KeyError(f"{dtype}: missing fields {missing}, unknown fields {extra}")
    return np.array([tuple(row[n] for n in names) for row in rows], dtype=dtype)
