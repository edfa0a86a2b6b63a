"""Physical description of a rig for the simulator (geometry, magnets, friction, plate).

It only *describes* the device: :mod:`daqctl.sim_backend.physics` reads it. Defaults are [DAA2x2]'s 2×2 DAA;
coordinates follow [DAA2x2] Fig. 1 and [Conveyor8] Fig. 1b. How: docs/internals/rig.md."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MagnetConfig(_Frozen):
    """A permanent magnet: a cuboid (MPM, [DAA2x2] FPM) or a cylinder ([Conveyor8] FPM), magnetised along z."""

    shape: Literal["cuboid", "cylinder"] = "cuboid"
    #: Cuboid: (a_x, a_y, height); cylinder: (diameter, diameter, height), mm.
    dimensions_mm: tuple[Pos, Pos, Pos] = (2.0, 2.0, 1.2)
    #: Remanent polarisation J = µ0·M, T ([DAA2x2] Table 1: MPM 1.22 T, FPM 1.43 T).
    polarization_t: Pos = 1.22
    mass_mg: Pos = 34.0


class GeometryConfig(_Frozen):
    """Where the magnets and wires of one EDA sit ([DAA2x2] Fig. 1 / Table 1, [Conveyor8] Table 1)."""

    #: Cavity minus MPM, per axis: the MPM's travel between two corners (0.2 mm in both papers).
    stroke_mm: Pos = 0.2
    #: Centre-to-centre distance from a centred MPM to each of its four FPMs (on ±x, ±y).
    #: [DAA2x2] shares FPMs between neighbours at a 9.9 mm pitch, so 4.95 mm; the printed
    #: d1 = 2.6 mm (MPM side to FPM) does not add up with that pitch (1 + 2.6 + 1.1 = 4.7).
    fpm_center_distance_mm: Pos = 4.95
    #: Height of the FPMs' centre above the glass layer top, mm. Not printed: 0.58 mm puts them
    #: just below the MPM's mid-height (0.6 mm), a slight downward pull, with which the return
    #: "jump" sets in at 8–9 A as [DAA2x2] §5.2 reports (at the MPM's mid-height they pull
    #: neither up nor down).
    fpm_z_center_mm: Finite = 0.58
    #: Depth of the x wires below the MPM's bottom face ([DAA2x2] d2 = 0.185 mm).
    x_wire_depth_mm: Pos = 0.185
    #: Depth of the y wires below the MPM's bottom face ([DAA2x2] d3 = 0.253 mm).
    y_wire_depth_mm: Pos = 0.253
    #: Offsets of the thin filaments of one coil across their length, from the cavity centre, mm,
    #: each carrying the coil current. Not printed: two 2-filament wires (chosen; the same for x
    #: and y, so the x/y asymmetry comes only from the two depths). A single pair gives at most
    #: 1.2 mN/A, too little to beat the 2 mN corner force at the published 1.5 A.
    wire_offsets_mm: tuple[Finite, ...] = (-0.6, -0.2, 0.2, 0.6)
    #: Half length of each thin-filament wire segment integrated in Eq. 2, mm.
    wire_half_length_mm: Pos = 5.0
    #: Height of the MPM top above the structure's top face ([DAA2x2] d4 = 0.2 mm): where a
    #: tilted plate would touch down.
    mpm_protrusion_mm: Pos = 0.2


class ContactFriction(_Frozen):
    """Friction coefficients of one contact (multiplied by that contact's normal force)."""

    #: Static coefficient (Coulomb f_s / N, [Conveyor8] Eq. 8; Stribeck F_s / N, [DAA2x2] Eq. 3).
    mu_s: NonNeg
    #: Kinetic coefficient (Coulomb f_c / N; Stribeck F_c / N, the settling value as v → ∞).
    mu_k: NonNeg


class StribeckConfig(_Frozen):
    """Bengisu–Akay Stribeck curve ([DAA2x2] Eq. 3): transition speed v0 and decay factor ζ."""

    v0_mm_s: Pos = 0.5
    zeta_s_per_mm: Pos = 5.0


class LuGreConfig(_Frozen):
    """LuGre bristle model ([PiezoStage]): σ0, σ1, σ2 per newton of normal force, Stribeck speed vs."""

    #: Bristle stiffness per unit normal force, 1/µm (σ0/N).
    sigma0_per_um: Pos = 0.2
    #: Bristle damping per unit normal force, s/m (σ1/N).
    sigma1_s_per_m: NonNeg = 2.0
    #: Viscous coefficient per unit normal force, s/m (σ2/N).
    sigma2_s_per_m: NonNeg = 0.0
    vs_mm_s: Pos = 1.0


class FrictionConfig(_Frozen):
    """Friction at every contact of the MPM ([Conveyor8] Eq. 1: F_f1 plate, F_f2 glass, F_f3 wall)."""

    model: Literal["coulomb", "stribeck", "lugre"] = "coulomb"
    #: MPM top on the plate (F_f1).
    plate: ContactFriction = ContactFriction(mu_s=0.3, mu_k=0.25)
    #: MPM bottom on the glass layer (F_f2).
    glass: ContactFriction = ContactFriction(mu_s=0.3, mu_k=0.25)
    #: MPM side on the cavity wall it is pressed to (F_f3; the holding current adds to its normal force).
    wall: ContactFriction = ContactFriction(mu_s=0.3, mu_k=0.25)
    #: Plate on the structure, where a tilted plate touches down past the array's edge.
    structure: ContactFriction = ContactFriction(mu_s=0.5, mu_k=0.4)
    stribeck: StribeckConfig = StribeckConfig()
    lugre: LuGreConfig = LuGreConfig()
    #: Relative standard deviation of each MPM's coefficients (seeded): the friction
    #: heterogeneity [DAA2x2] §5.1 blames for asynchronous MPMs. 0 makes the EDAs identical.
    spread: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = 0.0


class CollisionConfig(_Frozen):
    """MPM impacts on the cavity walls ([DAA2x2] Eqs. 4–5, structure static: u_b = 0, m_b ≫ m_a)."""

    #: ``constant``: c_r = ``restitution``; ``weir_tallon``: c_r from Eq. 5 (α = 1, plane–plane),
    #: capped at ``restitution``.
    model: Literal["constant", "weir_tallon"] = "constant"
    restitution: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.3
    #: Eq. 5 inputs: yield pressure Y (GPa), equivalent modulus E* (GPa), density ρ (kg/m³).
    yield_gpa: Pos = 7.0
    e_star_gpa: Pos = 110.0
    density_kg_m3: Pos = 7500.0


class PlateConfig(_Frozen):
    """The conveyed glass plate ([DAA2x2] §4.1: 416 mg, 22 × 22 × 0.13 mm)."""

    #: What reports call it (``plates_touched``, each plate's pose): unique among the rig's plates.
    name: Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]{0,31}$")] = "plate"
    mass_mg: Pos = 416.0
    size_mm: tuple[Pos, Pos] = (22.0, 22.0)
    #: Initial centre of mass in array coordinates, mm; ``None``: centre of the actuators.
    start_center_mm: tuple[Finite, Finite] | None = None
    #: Tilt of the array (gravity along +x, +y), mrad: the set-up error [DAA2x2] §5.3 suspects.
    tilt_mrad: tuple[Finite, Finite] = (0.0, 0.0)
    #: Let the plate turn about z (3 DoF, [DAA2x2] Table 2): MPMs that switch at different times
    #: (uneven load, friction heterogeneity, [DAA2x2] §5.1) give it a torque; each MPM's top face
    #: resists its spin. ``false``: the plate only translates.
    rotation: bool = True


class CameraConfig(_Frozen):
    """The camera over the plate ([DAA2x2]: 0.694 µm/pixel; [Conveyor8]: 10.42 µm/pixel)."""

    resolution_um: NonNeg = 0.694
    #: Standard deviation of the seeded measurement noise, µm.
    noise_um: NonNeg = 0.0


class ForceMapConfig(_Frozen):
    """Force maps over the stroke (magpylib), cached on disk keyed by a hash of the parameters."""

    #: Grid points per axis over the stroke.
    grid: Annotated[int, Field(ge=3, le=201)] = 21
    #: Cells per axis of the MPM mesh for the magnet–magnet force (charge model, [DAA2x2] Eq. 1).
    magnet_mesh: Annotated[int, Field(ge=2, le=40)] = 8
    #: Segments per wire for the Lorentz force ([DAA2x2] Eq. 2).
    wire_segments: Annotated[int, Field(ge=10, le=5000)] = 200


class YawConfig(_Frozen):
    """In-plane rotation of each MPM about z (experimental; docs/physics.md, "Holding current and straightness").

    With it, an MPM is a rigid square with a yaw angle and rate: its corners are the contact
    points with the four cavity walls, wall impulses at a corner give it torque, the plate and
    glass contacts add friction torques, and the FPMs a small-angle torque (magpylib).
    """

    enabled: bool = False
    #: Largest face-angle error of an MPM (out of square), mrad; each MPM draws its x-face and
    #: y-face errors uniformly in ±this (seeded). [Conveyor8] §2.4: MPM sides 8–16 µm short, i.e.
    #: up to ~4 mrad between opposite sides over 2 mm.
    face_error_mrad: NonNeg = 4.0


class PhysicsConfig(BaseModel):
    """Parameters of the simulated actuator array and plate ([DAA2x2] by default)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = 0
    mpm: MagnetConfig = MagnetConfig()
    fpm: MagnetConfig = MagnetConfig(dimensions_mm=(2.2, 2.2, 1.0), polarization_t=1.43, mass_mg=45.0)
    geometry: GeometryConfig = GeometryConfig()
    friction: FrictionConfig = FrictionConfig()
    collision: CollisionConfig = CollisionConfig()
    #: The plate (one). With ``plates`` given it is their first, so that what reads one plate reads that one.
    plate: PlateConfig = PlateConfig()
    #: Several plates on one array (``[[physics.plates]]``), each with its own size, mass, start and camera
    #: reading; they are stopped at contact, never pass through. Empty: the one ``plate``.
    plates: tuple[PlateConfig, ...] = ()
    camera: CameraConfig = CameraConfig()
    force_map: ForceMapConfig = ForceMapConfig()
    yaw: YawConfig = YawConfig()
    #: MPM Young's modulus ([Conveyor8]: 160 GPa), for the support forces ([Conveyor8] Eq. 13).
    mpm_young_gpa: Pos = 160.0
    #: Integrator step, µs; the played samples are averaged (or sub-stepped) onto it.
    integrator_dt_us: Annotated[float, Field(ge=0.5, le=200.0, allow_inf_nan=False)] = 10.0
    gravity_m_s2: Pos = 9.81

    @model_validator(mode="before")
    @classmethod
    def _first_plate(cls, data: object) -> object:
        """``[physics.plate]`` and ``[[physics.plates]]`` are two ways to say one thing: one of them only."""
        if isinstance(data, dict) and data.get("plates"):
            if "plate" in data:
                raise ValueError("plate: give either [physics.plate] or [[physics.plates]], not both")
            data = {**data, "plate": data["plates"][0]}
        return data

    @property
    def all_plates(self) -> tuple[PlateConfig, ...]:
        """Every plate on the array, in order (the one ``plate`` when no ``plates`` are given)."""
        return self.plates or (self.plate,)

    @model_validator(mode="after")
    def _consistent(self) -> PhysicsConfig:
        g = self.geometry
        if g.fpm_center_distance_mm <= (self.mpm.dimensions_mm[0] + self.fpm.dimensions_mm[0]) / 2 + g.stroke_mm:
            raise ValueError("geometry.fpm_center_distance_mm: the FPMs would overlap the cavity")
        if not g.wire_offsets_mm:
            raise ValueError("geometry.wire_offsets_mm: at least one wire per coil")
        self._plates_consistent()
        if self.yaw.enabled and any(p.rotation for p in self.all_plates):
            raise ValueError(
                "yaw.enabled: the experimental MPM yaw assumes a plate that does not turn; set plate.rotation = false"
            )
        return self

    def _plates_consistent(self) -> None:
        """Several plates: distinct names, each start given, one array tilt, no two overlapping at the start."""
        plates = self.all_plates
        if len(plates) < 2:
            return
        names = [p.name for p in plates]
        for i, name in enumerate(names):
            if names.index(name) != i:
                raise ValueError(f"plates[{i}].name: {name!r} is already the name of plates[{names.index(name)}]")
        for i, p in enumerate(plates):
            if p.start_center_mm is None:
                raise ValueError(f"plates[{i}].start_center_mm: with several plates each plate's start must be given")
            if p.tilt_mrad != plates[0].tilt_mrad:
                raise ValueError(f"plates[{i}].tilt_mrad: the tilt is the array's; every plate must give the same")
        for i, a in enumerate(plates):
            for j in range(i):
                b = plates[j]
                assert a.start_center_mm is not None and b.start_center_mm is not None
                gap = max(
                    abs(a.start_center_mm[k] - b.start_center_mm[k]) - (a.size_mm[k] + b.size_mm[k]) / 2 for k in (0, 1)
                )
                if gap < 0:
                    raise ValueError(f"plates[{i}].start_center_mm: it starts overlapping plates[{j}] ({b.name!r})")
