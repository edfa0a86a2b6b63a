"""Plates over any MPMs of a larger array, and several plates (``daa-4x4``: 16 EDAs at the 2×2 array's pitch).

Each test plays sequences on the simulated card with the plant attached (:func:`play_on_plant`),
as the CLI does, and reads what the simulated plates and MPMs did.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daqctl.planner.table import load_step_table
from daqctl.rig import Rig, load_rig
from daqctl.rig.physics import PhysicsConfig
from daqctl.sim_backend.physics.plant import ArrayPlant
from daqctl.sim_backend.physics.run import play_on_plant

RIGS = Path(__file__).resolve().parents[4] / "deploy" / "rigs"
#: The left and right 2 × 3 blocks of the 4 × 4 array (A1…A16 row-major from the origin, 9.9 mm pitch).
LEFT_BLOCK = ["A1", "A2", "A5", "A6", "A9", "A10"]
RIGHT_BLOCK = ["A3", "A4", "A7", "A8", "A11", "A12"]


def with_plates(rig: Rig, *plates: dict[str, Any]) -> Rig:
    """``rig`` with its ``[[physics.plates]]`` replaced (each a PlateConfig's fields over the rig's first plate's)."""
    assert rig.physics is not None
    dump = rig.physics.model_dump()
    first = dump.pop("plate")
    dump["plates"] = [{**first, **p} for p in plates]
    return rig.model_copy(update={"physics": PhysicsConfig.model_validate(dump)})


def x_steps(driving_a: float, repeat: int) -> dict[str, Any]:
    step = {"type": "step", "axis": "x", "direction": "+", "driving_a": driving_a, "return_a": 7.0, "repeat": repeat}
    return {"pulse_ms": 20, "items": [step]}


@pytest.fixture(scope="module")
def daa4() -> Rig:
    return load_rig(RIGS / "daa-4x4.toml")


@pytest.mark.slow
def test_a_plate_driven_across_the_array_is_handed_over_and_steps_as_on_the_2x2(daa4: Rig) -> None:
    """A 22 mm plate from the left 2 × 3 block of MPMs to the right one: 19.8 mm, MPMs handed over under it.

    The plate starts centred on the left block (centre (4.95, 9.9) mm: six MPM tops under it)
    and ends on the right block; in between it rests on two or three columns, six to nine
    MPMs. Its steps in the middle of the run must be within 10 % of daa-2x2's step table at
    the same current: the same EDAs and the same plate, the weight shared over 6–9 MPMs
    instead of 4 (at 2.5 A the one-plate 4 × 4 steps are 56–57 µm against 56–57 µm on the 2 × 2;
    at 2 A, near the x threshold where the step is ill-conditioned, they differ by 17 %, so
    the run is at 2.5 A). Every step is integrated, so the run is long (~120 s of device time).
    """
    rig = with_plates(daa4, {"name": "plate", "start_center_mm": (4.95, 9.9)})
    plant = ArrayPlant(rig)
    assert plant.supports() == {"plate": []}  # nothing solved yet
    driving_a = 2.5
    per_run = 50
    steps: list[float] = []
    seen: list[list[str]] = []
    for _ in range(8):  # bounded: 400 steps at most; 19.8 mm at ~56 µm a step is ~350
        plant, _, motion = play_on_plant(rig, x_steps(driving_a, per_run), plant=plant)
        steps += [s[0] for s in motion["steps_um"]]  # type: ignore[attr-defined]
        seen.append(plant.supports()["plate"])
        if plant.plate_centre_um()[0] >= 24_750.0:
            break
    x, y = plant.plate_centre_um()
    assert x >= 24_750.0, f"the plate reached only x = {x:.0f} µm after {len(steps)} steps"
    assert sorted(plant.supports()["plate"]) == sorted(RIGHT_BLOCK)
    # handed over: on the way it rested on columns 2 and 3 together (A2 with A3), neither block alone
    assert any("A2" in s and "A3" in s for s in seen), seen
    # the middle third of the run, against the 2×2 table at the same current (interpolated)
    n = len(steps)
    middle = np.array(steps[n // 3 : 2 * n // 3])
    table = load_step_table(RIGS / "daa-2x2.steps.csv")
    curve = table.curve("x", "+", 0.0)
    expected = float(np.interp(driving_a, [r.driving_a for r in curve], [r.step_um for r in curve]))
    assert abs(middle.mean() / expected - 1.0) < 0.10, (middle.mean(), expected)
    # the plate went straight: y within 1 % of the travel (the 2×2's own drift at 3 A is ~1.8 %, docs/physics.md)
    assert abs(y - 9_900.0) < 0.01 * (x - 4_950.0)


def test_the_mpms_under_a_plate_change_as_it_moves_and_carry_its_weight(daa4: Rig) -> None:
    """Each MPM carries the plate covering most of its top; the weights sum to the plate's ([Conveyor8] Eqs. 9–11)."""
    for centre, expected in (
        ((4.95, 9.9), LEFT_BLOCK),
        ((24.75, 9.9), RIGHT_BLOCK),
        ((14.85, 9.9), ["A2", "A3", "A6", "A7", "A10", "A11"]),
        ((9.9, 9.9), ["A1", "A2", "A3", "A5", "A6", "A7", "A9", "A10", "A11"]),
    ):
        rig = with_plates(daa4, {"name": "plate", "start_center_mm": centre})
        plant, _, _ = play_on_plant(rig, {"items": [{"type": "wait", "ms": 1}]})
        assert sorted(plant.supports()["plate"], key=lambda a: int(a[1:])) == expected, centre
        ms = plant.records.mpm_state
        weight = 416e-6 * 9.81
        loads = ms["support"]
        assert loads.min() >= 0.0
        # force balance of Eq. 9 (the plate's mass centre is over its MPMs: nothing on the structure)
        assert loads.sum() == pytest.approx(weight, rel=1e-9)
        free = [i for i, a in enumerate(plant.actuators) if a not in expected]
        assert np.all(loads[free] == 0.0)


def test_two_plates_driven_towards_each_other_stop_at_contact_reported_without_overlap(daa4: Rig) -> None:
    """The shipped rig's two plates, 1.1 mm apart, each stepped towards the other until they touch.

    Each cycle steps the left plate +x (its four MPMs driven together, then returned one by one)
    and the right plate −x. They close ~90 µm a cycle, so they touch within 13 cycles; the
    16 played keep pressing them together. The contact is reported once, where the plates
    meet (x ≈ 14.85 mm, the seam; y on the seam within the plates' shared side), and the
    smallest gap the kernel measured between their turned footprints, every step they were
    near, is not below −0.1 µm: the unilateral contact lets the gap close, never be crossed
    (0.1 µm: the plates' turns are integrated after the contact row, ~ω·dt·11 mm per step).
    """
    left = ["A5", "A6", "A9", "A10"]
    right = ["A7", "A8", "A11", "A12"]

    def block_step(mpms: list[str], sign: float) -> list[dict[str, Any]]:
        drive = {"type": "pulse", "coils": [f"{a}.x" for a in mpms], "current_a": 3.0 * sign, "width_ms": 20}
        back = [{"type": "pulse", "coils": [f"{a}.x"], "current_a": -7.0 * sign, "width_ms": 20} for a in mpms]
        return [drive, *back]

    cycle = block_step(left, +1.0) + block_step(right, -1.0)
    plant, _, motion = play_on_plant(daa4, {"items": cycle * 16})
    touched = motion["plates_touched"]
    assert isinstance(touched, list) and len(touched) == 1, touched
    touch = touched[0]
    assert touch["plates"] == ["left", "right"]
    at_x, at_y = touch["at_um"]
    lx, _ = plant.plate_centre_um("left")
    rx, _ = plant.plate_centre_um("right")
    assert lx + 11_000 - 20 < at_x < rx - 11_000 + 20  # on the seam between the facing edges
    assert 14_850 - 11_000 < at_y < 14_850 + 11_000
    assert 0.0 < touch["t_s"] < 16 * 0.2
    (gap,) = plant.plate_gaps()
    assert gap["smallest_gap_um"] is not None and gap["smallest_gap_um"] >= -0.1, gap
    assert gap["touching"]
    assert gap["gap_um"] is not None and abs(gap["gap_um"]) < 0.1  # pressed together at the end
    # they did close the 1.1 mm: each moved about half of it towards the other
    plates = motion["plates"]
    assert isinstance(plates, dict)
    dl = plates["left"]["displacement_um"][0]
    dr = plates["right"]["displacement_um"][0]
    assert dl > 400.0 and dr < -400.0
    assert dl - dr == pytest.approx(1_100.0, abs=5.0)


def test_an_mpm_under_no_plate_moves_to_its_corner_and_drives_nothing(daa4: Rig) -> None:
    """A1 (under neither plate) pulsed to x+ alone: it switches corner; no plate and no other MPM moves."""
    plant, _, motion = play_on_plant(daa4, {"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 3.0}]})
    assert plant.supports() == {"left": ["A5", "A6", "A9", "A10"], "right": ["A7", "A8", "A11", "A12"]}
    assert plant.corners()["A1"] == "x+y-"
    assert all(c == "x-y-" for a, c in plant.corners().items() if a != "A1")
    plates = motion["plates"]
    assert isinstance(plates, dict)
    for name in ("left", "right"):
        assert plates[name]["displacement_um"] == [0.0, 0.0]
        assert plant.plate_rotation_mrad(name) == 0.0
    assert motion["plates_touched"] == []
    # 1.1 mm apart: too far to be measured at any step (the kernel measures pairs within 10 µm)
    assert plant.plate_gaps() == [
        {"plates": ["left", "right"], "touching": False, "smallest_gap_um": None, "gap_um": None}
    ]
