"""The card's commands refuse what they cannot do before any card or server is opened: exit 2, one line."""

from __future__ import annotations

import pytest

from daqctl.cli.main import EXIT_INPUT, main
from tests.conftest import RIGS

RIG = str(RIGS / "daa-2x2.toml")


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["reset-estop", "--rig", RIG, "--backend", "sim"],
            "error: reset-estop clears a real card's latch (--backend nidaqmx)",
        ),
        (
            ["reset-estop", "--rig", RIG, "--backend", "nidaqmx", "--grpc-ca", "ca.pem"],
            "error: --grpc-ca/--grpc-cert/--grpc-key need --grpc HOST:PORT",
        ),
        (["doctor", "--rig", RIG, "--grpc-key", "client.key"], "error: --grpc-ca/--grpc-cert/--grpc-key need --grpc"),
        (
            ["doctor", "--rig", RIG, "--grpc", "127.0.0.1:1", "--grpc-cert", "client.pem"],
            "error: --grpc-cert/--grpc-key need --grpc-ca (the CA of the server)",
        ),
        (["sim-grpc-server", "--rig", RIG, "--tls-cert", "server.pem"], "error: --tls-cert and --tls-key go together"),
        (
            ["sim-grpc-server", "--rig", RIG, "--tls-client-ca", "ca.pem"],
            "error: --tls-client-ca needs --tls-cert/--tls-key",
        ),
    ],
    ids=[
        "reset-on-sim",
        "reset-tls-no-grpc",
        "doctor-key-no-grpc",
        "doctor-cert-no-ca",
        "server-half-tls",
        "server-ca",
    ],
)
def test_refused_before_anything_is_opened(argv: list[str], line: str, capsys: pytest.CaptureFixture[str]) -> None:
    # Nothing on this machine answers at 127.0.0.1:1 and no card is installed: a command that went
    # on to open one would fail with the DAQ's exit code (4), not the input's.
    assert main(argv) == EXIT_INPUT
    captured = capsys.readouterr()
    assert captured.err.startswith(line), captured.err
    assert captured.out == ""
