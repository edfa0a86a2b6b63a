"""Checks in a worker process see what the live controller would: the snapshot carries its state."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daqctl.backends import build_simulator
from daqctl.errors import InterlockTripped, JsonInputError
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.service import checks
from daqctl.service.errors import RequestInvalid
from tests.conftest import RIGS, ROOT, step_seq

LIMITS = checks.Limits(max_sequence_s=3600.0, max_segments=1_000_000)


def body(doc: dict[str, object]) -> bytes:
    return json.dumps({"sequence": doc}).encode()


def hot(n: int = 20) -> dict[str, object]:
    """~2 s at 59 % duty of 9.5 A on A1.x (56 ms on, then its 3.4 ms lag tail).

    Within the I²t budget from cold, not from warm.
    """
    items: list[dict[str, object]] = []
    for _ in range(n):
        items += [{"type": "pulse", "coils": ["A1.x"], "current_a": 9.5, "width_ms": 56}, {"type": "wait", "ms": 44}]
    return {"items": items}


@pytest.fixture
def worker(rig_2x2: Rig) -> None:
    checks.load_rig(pickle.dumps(rig_2x2))  # this process plays the worker's part (at its own priority)


def test_a_worker_check_sees_the_heat_the_corners_and_the_latch(rig_2x2: Rig, worker: None) -> None:
    c = build_simulator(rig_2x2, physics=False)
    with c:
        c.run(parse_sequence(hot()))  # the coil is warm now, and the MPMs moved
        live = c.validate(parse_sequence(step_seq("x", 3, 1)))
        out = checks.work("validate", body(step_seq("x", 3, 1)), checks.snapshot(c), LIMITS)
        assert out.error is None and out.answer_json is not None
        assert json.loads(out.answer_json) == json.loads(live.model_dump_json())
        # the warm coil refuses in the worker as it would here
        with pytest.raises(InterlockTripped):
            c.validate(parse_sequence(hot()))
        refused = checks.work("submit", body(hot()), checks.snapshot(c), LIMITS)
        assert refused.error is not None and refused.tripped
        err = refused.error.error()
        assert isinstance(err, InterlockTripped) and "A1.x" in str(err) and err.problems
        c.estop("latched")
        latched = checks.work("validate", body(step_seq("x", 3, 1)), checks.snapshot(c), LIMITS)
        assert latched.answer_json is not None and json.loads(latched.answer_json)["estop_latched"] is True


def test_a_duplicate_key_is_refused_naming_it(rig_2x2: Rig, worker: None) -> None:
    c = build_simulator(rig_2x2, physics=False)
    raw = b'{"sequence": {"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 11, "current_a": 2}]}}'
    out = checks.work("submit", raw, checks.snapshot(c), LIMITS)
    assert out.digest is None and out.error is not None
    err = out.error.error()
    assert isinstance(err, JsonInputError) and err.code == "input.duplicate_key"
    assert err.problems[0].loc == "sequence.items[0].current_a"


def test_a_body_that_breaks_the_schema_is_located(rig_2x2: Rig, worker: None) -> None:
    c = build_simulator(rig_2x2, physics=False)
    out = checks.work(
        "validate", body({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": "3"}]}), None, LIMITS
    )
    assert out.error is not None
    err = out.error.error()
    assert isinstance(err, RequestInvalid) and err.code == "request.invalid"
    assert [p.loc for p in err.problems] == ["sequence.items[0].pulse.current_a"]
    del c


def test_the_canonical_document_ignores_key_order_and_spacing(rig_2x2: Rig, worker: None) -> None:
    doc = step_seq("x", 3, 1)
    a = checks.work("parse", body(doc), None, LIMITS)
    b = checks.work(
        "parse", json.dumps({"sequence": dict(reversed(list(doc.items())))}, indent=2).encode(), None, LIMITS
    )
    assert a.digest == b.digest and a.doc_text == b.doc_text and a.digest is not None


_LANES_THEN_WAIT = """
import asyncio, os, sys, time
from daqctl.rig.config import load_rig
from daqctl.service.checks import LANES, CheckLanes

lanes = CheckLanes(load_rig(sys.argv[1]))
asyncio.run(lanes.start())
print(" ".join(str(lanes._pool(lane).submit(os.getpid).result(timeout=60)) for lane in LANES), flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie still answers kill(0): on Linux read its state
    status = Path(f"/proc/{pid}/status")
    return not (status.exists() and "\nState:\tZ" in status.read_text())


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="kill -9 and kill(0) are the POSIX way to say it")
def test_check_workers_end_when_the_service_is_killed() -> None:
    """A ``kill -9`` of the service leaves no check worker behind (they idled for good before)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _LANES_THEN_WAIT, str(RIGS / "daa-2x2.toml")],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout is not None
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert len(workers) == 2 and all(_alive(p) for p in workers), workers
    finally:
        proc.kill()
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.05)
    left = [p for p in workers if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"check workers {left} outlived the killed service"
