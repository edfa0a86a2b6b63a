"""A refusal lists every problem at once, each at its item and, for a limit of the coils, its time.

The schema's, the compiler's and the interlocks' problems come in one answer on every input path
(the CLI's ``validate`` and ``run``, the service's check worker for ``/sequences/validate`` and
``/jobs``), and the refusal stands: nothing is played.
"""

from __future__ import annotations

import json
import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daqctl.cli.main import main
from daqctl.control.controller import RigController
from daqctl.errors import InterlockTripped, SequenceError
from daqctl.rig.config import load_rig
from daqctl.safety.interlocks import Interlocks
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence, readable_items
from daqctl.service import checks
from tests.unit.safety.test_interlocks import limited_rig, seq

ROOT = Path(__file__).resolve().parents[3]
RIG = str(ROOT / "deploy" / "rigs" / "daa-2x2.toml")

STEP_11A = {"type": "step", "axis": "x", "direction": "+", "driving_a": 11, "holding_a": 1, "return_a": 7}
LONG_PULSE = {"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 150}
UNKNOWN_COIL = {"type": "pulse", "coils": ["A9.x"], "current_a": 2, "width_ms": 20}
#: Three faults, one per stage: the schema (11 A), the interlocks (150 ms), the compiler (no such coil).
THREE_FAULTS = {
    "name": "three faults",
    "items": [STEP_11A, {"type": "wait", "ms": 50}, LONG_PULSE, {"type": "wait", "ms": 200}, UNKNOWN_COIL],
}


class _Cold:
    def clock_s(self) -> float:
        return 0.0


def _controller() -> RigController:
    return RigController(load_rig(RIG), _Cold())  # type: ignore[arg-type]  # a check reads clock_s() only


def _located(lines: list[str]) -> dict[str, str]:
    return {line.split(": ", 1)[0]: line for line in lines}


@pytest.mark.parametrize("command", ["validate", "run"])
def test_the_cli_refuses_with_every_stage_s_problems_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    p = tmp_path / "three.json"
    p.write_text(json.dumps(THREE_FAULTS))
    args = [command, str(p), "--rig", RIG] + (["--backend", "sim"] if command == "run" else [])
    assert main(args) == 2
    out = capsys.readouterr()
    assert out.out == ""  # nothing was played, no summary
    lines = _located([line.removeprefix("error: ") for line in out.err.strip().splitlines()])
    assert (
        "at most 10" in lines["items[0].step.driving_a"]
        or "less than or equal to 10" in lines["items[0].step.driving_a"]
    )
    assert "153.4 ms without a break" in lines["items[2]"]
    assert "the pulse starts in item 3" in lines["items[2]"]  # after a left-out item: no time that would be wrong
    assert "unknown coil 'A9.x'" in lines["items[4].coils"]


def test_the_check_worker_answers_every_problem_of_a_body_the_schema_refuses() -> None:
    rig = load_rig(RIG)
    checks.load_rig(pickle.dumps(rig))
    snap = checks.snapshot(RigController(rig, _Cold()))  # type: ignore[arg-type]
    limits = checks.Limits(max_sequence_s=3600.0, max_segments=100_000)
    body = json.dumps({"sequence": THREE_FAULTS}).encode()
    for kind in ("validate", "submit"):
        outcome = checks.work(kind, body, snap, limits)  # type: ignore[arg-type]
        assert outcome.error is not None and outcome.doc_text is None  # refused: nothing to journal or play
        err = outcome.error.error()
        assert err.code == "request.invalid"
        locs = [p.loc for p in err.problems]
        assert locs == ["sequence.items[0].step.driving_a", "items[4].coils", "items[2]"], locs
        assert "(3 problem(s))" in err.message and "from item 1 on is judged once every item reads" in err.message


def test_compile_problems_do_not_hide_the_interlocks_of_the_other_items() -> None:
    c = _controller()
    with pytest.raises(SequenceError) as e:
        c.validate(parse_sequence({"items": [UNKNOWN_COIL, {"type": "wait", "ms": 50}, LONG_PULSE]}))
    assert e.value.code == "sequence.compile"
    assert [p.loc for p in e.value.problems] == ["items[0].coils", "items[2]"]
    assert "153.4 ms without a break" in e.value.problems[1].message


def test_a_current_over_the_coil_s_limit_does_not_hide_a_pulse_too_long_elsewhere() -> None:
    rig = limited_rig(max_current_a=4.0)
    with pytest.raises(InterlockTripped) as e:
        Interlocks(rig).check(
            compile_sequence(
                rig,
                seq(
                    {"type": "pulse", "coils": ["A1.x"], "current_a": 4.5, "width_ms": 10},
                    {"type": "wait", "ms": 50},
                    {"type": "pulse", "coils": ["A2.x"], "current_a": 3, "width_ms": 150},
                ),
            ),
            0.0,
        )
    assert [(p.loc, p.kind) for p in e.value.problems] == [("items[0]", "current"), ("items[2]", "width")]
    assert "(item 1 asks it)" in e.value.problems[0].message
    assert "the pulse starts 0.06 s into the sequence, in item 3" in e.value.problems[1].message


def _train(n: int, *, on_ms: float = 80, off_ms: float = 120, amps: float = 9) -> list[dict[str, Any]]:
    return [{"type": "wait", "ms": 1000}] + [
        {"type": "pulse", "coils": ["A1.x"], "current_a": amps, "width_ms": on_ms},
        {"type": "wait", "ms": off_ms},
    ] * n


def test_an_i2t_refusal_says_at_which_item_and_time_the_budget_runs_out() -> None:
    """The time is the first sample whose accumulator is over the budget, as a per-sample sum finds it."""
    rig = load_rig(RIG)
    sequence = parse_sequence({"items": _train(100)})
    compiled = compile_sequence(rig, sequence)
    with pytest.raises(InterlockTripped) as e:
        Interlocks(rig).check(compiled, 0.0)
    p = next(p for p in e.value.problems if p.kind == "i2t" and "A1.x" in p.message)
    m = re.search(r"the budget runs out (\S+) s into the sequence, in item (\d+)$", p.message)
    assert m, p.message
    # the reference: H[k] = a·H[k-1] + I[k]²·Δt on the coil's commanded current, sample by sample
    lim = rig.coil_limits("A1.x")
    rate = compiled.sample_rate_hz
    amps = compiled.coil_currents(compiled.volts())["A1.x"]
    a = np.exp(-1.0 / rate / lim.cooling_tau_s)
    h, first = 0.0, -1
    for k, i in enumerate(amps.tolist()):
        h = a * h + i * i / rate
        if h > lim.i2t_budget_a2s:
            first = k
            break
    assert first > 0
    assert abs(float(m.group(1)) - first / rate) <= 1.5 / rate, (m.group(1), first / rate)
    # the item: a pulse of the train, the one playing at that sample (counted from 1)
    assert p.loc == f"items[{int(m.group(2)) - 1}]"
    t0 = 1.0 + (int(m.group(2)) - 2) // 2 * 0.2
    assert t0 <= first / rate <= t0 + 0.08


def test_the_heat_before_a_left_out_item_is_judged_and_after_it_is_not() -> None:
    """I²t before the unreadable item is exact (nothing before it depends on it); after it, it is not judged."""
    doc = {"items": [*_train(100), STEP_11A, *_train(100)]}
    with pytest.raises(SequenceError) as refused:
        parse_sequence(doc)
    part = readable_items(doc)
    assert part is not None and part[1][201] is None
    err = _controller().every_problem(refused.value, *part)
    heat = [(p.loc, p.kind) for p in err.problems if p.kind in ("i2t", "duty")]
    assert heat == [("items[47]", "i2t")], heat
    assert "from item 202 on is judged once every item reads" in err.message


def test_a_problem_outside_the_items_is_answered_alone() -> None:
    """A body giving a sequence and a trajectory, or a document field that does not read: nothing more is judged."""
    rig = load_rig(RIG)
    checks.load_rig(pickle.dumps(rig))
    snap = checks.snapshot(RigController(rig, _Cold()))  # type: ignore[arg-type]
    limits = checks.Limits(max_sequence_s=3600.0, max_segments=100_000)
    both = {"sequence": {"items": [LONG_PULSE]}, "trajectory": {"targets_um": [[0, 0]]}}
    err = checks.work("submit", json.dumps(both).encode(), snap, limits).error
    assert err is not None and err.code == "request.invalid"
    assert "exactly one" in err.problems[0].message and len(err.problems) == 1
    bad_top = {"sequence": {"pulse_ms": -1, "items": [STEP_11A, LONG_PULSE]}}
    err = checks.work("validate", json.dumps(bad_top).encode(), snap, limits).error
    assert err is not None
    assert {p.loc for p in err.problems} == {"sequence.pulse_ms", "sequence.items[0].step.driving_a"}
