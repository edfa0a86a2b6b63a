"""``daqctl serve``: a setting the service refuses exits 2 with the setting named, and serves nothing."""

from __future__ import annotations

import os

import pytest

from daqctl.cli.main import EXIT_INPUT, main


def test_a_refused_setting_is_named(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    for name in [k for k in os.environ if k.startswith("DAQCTL_")]:
        monkeypatch.delenv(name)
    assert main(["serve", "--port", "70000"]) == EXIT_INPUT
    assert capsys.readouterr().err == "error: port: Input should be less than or equal to 65535\n"
