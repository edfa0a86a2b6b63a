"""``daqctl plan`` and ``daqctl step-table``: what a user steering the conveyor types."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daqctl.cli.main import main
from daqctl.planner import load_step_table
from tests.conftest import RIGS, ROOT

RIG = str(RIGS / "daa-2x2.toml")
TRAJ = ROOT / "examples" / "trajectories"


def test_plan_json_has_what_a_page_draws(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(TRAJ / "around-obstacle-2x2.json"), "--rig", RIG, "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)["plan"]
    for key in (
        "start_um",
        "targets_um",
        "grid_um",
        "boundary_um",
        "obstacles",
        "inflated_obstacles",
        "steps",
        "predicted_um",
        "energy",
        "step_count",
        "sequence",
    ):
        assert key in plan, key
    assert len(plan["predicted_um"]) == plan["step_count"] + 1 == len(plan["steps"]) + 1
    step = plan["steps"][0]
    assert set(step) >= {"axis", "direction", "driving_a", "holding_a", "return_a", "expected_um"}
    (infl,) = plan["inflated_obstacles"]
    assert infl["corner_radius_um"] == 800.0 and len(infl["polygon_um"]) > 8
    assert plan["sequence"]["items"][0]["type"] == "step"


def test_plan_run_prints_the_final_error_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "rect.png"
    assert main(["plan", str(TRAJ / "rectangle-2x2.json"), "--rig", RIG, "--run", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "final position" in out and "step-end RMSE" in out and "19.8 µm" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_unreachable_target_exits_2_naming_target_and_obstacle(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = json.loads((TRAJ / "around-obstacle-2x2.json").read_text())
    doc["targets_um"] = [[8000, 6000]]  # inside the screw inflated by the plate and the margin
    p = tmp_path / "t.json"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--rig", RIG, "--run"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # nothing planned, nothing played
    (line,) = captured.err.strip().splitlines()
    assert line.startswith("error: targets_um[0]: target 0 (8000, 6000) µm") and "obstacles[0] 'screw'" in line


def test_bad_trajectory_file_exits_2_located(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "t.json"
    p.write_text('{"start_um": [1, 2], "targets_um": [[1, 2]], "holding_a": "1"}')
    assert main(["plan", str(p), "--rig", RIG]) == 2
    assert "error: holding_a:" in capsys.readouterr().err


def test_step_table_command_writes_a_table_the_planner_reads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "steps.csv"
    args = [
        "step-table",
        "--rig",
        RIG,
        "--backend",
        "sim",
        "-o",
        str(out),
        "--holding",
        "1",
        "--from-a",
        "3",
        "--to-a",
        "6",
        "--every-a",
        "1",
        "--refine",
        "0",
        "--repeat",
        "1",
        "--progress",
    ]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "8/8 points" in captured.err  # 4 currents on each axis and f"wrote {out}" in captured.out
    table = load_step_table(out)
    assert {r.driving_a for r in table.rows} == {3.0, 4.0, 5.0, 6.0}
    assert table.meta["backend"] == "sim" and table.return_a == 7.0
    doc = json.loads((TRAJ / "rectangle-2x2.json").read_text())
    p = tmp_path / "t.json"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--rig", RIG, "--step-table", str(out), "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)["plan"]
    assert plan["table"]["source"].startswith("daqctl step-table on rig 'daa-2x2'")


RIG_5X5 = str(RIGS / "daa-5x5.toml")


def test_plan_of_several_objects_prints_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(TRAJ / "swap-5x5.json"), "--rig", RIG_5X5, "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)["plan"]
    assert plan["kind"] == "multi" and [o["name"] for o in plan["objects"]] == ["left", "right"]
    assert plan["window_count"] < plan["one_at_a_time_windows"]
    assert {i["type"] for i in plan["sequence"]["items"]} == {"window"}
    png = tmp_path / "swap.png"
    assert main(["plan", str(TRAJ / "swap-5x5.json"), "--rig", RIG_5X5, "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "2 objects" in out and "one at a time" in out and "left" in out and "right" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_run_of_several_objects_on_the_simulator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Both plates 2 mm up, open loop, from where the document puts them: each ends within 100 µm."""
    doc = {
        "objects": [
            {"name": "left", "start_um": [4950, 5950], "targets_um": [[4950, 7950]]},
            {"name": "right", "start_um": [34650, 4950], "targets_um": [[34650, 6950]]},
        ]
    }
    p = tmp_path / "up.json"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--rig", RIG_5X5, "--run", "--json"]) == 0
    run = json.loads(capsys.readouterr().out)["run"]
    objects = run["multi_trajectory"]["objects"]
    assert [o["name"] for o in objects] == ["left", "right"]
    assert objects[0]["measured_um"][0][1] == pytest.approx(5950, abs=1)  # the plate started where the document said
    for o in objects:
        assert max(abs(e) for e in o["final_error_um"]) < 100.0, o


def test_a_document_of_objects_and_targets_exits_2_naming_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = json.loads((TRAJ / "swap-5x5.json").read_text())
    doc["targets_um"] = [[1, 2]]
    p = tmp_path / "t.json"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--rig", RIG_5X5]) == 2
    err = capsys.readouterr().err
    assert "objects" in err and "targets_um" in err


def test_the_sequence_a_plan_of_several_objects_compiles_to_passes_daqctl_validate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["plan", str(TRAJ / "swap-5x5.json"), "--rig", RIG_5X5, "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)["plan"]
    seq = tmp_path / "swap-sequence.json"
    seq.write_text(json.dumps(plan["sequence"]))
    assert main(["validate", str(seq), "--rig", RIG_5X5, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["step_count"] == plan["window_count"]
    assert summary["duration_s"] == pytest.approx(plan["duration_s"], rel=1e-6)
