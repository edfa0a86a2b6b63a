"""The kernel of named steps against the frozen kernel it replaced, in one process.

:mod:`tests.physics_reference` is the code path as of commit 8d559f9 (one
monolithic ``advance()`` on numbered arrays). Each case plays the same sequence on both and
compares every history row the plant keeps (plate, MPMs, coil currents, glass normal forces)
and the plate report. The records of the rewritten kernel keep the old arithmetic order, so
they must agree to the bit.

The 400-sequence long-range run ([Conveyor8]) is compared with the numbers recorded from the
old kernel (``tests/unit/data/physics_baseline.json``, written by ``tools/physics_baseline.py``):
that run is chaotic at the round-off level (a one-ulp change of one expression moves its
per-step values by up to 10 µm near the stop), so bit-identity there checks the whole
arithmetic.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daqctl.rig.config import Rig, load_rig
from daqctl.sim_backend.physics.run import play_on_plant
from tests.conftest import step_seq
from tests.physics_reference.run import play_on_plant as play_on_reference

ROOT = Path(__file__).resolve().parents[4]
RIGS = ROOT / "deploy" / "rigs"
RECORD = Path(__file__).resolve().parents[2] / "data" / "physics_baseline.json"

pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")


def _phys(rig: Rig, **update: Any) -> Rig:
    assert rig.physics is not None
    return rig.model_copy(update={"physics": rig.physics.model_copy(update=update)})


def _friction(**update: Any) -> Callable[[Rig], Rig]:
    def f(rig: Rig) -> Rig:
        assert rig.physics is not None
        return _phys(rig, friction=rig.physics.friction.model_copy(update=update))

    return f


def _yaw(rig: Rig) -> Rig:
    assert rig.physics is not None
    yaw = rig.physics.yaw.model_copy(update={"enabled": True, "face_error_mrad": 4.0})
    return _phys(rig, yaw=yaw, plate=rig.physics.plate.model_copy(update={"rotation": False}))


def _uneven(rig: Rig) -> Rig:
    assert rig.physics is not None
    rig = _friction(spread=0.3)(rig)
    assert rig.physics is not None
    return _phys(rig, plate=rig.physics.plate.model_copy(update={"start_center_mm": (8.0, 7.0), "tilt_mrad": (0, 5)}))


def _fast_converters(rig: Rig) -> Rig:
    data = rig.model_dump()
    for conv in data["converters"]:
        conv["lag_ms"] = 0.0
    return Rig.model_validate(data)


def _same(r: Rig) -> Rig:
    return r


_PUSH_ROW = {"pulse_ms": 20, "items": [{"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 3.0}]}

#: (rig file, rig variant, sequence, seed): every path of the kernel (rotation on and off, Stribeck,
#: Coulomb, LuGre, yaw, heterogeneous friction with a tilt, a tipped plate at the conveyor's edge,
#: lift-off, holding currents, a y step) at least once.
CASES: dict[str, tuple[str, Callable[[Rig], Rig], dict[str, Any], int | None]] = {
    "2x2 x step, turning plate": ("daa-2x2.toml", _same, step_seq("x", 3.0), None),
    "2x2 y steps with holding": ("daa-2x2.toml", _same, step_seq("y", 2.5, 1.0, repeat=2), 7),
    "2x2 one row pushed": ("daa-2x2.toml", _same, _PUSH_ROW, None),
    "2x2 uneven, tilted": ("daa-2x2.toml", _uneven, step_seq("x", 4.0), 3),
    "2x2 coulomb": ("daa-2x2.toml", _friction(model="coulomb"), step_seq("x", 3.0), None),
    "2x2 lugre": ("daa-2x2.toml", _friction(model="lugre"), step_seq("x", 3.0), None),
    "2x2 yaw": ("daa-2x2.toml", _yaw, step_seq("x", 3.0), 1),
    "2x2 jump at 10 A": ("daa-2x2.toml", _fast_converters, step_seq("x", 3.0, return_a=10.0), None),
    "conveyor 5 A": ("conveyor-8.toml", _same, step_seq("x", 5.0, return_a=5.0, repeat=2), None),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_the_named_steps_reproduce_the_old_kernel_bit_for_bit(case: str) -> None:
    rig_file, variant, seq, seed = CASES[case]
    rig = variant(load_rig(RIGS / rig_file))
    new, _, new_motion = play_on_plant(rig, seq, seed=seed)
    old, _, old_motion = play_on_reference(rig, seq, seed=seed)
    assert new_motion == old_motion
    new_h, old_h = new.mpm_history(), old.mpm_history()
    assert new_h.keys() == old_h.keys()
    for key in new_h:
        np.testing.assert_array_equal(new_h[key], old_h[key], err_msg=key)
    assert new.counters() == old.counters()
    assert new_h["plate_um"].shape[0] > 10


@pytest.mark.slow
def test_conveyor8_long_range_run_is_the_recorded_one_to_the_bit() -> None:
    """400 sequences at 5 A on conveyor-8 (test_conveyor8_stops_at_the_array_edge), against the record."""
    record = json.loads(RECORD.read_text(encoding="utf-8"))["conveyor_long_range"]
    conveyor = load_rig(RIGS / "conveyor-8.toml")
    _, _, motion = play_on_plant(conveyor, step_seq("x", 5.0, return_a=5.0, repeat=400))
    steps = np.array(motion["steps_um"])[:, 0]
    np.testing.assert_array_equal(steps, record["long_range_steps_um"])
    assert motion["final_position_um"] == record["long_range_final_position_um"]
