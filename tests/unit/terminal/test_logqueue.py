"""The log's queue: a thread that logs never waits on where the log goes, and what is dropped is counted."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
from pathlib import Path

from daqctl.terminal.logqueue import QueuedHandler

ROOT = Path(__file__).resolve().parents[3]


class Stalled(logging.Handler):
    """A sink that blocks until released: a full pipe, a terminal on hold, a disk that hangs."""

    def __init__(self) -> None:
        super().__init__()
        self.unblock = threading.Event()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.unblock.wait(30)
        self.lines.append(self.format(record))


def test_logging_returns_while_the_sink_is_stalled_and_the_drops_are_reported() -> None:
    sink = Stalled()
    handler = QueuedHandler(sink, capacity=100)
    log = logging.getLogger("daqctl.test.logqueue")
    log.propagate = False
    log.addHandler(handler)
    try:
        done = threading.Event()

        def zero_thread() -> None:  # logs as the e-stop's zero thread would, 1000 lines
            for i in range(1000):
                log.error("abort failed; writing 0 V alone (%d)", i)
            done.set()

        t = threading.Thread(target=zero_thread, daemon=True)
        t.start()
        t.join(10)
        # The sink has not written a line yet, and the logging thread is through all 1000.
        assert done.is_set() and not sink.lines, "a thread that logs waited on a stalled sink"
        assert handler.dropped >= 1000 - 100 - 1  # the queue's 100 (and the one being written) are kept
        sink.unblock.set()
        handler.flush(10)
        assert sink.lines[0] == "abort failed; writing 0 V alone (0)"
        # Each "dropped" line stands where the records were lost and counts them exactly: the
        # numbers of the lines written on either side of it differ by its count + 1.
        last, lost, reported = -1, 0, 0
        for line in sink.lines:
            if "dropped" in line:
                lost = int(line.split()[0])
                assert line == f"{lost} log record(s) dropped: the log's writer fell behind"
                reported += lost
                continue
            number = int(line.rsplit("(", 1)[1].rstrip(")"))
            assert number == last + 1 + lost, (last, lost, number)
            last, lost = number, 0
        assert last + 1 + lost == 1000 and reported == handler.dropped
    finally:
        log.removeHandler(handler)
        handler.close()


def test_a_record_keeps_its_arguments_and_its_traceback_as_they_were_when_logged() -> None:
    sink = Stalled()
    sink.unblock.set()
    sink.setFormatter(logging.Formatter("%(message)s"))
    handler = QueuedHandler(sink)
    log = logging.getLogger("daqctl.test.logqueue.copy")
    log.propagate = False
    log.addHandler(handler)
    try:
        state = ["zero"]
        try:
            raise RuntimeError("the link is gone")
        except RuntimeError:
            log.exception("outputs %s", state)
        state[0] = "unknown"  # changed after the call: the line says what was true then
        handler.flush(10)
        assert sink.lines[0].startswith("outputs ['zero']")
        assert "RuntimeError: the link is gone" in sink.lines[0]
    finally:
        log.removeHandler(handler)
        handler.close()


_CLI_LOGS = """
import logging
from daqctl.cli.main import _warnings_queued
with _warnings_queued():
    for i in range(20_000):  # about 1 MB of warnings: 16 times what a pipe holds
        logging.getLogger("daqctl.control.player").warning("abort failed; writing 0 V alone (%d) %s", i, "x" * 40)
    print("logged", flush=True)
"""


def test_the_cli_logs_through_the_queue_a_stderr_nobody_reads_holds_no_thread() -> None:
    # stderr is a pipe this test does not read until the child says it is through: a terminal on
    # hold (Ctrl-S) or a stalled reader. Written on the thread that logs, 64 KiB in it would block.
    p = subprocess.Popen(
        [sys.executable, "-c", _CLI_LOGS],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    said: list[bytes] = []
    reader = threading.Thread(target=lambda: said.append(p.stdout.readline() if p.stdout else b""), daemon=True)
    reader.start()
    reader.join(60)
    try:
        assert said == [b"logged\n"], "the logging thread waited on a stderr nobody read"
    finally:
        _, err = p.communicate(timeout=60)  # reading stderr lets the writer (and the exit) go on
    assert p.returncode == 0
    lines = err.decode().splitlines()
    assert lines[0] == "abort failed; writing 0 V alone (0) " + "x" * 40
    assert any(line.endswith("log record(s) dropped: the log's writer fell behind") for line in lines), lines[-3:]
