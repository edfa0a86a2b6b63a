"""The CLI: run/validate/plot print what a researcher needs; bad input exits non-zero, one line per problem."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from daqctl.cli.main import main
from tests.conftest import RIGS, ROOT

RIG = str(RIGS / "daa-2x2.toml")
EXAMPLE = str(ROOT / "examples" / "sequences" / "steps-2x2.json")


def test_run_json_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", EXAMPLE, "--rig", RIG, "--backend", "sim", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["duration_s"] == pytest.approx(0.93001)
    assert out["samples_per_channel"] == 93001 and out["sample_rate_hz"] == 100000
    assert out["pulse_count"] == 44
    # the current the card plays: the DAC's nearest code to 7 A and to 1 A (at 1 A/V, no offset)
    lsb = 20 / 65536
    assert out["peak_current_a"]["A1.x"] == round(7.0 / lsb) * lsb == pytest.approx(7.0, abs=lsb / 2)
    assert out["peak_current_a"]["A1.y"] == round(1.0 / lsb) * lsb
    assert 0.8 < out["i2t_headroom"]["A1.x"] < 1.0
    assert out["final_corners"] == {"A1": "x+y-", "A2": "x+y-", "A3": "x+y-", "A4": "x+y-"}
    assert out["outcome"] == "completed"


def test_validate_prints_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", EXAMPLE, "--rig", RIG]) == 0
    out = capsys.readouterr().out
    assert out.startswith("valid") and "44 (8 displacement steps, 0 ramps)" in out


@pytest.mark.slow
def test_plot_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "w.png"
    assert main(["plot", EXAMPLE, "--rig", RIG, "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("doc", "code", "lines"),
    [
        ('{"items": [', 2, ["not valid JSON"]),
        (
            '{"items": [{"type": "pulse", "coils": ["A1.z", "Q.x"], "current_a": 2}]}',
            2,
            ["items[0].coils: unknown coil 'A1.z'", "items[0].coils: unknown coil 'Q.x'"],
        ),
        (
            '{"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 12}]}',
            2,
            ["items[0].pulse.current_a: Input should be less than or equal to 10"],
        ),
        ('{"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": NaN}]}', 2, ["not a number JSON allows"]),
        (
            '{"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 11, "current_a": 2}]}',
            2,
            ["items[0].current_a: key 'current_a' appears twice in one object (line 1, column 66)"],
        ),
        (
            '{"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 150}]}',
            3,
            # 150 ms and 9 A's lag tail, 0.5 ms · ln(9 A / 10 mA) = 3.4 ms
            ["items[0]: coil A1.x carries current for 153.4 ms without a break, longer than its 100 ms limit"],
        ),
    ],
)
def test_bad_input_exits_nonzero_one_line_per_problem(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], doc: str, code: int, lines: list[str]
) -> None:
    p = tmp_path / "bad.json"
    p.write_text(doc)
    assert main(["run", str(p), "--rig", RIG, "--backend", "sim"]) == code
    captured = capsys.readouterr()
    assert captured.out == ""  # no summary: nothing was played
    err = captured.err.strip().splitlines()
    assert all(line.startswith("error: ") for line in err)
    for needle in lines:
        assert any(needle in line for line in err), err


@pytest.mark.slow
def test_realtime_run_shows_progress(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    p.write_text(
        json.dumps(
            {"items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "return_a": 7, "repeat": 3}]}
        )
    )
    r = subprocess.run(
        [sys.executable, "-m", "daqctl.cli.main", "run", str(p), "--rig", RIG, "--realtime", "--progress"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    # the bar ends where the card's count of samples generated did: the whole 0.3 s
    assert "100%" in r.stderr and "played 0.3 s of 0.3 s, 0.0 s left" in r.stderr
    assert "outcome         completed" in r.stdout


@pytest.mark.slow
def test_refused_realtime_run_draws_no_progress(tmp_path: Path) -> None:
    p = tmp_path / "hot.json"
    p.write_text(json.dumps({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 150}]}))
    r = subprocess.run(
        [sys.executable, "-m", "daqctl.cli.main", "run", str(p), "--rig", RIG, "--realtime", "--progress"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 3
    assert r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        "error: items[0]: coil A1.x carries current for 153.4 ms without a break, longer than its 100 ms limit; "
        "counted until the converter's lag brings its current under 10 mA; the pulse starts 0 s into the sequence, "
        "in item 1"
    ]
