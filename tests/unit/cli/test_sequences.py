"""``daqctl run`` and ``validate``: flags, or a rig, the card cannot take are refused before it is opened (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from api.container import JOURNAL_FILE
from daqctl.cli.main import EXIT_INPUT, main
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import start_server
from tests.conftest import RIGS, ROOT

RIG = str(RIGS / "daa-2x2.toml")
RIG_4X4 = str(RIGS / "daa-4x4.toml")
EXAMPLE = str(ROOT / "examples" / "sequences" / "steps-2x2.json")


def test_grpc_needs_the_nidaqmx_backend(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", EXAMPLE, "--rig", RIG, "--grpc", "127.0.0.1:1"]) == EXIT_INPUT
    assert capsys.readouterr().err == "error: --grpc needs --backend nidaqmx\n"


def test_a_real_card_keeps_its_own_heat(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["run", EXAMPLE, "--rig", RIG, "--backend", "nidaqmx", "--state-dir", str(tmp_path)]
    assert main(argv) == EXIT_INPUT
    assert capsys.readouterr().err.startswith("error: --state-dir is for the simulator")
    assert list(tmp_path.iterdir()) == []  # no journal was opened there


def test_validate_reads_and_stores_the_shared_heat(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--state-dir``: validate starts from the heat in the service's journal there (one is made if none)."""
    assert main(["validate", EXAMPLE, "--rig", RIG, "--state-dir", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples_per_channel"] == 93001
    assert (tmp_path / JOURNAL_FILE).is_file()  # the journal the service reads


def test_validate_on_daa_4x4_checks_all_32_coils(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", EXAMPLE, "--rig", RIG_4X4, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["channels"] == [f"Dev{card}/ao{ch}" for card in range(1, 5) for ch in range(8)]
    assert set(summary["peak_current_a"]) == {f"A{n}.{axis}" for n in range(1, 17) for axis in "xy"}
    # Four +x and four -x steps: 8 driving pulses, each MPM returned alone after each (8 × 16), and
    # each repositioned alone once when the direction reverses (16).
    assert summary["step_count"] == 8 and summary["pulse_count"] == 8 + 8 * 16 + 16


@pytest.mark.slow
def test_run_on_daa_4x4_with_the_nidaqmx_backend_plays_every_card_of_the_servers_rig(
    rig_4x4: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    """One NI driver a card under the card set, one device server for the four cards, one watchdog for them all."""
    srv = start_server(rig_4x4, physics=False)
    try:
        argv = ["run", EXAMPLE, "--rig", RIG_4X4, "--backend", "nidaqmx", "--grpc", srv.address, "--json"]
        assert main(argv) == 0, capsys.readouterr().err
        summary = json.loads(capsys.readouterr().out)
        assert [(c["device"], c["role"]) for c in summary["cards"]] == [
            ("Dev1", "master"),
            ("Dev2", "slave"),
            ("Dev3", "slave"),
            ("Dev4", "slave"),
        ]
        starts = {c.start_sample for c in srv.cards.values()}
        assert len(starts) == 1 and None not in starts  # every card began on the master's first sample
        assert all(c.all_zero() for c in srv.cards.values())
        assert all(c.recorded()[1].shape[1] == summary["samples_per_channel"] for c in srv.cards.values())
        assert srv.sessions.reservations() == {}  # every card given back
    finally:
        for t in srv.sessions.reset():
            t.abort()
        srv.stop()


FOUR_CARDS = str(ROOT / "examples" / "sequences" / "daa-4x4-four-cards.json")
DEVICES = ["Dev1", "Dev2", "Dev3", "Dev4"]


def test_validate_on_four_cards_names_each_card_and_its_part(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", FOUR_CARDS, "--rig", RIG_4X4, "--json"]) == 0
    cards = json.loads(capsys.readouterr().out)["cards"]
    assert [(c["device"], c["role"]) for c in cards] == list(
        zip(DEVICES, ["master", "slave", "slave", "slave"], strict=True)
    )
    assert cards[3]["channels"] == [f"Dev4/ao{ch}" for ch in range(8)]
    assert all("start_sample" not in c for c in cards)  # nothing was played
    assert main(["validate", FOUR_CARDS, "--rig", RIG_4X4]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("card ")]
    assert lines == [
        "card Dev1       master  8 channels",
        "card Dev2       slave   8 channels",
        "card Dev3       slave   8 channels",
        "card Dev4       slave   8 channels",
    ]


def test_run_on_four_simulated_cards_reports_each_cards_start_sample(capsys: pytest.CaptureFixture[str]) -> None:
    """Every card starts on the master's sample 0; the A1.x (Dev1) and A16.y (Dev4) pulse, commanded for one
    instant 5 ms in, leaves 0 V on sample 500 of each card as each card played it; Dev2 and Dev3 first move
    with the step after it."""
    assert main(["run", FOUR_CARDS, "--rig", RIG_4X4, "--backend", "sim", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["outcome"] == "completed"
    assert [(c["device"], c["start_sample"], c["outputs"]) for c in summary["cards"]] == [
        (d, 0, "zero") for d in DEVICES
    ]
    first = {c["device"]: c["first_driven_sample"] for c in summary["cards"]}
    assert first["Dev1"] == first["Dev4"] == 500 and first["Dev2"] == first["Dev3"] > 500
    assert main(["run", FOUR_CARDS, "--rig", RIG_4X4, "--backend", "sim"]) == 0
    out = capsys.readouterr().out
    assert "card Dev1       master  8 channels  start sample 0, first off 0 V at sample 500  outputs zero" in out
    assert "card Dev4       slave   8 channels  start sample 0, first off 0 V at sample 500  outputs zero" in out


def test_a_one_card_rig_reports_no_cards(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", EXAMPLE, "--rig", RIG, "--json"]) == 0
    assert "cards" not in json.loads(capsys.readouterr().out)
