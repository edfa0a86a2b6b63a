"""The window item: several objects' steps in one pulse window, each on its own MPMs."""

from __future__ import annotations

from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.errors import DaqctlError, Problem, SequenceError
from daqctl.rig import Rig, load_rig
from daqctl.sequences import parse_sequence
from daqctl.sequences._expansion import Expansion
from tests.conftest import RIGS

LEFT = ["A1", "A2", "A6", "A7"]
RIGHT = ["A4", "A5", "A9", "A10"]


@pytest.fixture(scope="module")
def rig_5x5() -> Rig:
    return load_rig(RIGS / "daa-5x5.toml")


def window(*moves: dict[str, Any]) -> dict[str, Any]:
    return {"type": "window", "moves": list(moves), "return_a": 7.0}


def move(actuators: list[str], axis: str = "x", direction: str = "+", driving_a: float = 3.0) -> dict[str, Any]:
    return {"actuators": actuators, "axis": axis, "direction": direction, "driving_a": driving_a, "holding_a": 1.0}


def test_a_window_drives_both_groups_at_once_then_returns_them_in_pairs(rig_5x5: Rig) -> None:
    seq = parse_sequence({"pulse_ms": 20, "items": [window(move(LEFT, "x", "+"), move(RIGHT, "y", "-", 2.5))]})
    problems: list[Problem] = []
    exp = Expansion(rig_5x5, seq, rig_5x5.initial_corners(), problems)
    segs = [s for b in exp.blocks() for s in b.segments if s.kind != "tail"]
    assert problems == []
    kinds = [s.kind for s in segs]
    # RIGHT must first be repositioned to y+ (it rests on y-): paired four times, then one driving, four returns
    assert kinds == ["reposition"] * 4 + ["driving"] + ["return"] * 4
    drive = segs[4].coil_currents
    assert {c: v[0] for c, v in drive.items() if c.endswith(".x") and c[:-2] in LEFT} == {f"{a}.x": 3.0 for a in LEFT}
    assert {c: v[0] for c, v in drive.items() if c.endswith(".y") and c[:-2] in RIGHT} == {
        f"{a}.y": -2.5 for a in RIGHT
    }
    # holding on the other axis of each group, pushing against the wall it rests on (x-y-: negative)
    assert drive["A1.y"] == (-1.0, -1.0) and drive["A4.x"] == (-1.0, -1.0)
    # no current on an MPM in neither group
    assert not any(c.startswith(("A3.", "A8.", "A13.")) for c in drive)
    for k, r in enumerate(segs[5:]):
        assert set(r.coil_currents) == {f"{LEFT[k]}.x", f"{RIGHT[k]}.y"}
        assert r.coil_currents[f"{LEFT[k]}.x"] == (-7.0, -7.0)  # back to x-
        assert r.coil_currents[f"{RIGHT[k]}.y"] == (7.0, 7.0)  # back to y+
    assert exp.corners["A1"] == "x-y-" and exp.corners["A4"] == "x-y+"
    assert exp.corners["A3"] == "x-y-"


def test_a_window_passes_the_interlocks_on_the_rig(rig_5x5: Rig) -> None:
    seq = parse_sequence({"items": [window(move(LEFT), move(RIGHT, "x", "-"))] * 3})
    with build_simulator(rig_5x5) as controller:
        summary = controller.validate(seq)
    assert summary.step_count == 3
    # RIGHT is repositioned to x+ (paired, 4 pulses) in the first window only: 9 + 5 + 5 pulses of 20 ms, one 0 V sample
    assert summary.duration_s == pytest.approx((9 + 5 + 5) * 0.02 + 1e-5, abs=1e-7)


def test_a_window_is_refused_when_its_groups_share_an_mpm_or_name_an_unknown_one(rig_5x5: Rig) -> None:
    with pytest.raises(SequenceError, match="disjoint"):
        parse_sequence({"items": [window(move(LEFT), move(["A2", "A3"]))]})
    with pytest.raises(DaqctlError) as e, build_simulator(rig_5x5) as controller:
        controller.validate(parse_sequence({"items": [window(move(["A1", "A99", "A6"]))]}))
    assert any(p.loc == "items[0].moves[0].actuators" and "A99" in p.message for p in e.value.problems)


def test_a_window_over_too_hot_coils_is_refused_by_the_interlocks(rig_5x5: Rig) -> None:
    """The I²t budget counts a window's pulses like any other (100 windows of 10 A driving)."""
    seq = parse_sequence({"items": [window(move(LEFT, driving_a=10.0))] * 200})
    with pytest.raises(DaqctlError) as e, build_simulator(rig_5x5) as controller:
        controller.validate(seq)
    assert e.value.code.startswith("interlock")
