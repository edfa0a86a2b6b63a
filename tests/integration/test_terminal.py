"""A person at a terminal: the service's log lines, and a sequence's progress on the card over gRPC.

``make run`` with a free port and a temporary state directory (``RUN_ARGS``, ``STATE_DIR``), its
stderr on a pseudo-terminal, then in a file; stopped as systemd stops it (SIGTERM to the service).
The progress runs ``daqctl run`` over ``--backend nidaqmx --grpc`` against ``daqctl
sim-grpc-server`` in real time, as on the lab's card.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.integration.conftest import DeviceServer, free_port
from tests.terminal import CSI, SGR, posix_only, run_on_terminal, terminate_child

ROOT = Path(__file__).resolve().parents[2]
STARTUP_S = 90.0
#: A line as rich draws a log record: time, level, message.
TEXT_LINE = re.compile(r"^\d\d:\d\d:\d\d (DEBUG|INFO|WARNING|ERROR|CRITICAL)\s+\S")


def _make_run(tmp_path: Path, port: int) -> list[str]:
    """``make run`` with this interpreter's virtualenv (not rebuilt), a free port, state in tmp_path."""
    venv = Path(sys.executable).parent.parent
    if shutil.which("make") is None or shutil.which("pgrep") is None or not (venv / "bin" / "daqctl").exists():
        pytest.skip("needs make, pgrep and the daqctl script in this virtualenv")
    return [
        "make",
        "--no-print-directory",
        "-o",
        str(venv / ".installed-stamp"),
        "run",
        f"VENV={venv}",
        f"STATE_DIR={tmp_path / 'state'}",
        f"RUN_ARGS=--port {port} --estop-port 0",
    ]


def _clean_env() -> dict[str, str]:
    env = {
        k: v for k, v in os.environ.items() if not k.startswith("DAQCTL_") and k not in ("NO_COLOR", "JOURNAL_STREAM")
    }
    env["DAQCTL_LOCK_DIR"] = os.environ["DAQCTL_LOCK_DIR"]  # this test run's card locks (tests/conftest.py)
    env["TERM"] = "xterm-256color"
    return env


@posix_only
def test_make_run_on_a_terminal_logs_readable_lines(tmp_path: Path) -> None:
    port = free_port()
    run, _ = run_on_terminal(
        _make_run(tmp_path, port),
        env=_clean_env(),
        timeout_s=STARTUP_S,
        until=lambda raw: b"Application startup complete" in raw,
        stop=terminate_child,
    )
    assert run.returncode == 0, run.text()
    lines = [line for line in run.text().replace("\r", "").splitlines() if line.strip()]
    assert lines[0].endswith(
        f"daqctl serve --rig deploy/rigs/daa-2x2.toml --backend sim --state-dir {tmp_path}/state "
        f"--port {port} --estop-port 0"
    ), lines[0]  # make echoes the command
    logged = lines[1:]
    assert len(logged) >= 3, lines
    for line in logged[:3]:
        assert not line.lstrip().startswith("{"), f"a JSON line on a terminal: {line!r}"
        assert TEXT_LINE.match(line), f"not a time, level, message line: {line!r}"
    assert any(f"starting on http://127.0.0.1:{port}" in line and "event=service.starting" in line for line in logged)
    assert any("Started server process" in line for line in logged), lines
    assert any("scheduler stopped" in line for line in logged), lines  # it shut down cleanly
    assert SGR.search(run.raw), "no colour at all on a colour terminal"


@posix_only
def test_make_run_with_stderr_to_a_file_logs_json_lines_without_escape_codes(tmp_path: Path) -> None:
    port = free_port()
    log = tmp_path / "serve.log"
    with log.open("wb") as f:
        # stdout to /dev/null: what make echoes is no log line; stderr is the service's log
        proc = subprocess.Popen(
            _make_run(tmp_path, port), cwd=ROOT, env=_clean_env(), stdout=subprocess.DEVNULL, stderr=f
        )
        try:
            deadline = time.monotonic() + STARTUP_S
            while b"Application startup complete" not in log.read_bytes():
                assert proc.poll() is None, log.read_text()
                assert time.monotonic() < deadline, f"no start within {STARTUP_S} s:\n{log.read_text()}"
                time.sleep(0.1)
        finally:
            terminate_child(proc)
            assert proc.wait(30) == 0, log.read_text()
    raw = log.read_bytes()
    assert b"\x1b" not in raw and b"\\u001b" not in raw, raw.decode()
    records = [json.loads(line) for line in raw.decode().splitlines()]
    assert all(set(r) >= {"ts", "level", "logger", "msg"} for r in records)
    started = [r for r in records if r["msg"].startswith("Started server process")]
    assert started and started[0]["logger"] == "uvicorn.error"
    assert not any("color_message" in r for r in records)
    assert any(r.get("event") == "service.stopped" for r in records)


# ---- a sequence on the card over gRPC ---------------------------------------------------------------

TEN_SECONDS = {
    "name": "ten seconds",
    "items": [
        {"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "return_a": 7, "repeat": 5},
        {"type": "wait", "ms": 9500},
    ],
}
PLAYED = re.compile(r"played (\d+\.\d) s of 10\.0 s, (\d+\.\d) s left")


def _run_on_card(tmp_path: Path, rig: Path, address: str, *extra: str) -> list[str]:
    seq = tmp_path / "ten-seconds.json"
    seq.write_text(json.dumps(TEN_SECONDS), encoding="utf-8")
    rig_args = ["--rig", str(rig), "--backend", "nidaqmx", "--grpc", address]
    return [sys.executable, "-m", "daqctl.cli.main", "run", str(seq), *rig_args, *extra]


@posix_only
def test_run_on_the_card_over_grpc_shows_progress_from_the_samples_generated(
    tmp_path: Path, rig_file: Path, device_server: DeviceServer
) -> None:
    run, _ = run_on_terminal(_run_on_card(tmp_path, rig_file, device_server.address), env=_clean_env(), timeout_s=120)
    assert run.returncode == 0, run.text()
    # Each redraw of the bar, with the wall time it reached the terminal.
    seen: list[tuple[float, float, float]] = []
    for t, chunk in run.chunks:
        for m in PLAYED.finditer(CSI.sub(b"", chunk).decode("utf-8", "replace")):
            seen.append((t, float(m.group(1)), float(m.group(2))))
    assert seen, run.text()
    played = [p for _, p, _ in seen]
    assert played == sorted(played), "progress went backwards"
    assert all(abs(p + left - 10.0) < 0.11 for _, p, left in seen), "played and left do not add up to 10 s"
    assert played[-1] == 10.0  # the card generated the whole buffer
    # Advancing while it plays, at the card's pace: many distinct values, spread over the 10 s of
    # play, none ahead of what a card in real time can have generated since the command started
    # (t counts from then, and a piece read late only makes t larger).
    assert len(set(played)) >= 10, sorted(set(played))
    between = [(t, p) for t, p, _ in seen if 0.0 < p < 10.0]
    assert between[-1][0] - between[0][0] > 5.0, between
    assert all(p <= t for t, p, _ in seen), seen
    assert "outcome         completed" in run.text()


@posix_only
def test_run_on_the_card_with_json_shows_no_progress(
    tmp_path: Path, rig_file: Path, device_server: DeviceServer
) -> None:
    cmd = _run_on_card(tmp_path, rig_file, device_server.address, "--json")
    run, out = run_on_terminal(cmd, env=_clean_env(), timeout_s=120, stdout_pipe=True)
    assert run.returncode == 0, run.text()
    assert json.loads(out)["outcome"] == "completed"
    assert run.raw == b"", run.raw  # the terminal (stderr) got nothing: no bar, no escape code
