"""A person at a terminal: --version, --help examples, completion, NO_COLOR, log lines, progress."""

from __future__ import annotations

import io
import json
import logging
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator
from importlib.metadata import version
from pathlib import Path

import pytest

from daqctl.cli.main import EXAMPLES, build_parser, main
from daqctl.rig.config import Rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.service.logs import JsonFormatter, configure_logging, resolve_format
from daqctl.terminal import duration, step_ends
from tests.conftest import RIGS, ROOT
from tests.terminal import SGR, posix_only, run_on_terminal

RIG = str(RIGS / "daa-2x2.toml")


def _subcommands() -> dict[str, object]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return dict(sub.choices)  # type: ignore[arg-type]


# ---- CLI conventions ----------------------------------------------------------------------------


def test_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"daqctl {version('daqctl')}"


@pytest.mark.parametrize("command", sorted(EXAMPLES))
def test_every_help_ends_with_an_example_that_parses(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [] if command == "daqctl" else [command]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    help_text = capsys.readouterr().out
    shown = [line.strip() for line in help_text.splitlines() if line.startswith("  daqctl ")]
    assert shown and shown == EXAMPLES[command], help_text
    for line in shown:
        words = shlex.split(line.split(" > ")[0])[1:]
        if "--print-completion" in words:
            continue  # prints the script and exits (its own test below)
        args = build_parser().parse_args(words)  # a bad example would exit 2 here
        assert args.command == (command if command != "daqctl" else words[0])


def test_every_command_has_examples() -> None:
    assert set(_subcommands()) | {"daqctl"} == set(EXAMPLES)


def test_completion_script_knows_the_commands_and_completes_files(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--print-completion", "bash"])
    assert e.value.code == 0
    script = capsys.readouterr().out
    for command in _subcommands():
        assert command in script
    assert "--rig" in script and "_shtab_compgen_files" in script
    bash = shutil.which("bash")
    if bash is None:
        return
    # bash itself reads it and registers the completion of daqctl
    r = subprocess.run([bash, "-c", 'eval "$1" && complete -p daqctl', "_", script], capture_output=True, timeout=30)
    assert r.returncode == 0, r.stderr.decode()
    assert b"daqctl" in r.stdout


def _realtime_run(tmp_path: Path) -> list[str]:
    p = tmp_path / "s.json"
    p.write_text(
        json.dumps(
            {"items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "return_a": 7, "repeat": 3}]}
        )
    )
    return [sys.executable, "-m", "daqctl.cli.main", "run", str(p), "--rig", RIG, "--realtime"]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "FORCE_COLOR")}
    env["TERM"] = "xterm-256color"
    return {**env, **extra}


@pytest.mark.slow
@posix_only
def test_a_terminal_gets_colour_and_no_color_leaves_none(tmp_path: Path) -> None:
    coloured, _ = run_on_terminal(_realtime_run(tmp_path), env=_env(), timeout_s=120)
    assert coloured.returncode == 0, coloured.text()
    assert "played 0.3 s of 0.3 s" in coloured.text() and SGR.search(coloured.raw)
    plain, _ = run_on_terminal(_realtime_run(tmp_path), env=_env(NO_COLOR="1"), timeout_s=120)
    assert plain.returncode == 0, plain.text()
    assert "played 0.3 s of 0.3 s" in plain.text()  # the bar is still drawn, in plain text
    assert not SGR.search(plain.raw), plain.raw


# ---- logs ---------------------------------------------------------------------------------------


@pytest.fixture
def root_logging() -> Iterator[None]:
    """configure_logging replaces the root logger's handlers: put pytest's back afterwards."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    for added in root.handlers:
        if added not in handlers:
            added.close()  # its writer thread ends
    root.handlers[:] = handlers
    root.setLevel(level)


def _written() -> None:
    """Wait for the log's writer thread (configure_logging queues every record)."""
    for handler in logging.getLogger().handlers:
        handler.flush()


def _uvicorn_started(logger: logging.Logger) -> None:
    """What uvicorn logs when it starts: the message, and a copy coloured for its own formatter."""
    logger.info(
        "Started server process [%d]",
        4242,
        extra={"color_message": "Started server process [\x1b[36m%d\x1b[0m]"},
    )


def test_json_lines_carry_no_escape_codes(root_logging: None, capsys: pytest.CaptureFixture[str]) -> None:
    configure_logging("info", "json")
    _uvicorn_started(logging.getLogger("uvicorn.error"))
    logging.getLogger("daqctl.test").warning(
        "job %s: \x1b[31mred\x1b[0m",
        "j1",
        extra={"event": "job.test", "job_id": "j1", "sequence": "\x1b[1mbold\x1b[0m"},
    )
    _written()
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\\u001b" not in err, err
    started, job = (json.loads(line) for line in err.splitlines())
    assert started["msg"] == "Started server process [4242]" and "color_message" not in started
    assert started["logger"] == "uvicorn.error" and started["level"] == "info"
    assert job["msg"] == "job j1: red" and job["sequence"] == "bold"
    assert job["event"] == "job.test" and job["job_id"] == "j1"


def test_text_lines_show_time_level_message_and_fields(root_logging: None, capsys: pytest.CaptureFixture[str]) -> None:
    configure_logging("info", "text")
    _uvicorn_started(logging.getLogger("uvicorn.error"))
    logging.getLogger("daqctl.test").info("job queued", extra={"event": "job.queued", "job_id": "j7"})
    logging.getLogger("daqctl.test").debug("not shown at info")
    _written()
    lines = [line.rstrip() for line in capsys.readouterr().err.splitlines()]
    assert len(lines) == 2, lines
    time_, level, *rest = lines[0].split()
    assert len(time_) == 8 and time_[2] == time_[5] == ":" and level == "INFO"
    assert " ".join(rest) == "Started server process [4242]"  # no colour copy, no braces
    assert lines[1].endswith("job queued  event=job.queued job_id=j7"), lines[1]
    assert not any(line.lstrip().startswith("{") for line in lines)


def test_auto_is_json_off_a_terminal_and_under_systemd(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert resolve_format("auto") == "json"
    assert resolve_format("text") == "text"
    if sys.platform != "win32":
        import pty

        master, slave = pty.openpty()
        try:
            with os.fdopen(os.dup(slave), "w") as tty:
                monkeypatch.setattr(sys, "stderr", tty)
                assert resolve_format("auto") == "text"
                monkeypatch.setenv("JOURNAL_STREAM", "8:12345")  # systemd connected stderr to the journal
                assert resolve_format("auto") == "json"
        finally:
            os.close(master)
            os.close(slave)


def test_json_formatter_keeps_the_exception() -> None:
    try:
        raise RuntimeError("zero failed")
    except RuntimeError:
        record = logging.getLogger("x").makeRecord("x", logging.ERROR, "f", 1, "boom", (), sys.exc_info())
    out = json.loads(JsonFormatter().format(record))
    assert out["msg"] == "boom" and "RuntimeError: zero failed" in out["exc"]


def test_the_service_settings_take_the_log_format(monkeypatch: pytest.MonkeyPatch) -> None:
    from pydantic import ValidationError

    from api.settings import ServiceSettings

    monkeypatch.setenv("DAQCTL_LOG_FORMAT", "json")
    assert ServiceSettings().log_format == "json"
    assert ServiceSettings(log_format="text").log_format == "text"
    monkeypatch.setenv("DAQCTL_LOG_FORMAT", "colour")
    with pytest.raises(ValidationError, match="log_format"):
        ServiceSettings()


# ---- progress -----------------------------------------------------------------------------------


def test_durations_read_as_a_person_reads_them() -> None:
    assert [duration(s) for s in (0.0, 9.96, 59.9, 60.0, 599.4, 3725.0)] == [
        "0.0 s",
        "10.0 s",
        "59.9 s",
        "1:00",
        "9:59",
        "1:02:05",
    ]


def test_step_ends_mark_every_displacement_step(rig_2x2: Rig) -> None:
    doc = {
        "pulse_ms": 20,
        "items": [
            {"type": "home", "corner": "x-y-"},
            {"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "return_a": 7, "repeat": 3},
            {"type": "wait", "ms": 50},
            {"type": "step", "axis": "x", "direction": "-", "driving_a": 3, "return_a": 7, "repeat": 2},  # a reversal
            {"type": "pulse", "coils": ["A1.y"], "current_a": 1},
            {"type": "step", "axis": "y", "direction": "+", "driving_a": 3, "holding_a": 1, "return_a": 7, "repeat": 4},
        ],
    }
    compiled = compile_sequence(rig_2x2, parse_sequence(doc))
    ends = step_ends(compiled)
    assert len(ends) == compiled.summary.step_count == 9
    assert ends == sorted(set(ends)) and ends[0] > 0 and ends[-1] < compiled.samples_per_channel
    # each step is whole once its return phase played: 5 pulses of 20 ms after the home's 8 at 100 kHz
    assert ends[0] == (8 + 5) * 2000


@pytest.mark.slow
def test_plan_run_shows_step_k_of_n_while_the_trajectory_plays(capsys: pytest.CaptureFixture[str]) -> None:
    traj = str(ROOT / "examples" / "trajectories" / "rectangle-2x2.json")
    # a quarter of real time: the 1.24 s plan plays for ~5 s, in one sequence
    args = ["plan", traj, "--rig", RIG, "--run", "--backend", "sim", "--sim-speed", "0.25", "--progress"]
    assert main(args) == 0
    err = capsys.readouterr().err
    shown = [(int(k), int(n)) for k, n in re.findall(r"step (\d+) of (\d+)", err)]
    assert shown and shown[-1] == (10, 10), err[-2000:]
    ks = [k for k, _ in shown]
    assert ks == sorted(ks)
    # steps counted from the samples the card generated, before the executor reported them at the end
    assert len({k for k in ks if 0 < k < 10}) >= 3, sorted(set(ks))


def test_json_output_never_shows_progress(capsys: pytest.CaptureFixture[str]) -> None:
    traj = str(ROOT / "examples" / "trajectories" / "rectangle-2x2.json")
    args = ["plan", traj, "--rig", RIG, "--run", "--backend", "sim", "--json", "--progress"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["run"]["outcome"] == "completed"
    assert "step" not in captured.err and "\x1b" not in captured.err


def test_calibration_fit_reports_each_evaluation(rig_2x2: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    from tools import calibrate  # the repository root is on sys.path (pytest's pythonpath)

    monkeypatch.setattr(calibrate, "MAX_EVALUATIONS", 2)  # two rounds of the eight published steps
    seen: list[tuple[int, int]] = []
    calibrate.fit(rig_2x2, lambda done, total: seen.append((done, total)))
    done = [d for d, _ in seen]
    assert done[0] == 1 and done == sorted(done) and seen[-1][0] == seen[-1][1] >= 2


def test_what_is_printed_under_a_bar_stays_on_a_stdout_that_is_no_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    """tools/calibrate.py prints the fitted table while its bar shows: `> fitted.toml` must get it."""
    from daqctl.terminal import ProgressDisplay

    with ProgressDisplay(enabled=True, force_terminal=True) as display:
        hook = display.counter("calibration fit", "evaluations")
        hook(1, 2)
        print("[physics.friction]")
        hook(2, 2)
    captured = capsys.readouterr()
    assert captured.out == "[physics.friction]\n"
    assert "2/2 evaluations" in captured.err and "[physics.friction]" not in captured.err
