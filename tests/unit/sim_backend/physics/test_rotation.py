"""The plate's rotation about z (``[physics.plate] rotation``, on in daa-2x2).

The plate is a rigid body in x, y and its turn about z. Each MPM's top face drags it at its
own lever and resists its spin over the face; nothing else gives it a torque. These tests pin
the symmetry (no torque, no turn), the sign of a turn, and its convergence in the integrator
step. Numbers measured 2026-12-12 on daa-2x2.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from daqctl.errors import ConfigError
from daqctl.rig.config import Rig, load_rig
from daqctl.sim_backend.physics.kernel import solve_support
from daqctl.sim_backend.physics.run import play_on_plant
from tests.conftest import step_seq

RIGS = Path(__file__).resolve().parents[4] / "deploy" / "rigs"

pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")


@pytest.fixture(scope="module")
def daa() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


def _with(rig: Rig, *, plate: dict[str, Any] | None = None, dt_us: float | None = None) -> Rig:
    assert rig.physics is not None
    ph = rig.physics
    update: dict[str, Any] = {}
    if plate:
        update["plate"] = ph.plate.model_copy(update=plate)
    if dt_us is not None:
        update["integrator_dt_us"] = dt_us
    return rig.model_copy(update={"physics": ph.model_copy(update=update)})


def _push(coils: list[str]) -> dict[str, Any]:
    """One 3 A driving pulse on some MPMs only, then 20 ms for the plate to settle."""
    return {"pulse_ms": 20, "items": [{"type": "pulse", "coils": coils, "current_a": 3.0}, {"type": "wait", "ms": 20}]}


def test_the_2x2_rig_lets_the_plate_turn_and_the_conveyor_does_not(daa: Rig) -> None:
    conveyor = load_rig(RIGS / "conveyor-8.toml")
    assert daa.physics is not None and daa.physics.plate.rotation
    assert conveyor.physics is not None and not conveyor.physics.plate.rotation  # see its rig file


@pytest.mark.slow
def test_a_plate_centred_on_identical_mpms_does_not_turn(daa: Rig) -> None:
    """All four MPMs start in x−y−, so their centroid is (4.85, 4.85) mm: a plate centred there
    loads them equally, they switch together, and the friction has no torque about the centre."""
    centred = {"start_center_mm": (4.85, 4.85)}
    turning, _, m_turn = play_on_plant(_with(daa, plate={**centred, "rotation": True}), step_seq("x", 3.0))
    _, _, m_flat = play_on_plant(_with(daa, plate={**centred, "rotation": False}), step_seq("x", 3.0))
    assert abs(turning.plate_rotation_mrad()) < 1e-4  # round-off: 0.1 µrad, ~0.5 nm at a contact
    assert m_turn["steps_um"][0][0] == pytest.approx(m_flat["steps_um"][0][0], rel=1e-4)  # type: ignore[index]
    assert m_turn["steps_um"][0][0] > 20.0  # type: ignore[index]


@pytest.mark.slow
@pytest.mark.parametrize(("row", "sign"), [(["A1.x", "A2.x"], 1.0), (["A3.x", "A4.x"], -1.0)])
def test_pushing_one_row_turns_the_plate_about_the_other(daa: Rig, row: list[str], sign: float) -> None:
    """The y = 0 row pushed +x (below the plate's centre) turns it counter-clockwise, the y = 9.9 mm
    row clockwise; the held row's static friction keeps its translation to a few µm.
    Measured: +0.656 / −0.728 mrad at 10 µs, +0.649 / −0.716 at 5 µs; x 5.2 / 6.0 µm."""
    turns = []
    for dt_us in (10.0, 5.0):
        plant, _, motion = play_on_plant(_with(daa, dt_us=dt_us), _push(row))
        turn = plant.plate_rotation_mrad()
        assert sign * turn > 0.3
        assert 1.0 < motion["displacement_um"][0] < 15.0  # type: ignore[index]
        assert motion["final_rotation_mrad"] == turn
        turns.append(turn)
    assert turns[1] == pytest.approx(turns[0], rel=0.05)  # converged in the integrator step


def test_pushing_one_column_moves_nothing(daa: Rig) -> None:
    """Two MPMs on the left pushed +x: their sliding friction cannot beat the static friction of
    the two that stay, and pushing along the line through them has no lever to turn the plate."""
    plant, _, motion = play_on_plant(daa, _push(["A1.x", "A3.x"]))
    assert abs(motion["displacement_um"][0]) < 0.05  # type: ignore[index]
    assert abs(plant.plate_rotation_mrad()) < 1e-3


def test_y_drift_of_six_steps_converges_in_the_integrator_step(daa: Rig) -> None:
    """The turning plate drifts towards −y over six +x steps (the MPMs ride their y− walls, so the
    loaded contacts are off the plate's centre line). Measured: −4.23 µm at 10 µs, −4.24 at 5 µs,
    −4.18 at 2.5 µs. The final angle is a residue of larger turns back and forth (0.07 / 0.11 /
    0.24 mrad): not converged at the 0.1 mrad level, so it is not asserted."""
    drifts = []
    for dt_us in (10.0, 5.0):
        _, _, motion = play_on_plant(_with(daa, dt_us=dt_us), step_seq("x", 3.0, repeat=6))
        drifts.append(motion["displacement_um"][1])  # type: ignore[index]
    assert drifts[0] < -1.0
    assert drifts[1] == pytest.approx(drifts[0], rel=0.05)


def test_experimental_yaw_with_a_turning_plate_is_refused(daa: Rig, tmp_path: Path) -> None:
    assert daa.physics is not None
    with pytest.raises(ValidationError, match=r"plate\.rotation = false"):
        daa.physics.model_validate({**daa.physics.model_dump(), "yaw": {"enabled": True}})
    text = (RIGS / "daa-2x2.toml").read_text(encoding="utf-8") + "\n[physics.yaw]\nenabled = true\n"
    rig_file = tmp_path / "yaw.toml"
    rig_file.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"plate\.rotation = false"):
        load_rig(rig_file)


def test_support_forces_follow_the_turn() -> None:
    """[Conveyor8] Eqs. 9–13 on a turned plate: a 20 × 10 mm plate turned by 90° rests on the MPMs
    as a 10 × 20 mm one, including where it tips onto the structure (its corners turn with it)."""
    mm = 1e-3
    # three MPMs under one side of the plate; the mass centre beyond them: it tips onto the structure
    sx = np.array([-4.0, -4.0, 4.0]) * mm
    sy = np.array([-3.0, 3.0, -3.0]) * mm
    ok = np.ones(3, dtype=np.bool_)
    out = {}
    for name, hw, hh, c, s in (("turned", 10.0, 5.0, math.cos(math.pi / 2), 1.0), ("plain", 5.0, 10.0, 1.0, 0.0)):
        mpm = np.zeros(3)
        struct = np.zeros(4)
        solve_support(3.0 * mm, 6.0 * mm, hw * mm, hh * mm, 4e-3, sx, sy, ok, 1e6, 2e-4, mpm, struct, c, s)
        out[name] = (mpm, np.sort(struct))
    np.testing.assert_allclose(out["turned"][0], out["plain"][0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out["turned"][1], out["plain"][1], rtol=1e-9, atol=1e-12)
    assert out["plain"][1].sum() > 0.0  # the case does load the structure
    assert out["plain"][0].sum() + out["plain"][1].sum() == pytest.approx(4e-3, rel=1e-9)  # force balance
