"""``daqctl run``: flags that do not go together are refused before the card is opened (exit 2, one line)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from api.container import JOURNAL_FILE
from daqctl.cli.main import EXIT_INPUT, main
from tests.conftest import RIGS, ROOT

RIG = str(RIGS / "daa-2x2.toml")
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
