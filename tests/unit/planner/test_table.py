"""Reading a step table: each problem located FILE:LINE, the provenance's settings, what a row keeps."""

from __future__ import annotations

import pytest

from daqctl.errors import PlanningError
from daqctl.planner import parse_step_table

HEADER = "axis,direction,side,holding_a,driving_a,step_um,cross_um,n"


def _problems(text: str) -> list[tuple[str, str]]:
    with pytest.raises(PlanningError) as e:
        parse_step_table(text, "t.csv")
    assert e.value.code == "step_table.invalid"
    return [(p.loc, p.message) for p in e.value.problems]


def test_lines_are_the_files_blank_lines_counted() -> None:
    text = f"{HEADER}\nx,+,,1,3,100,0.5,4\n\n\nx,+,,1,3.5,-70,0,4\n"
    assert _problems(text) == [("t.csv:5", "step_um: -70 is below 0")]


def test_lines_are_the_files_provenance_lines_counted() -> None:
    text = f"# source: lab\n# pulse_ms: 20\n{HEADER}\nx,+,,1,3,100,0.5,4\nx,+,,1,3.5,-70,0,4\n"
    assert _problems(text) == [("t.csv:5", "step_um: -70 is below 0")]


def test_every_bad_cell_of_every_row_is_reported_but_no_second_row_after_a_fault() -> None:
    text = f"{HEADER}\nq,+,,1,3,100,0,4\nx,+,,1,3,100,0,0\nx,+,,1,3,100,0,4\nx,+,,1,3,100,0,4\n"
    assert _problems(text) == [
        ("t.csv:2", "axis: 'q' is not x or y"),
        ("t.csv:3", "n: '0' is not a count ≥ 1"),
    ]


def test_a_second_row_for_a_point_names_the_line_of_the_first() -> None:
    text = f"{HEADER}\nx,+,-,1,3,100,0,4\nx,+,+,1,3,101,0,4\nx,+,-,1,3,99,0,4\n"
    assert _problems(text) == [
        ("t.csv:4", "a second row for x+ on the - side, holding 1 A, driving 3 A (first on line 2)")
    ]


def test_a_bad_header_stops_the_reading_there() -> None:
    text = f"{HEADER},colour,axis\nx,+,,1,3,100,0,4,red,x\n"
    assert _problems(text) == [
        (
            "t.csv:1",
            "unknown column 'colour' (columns: axis, direction, side, holding_a, driving_a, step_um, "
            "spread_um, cross_um, cross_spread_um, n)",
        ),
        ("t.csv:1", "column 'axis' twice"),
    ]


def test_an_empty_table_says_what_it_lacks() -> None:
    assert _problems("# source: lab\n\n") == [
        ("t.csv", "no header line (axis,direction,holding_a,driving_a,step_um,...)")
    ]
    assert _problems(f"{HEADER}\n") == [("t.csv:1", "no rows after the header")]


def test_the_provenance_says_how_the_steps_were_made() -> None:
    table = parse_step_table(f"# return_a: 6.5\n# settle_ms: 2\n{HEADER}\ny,-,,1,3,100,-1,\n", "t.csv")
    assert (table.return_a, table.pulse_ms, table.settle_ms) == (6.5, 20.0, 2.0)
    (row,) = table.rows
    assert (row.axis, row.direction, row.side, row.cross_um, row.n, row.spread_um) == ("y", "-", None, -1.0, None, None)
    assert _problems(f"# pulse_ms: -1\n{HEADER}\nx,+,,1,3,100,0,4\n") == [
        ("t.csv: # pulse_ms", "pulse_ms: -1 is below 0")
    ]
