"""The compile of planned steps to a core sequence document."""

from __future__ import annotations

from daqctl.planner import PlannedStep, Planner, compile_steps
from daqctl.sequences.document import parse_sequence


def _step(axis: str = "x", direction: str = "+", driving_a: float = 3.0, kind: str = "grid") -> PlannedStep:
    return PlannedStep(
        axis=axis,  # type: ignore[arg-type]
        direction=direction,  # type: ignore[arg-type]
        driving_a=driving_a,
        holding_a=1.0,
        return_a=7.0,
        expected_um=[100.0, 1.5],
        kind=kind,  # type: ignore[arg-type]
        target=0,
        repositioned=0,
        energy_a2s=0.1,
    )


def test_runs_of_equal_steps_are_one_item_each_with_its_repeat(lab_planner: Planner) -> None:
    steps = [_step(), _step(), _step(kind="correction"), _step(driving_a=3.5), _step("y"), _step("y", "-")]
    doc = compile_steps(steps, lab_planner.table, name="leg")
    assert doc is not None
    items = doc["items"]
    assert isinstance(items, list)
    # a grid and a correction step of the same current play alike: one run of three
    assert [(i["axis"], i["direction"], i["driving_a"], i["repeat"]) for i in items] == [
        ("x", "+", 3.0, 3),
        ("x", "+", 3.5, 1),
        ("y", "+", 3.0, 1),
        ("y", "-", 3.0, 1),
    ]
    assert (doc["pulse_ms"], doc["settle_ms"]) == (lab_planner.table.pulse_ms, lab_planner.table.settle_ms)
    parse_sequence(doc, "compiled")


def test_unknown_corners_home_first_with_the_tables_return_current(lab_planner: Planner) -> None:
    doc = compile_steps([_step()], lab_planner.table, home="x-y-")
    assert doc is not None and isinstance(doc["items"], list)
    assert doc["items"][0] == {"type": "home", "corner": "x-y-", "return_a": lab_planner.table.return_a}
    only_home = compile_steps([], lab_planner.table, home="x-y-")
    assert only_home is not None and isinstance(only_home["items"], list)
    assert [i["type"] for i in only_home["items"]] == ["home"]


def test_nothing_to_play_is_no_sequence(lab_planner: Planner) -> None:
    assert compile_steps([], lab_planner.table) is None


def test_a_long_name_is_cut_to_what_a_sequence_takes(lab_planner: Planner) -> None:
    doc = compile_steps([_step()], lab_planner.table, name="n" * 300)
    assert doc is not None and doc["name"] == "n" * 200
    unnamed = compile_steps([_step()], lab_planner.table)
    assert unnamed is not None and unnamed["name"] == "trajectory"
