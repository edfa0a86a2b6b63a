"""The coils' heat survives a restart and a ``kill -9`` of the real server (journal in its state dir)."""

from __future__ import annotations

import math
import time
from datetime import datetime
from typing import Any

import pytest

from daqctl.client import InterlockRefused
from daqctl.compiler import compile_sequence
from daqctl.config import load_rig
from daqctl.interlocks import Interlocks
from daqctl.sequence import parse_sequence
from tests.integration.conftest import ROOT, ServerFactory, wait_until

TAU_S = 5.0  # daa-2x2's cooling time constant


def train(n: int, current_a: float, on_ms: float, off_ms: float) -> dict[str, Any]:
    """``n`` pulses of ``current_a`` on A1.x, ``on_ms`` on and ``off_ms`` off."""
    pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": current_a, "width_ms": on_ms}
    return {"items": [it for _ in range(n) for it in (pulse, {"type": "wait", "ms": off_ms})]}


#: 3 s at 8 A, duty 0.5: A1.x ends near 72 of its 100 A²s.
HEAVY = train(15, 8.0, 100, 100)
#: 114 s at 6 A, duty 0.55: A1.x plateaus at 95 A²s. Long, so that however long a restart takes
#: the service comes back before LONG would have ended, and restores its whole bound.
LONG = train(600, 6.0, 100, 90)
#: 2.4 s at 10 A: 96 A²s on a cold coil, too much on one that holds 6 A²s more.
BURST = train(12, 10.0, 100, 100)


def _i2t(c: Any) -> tuple[float, float]:
    """A1.x's I²t (A²s) from /status, and when, cooled to a common instant.

    The server computes it somewhere within the request; of a few requests the quickest one
    is taken, at its middle (on a loaded machine a slow answer would blur the time by more
    than the 1 % the comparison allows: 50 ms of a 5 s time constant).
    """
    best: tuple[float, float, float] | None = None
    for _ in range(7):
        t0 = time.time()
        h = c.status().i2t_headroom["A1.x"]
        t1 = time.time()
        if best is None or t1 - t0 < best[0]:
            best = (t1 - t0, 100.0 * (1.0 - h), (t0 + t1) / 2)
    assert best is not None and best[0] < 0.05, best
    return best[1], best[2]


@pytest.mark.timeout(120)
def test_heat_survives_a_restart_cooled_by_the_time_it_took(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=1.0)  # device seconds are wall seconds: the cooling is comparable
    with srv.client() as c:
        assert c.run(HEAVY, timeout=60).state == "succeeded"
        before, t_before = _i2t(c)
    assert 50 < before < 90
    assert srv.stop() == 0
    srv.start()
    with srv.client() as c:
        after, t_after = _i2t(c)
    expected = before * math.exp(-(t_after - t_before) / TAU_S)
    assert after == pytest.approx(expected, rel=0.01), (before, after, t_after - t_before)


@pytest.mark.timeout(120)
def test_after_kill_9_mid_sequence_its_heat_still_refuses(start_server: ServerFactory) -> None:
    # Without a crash: right after LONG, BURST is refused; on cold coils it passes.
    rig = load_rig(ROOT / "deploy/rigs/daa-2x2.toml")
    il = Interlocks(rig)
    long = compile_sequence(rig, parse_sequence(LONG))
    il.commit(il.check(long, 0.0), 0.0, long.summary.duration_s, completed=True)
    burst = compile_sequence(rig, parse_sequence(BURST))
    with pytest.raises(Exception, match="I²t"):
        il.check(burst, long.summary.duration_s)
    Interlocks(rig).check(burst, 0.0)

    srv = start_server(sim_speed=1.0)  # device seconds are wall seconds, as on the rig
    with srv.client() as c:
        job = c.submit(LONG).id
        # Playing, not only taken from the queue: the heat bound is saved just before the first
        # sample, after the compile (seconds on a loaded PC), and a kill before it rightly leaves
        # nothing to count.
        wait_until(lambda: (s := c.status()).running_job == job and (s.running_progress or 0) > 0, 60, "LONG to play")
        time.sleep(2.0)  # 2 s into it: the coil is far from its plateau yet
    srv.kill9()
    srv.start()
    # At the restart LONG counts whole: its 95 A²s bound (it may have played on until it would have
    # ended), whatever the restart took. From then on the outputs are at 0 V and the coil cools.
    (restored,) = [e for e in srv.log_events() if e.get("event") == "heat.restored"]
    assert restored["i2t_headroom"]["A1.x"] < 0.06, restored
    t_restored = datetime.fromisoformat(restored["ts"].replace("Z", "+00:00")).timestamp()
    with srv.client() as c:
        assert c.get_job(job).state == "interrupted"
        cooled_s = time.time() - t_restored
        held_a2s = 95.0 * math.exp(-cooled_s / TAU_S)
        # BURST needs 96 of 100 A²s: refused while the coil holds more than 4 (~16 s after the
        # restore). A loaded PC can take that long to become ready (warm-up, check workers);
        # the refusal is asserted wherever the physics says it is due, with a margin.
        if held_a2s > 8.0:
            with pytest.raises(InterlockRefused) as e:
                c.validate(BURST)
            assert any("coil A1.x I²t" in p.message for p in e.value.problems), e.value.problems
            assert c.status().i2t_headroom["A1.x"] < 0.92
        else:
            print(f"ready {cooled_s:.1f} s after the restore: the coil had cooled; only the restored bound checked")
