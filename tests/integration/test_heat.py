"""The coils' heat survives a restart and a ``kill -9`` of the real server (journal in its state dir)."""

from __future__ import annotations

import math
import time
from datetime import datetime
from typing import Any

import pytest

from daqctl.client import InterlockRefused
from daqctl.errors import InterlockTripped
from daqctl.rig.config import load_rig
from daqctl.safety.interlocks import Interlocks
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from tests.integration.conftest import ROOT, ServerFactory, wait_until

TAU_S = 5.0  # daa-2x2's cooling time constant


def train(n: int, current_a: float, on_ms: float, off_ms: float, *, last_ms: float | None = None) -> dict[str, Any]:
    """``n`` pulses of ``current_a`` on A1.x, ``on_ms`` on and ``off_ms`` off (the last one ``last_ms`` long)."""
    pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": current_a, "width_ms": on_ms}
    items = [it for _ in range(n) for it in (pulse, {"type": "wait", "ms": off_ms})]
    if last_ms is not None:
        items[-2] = dict(pulse, width_ms=last_ms)
    return {"items": items}


# Pulses of 96 ms: with the converter's 0.5 ms lag each flows ~99.3 ms, under the 100 ms limit.
#: 3 s at 8 A, duty 0.5: A1.x ends near 69 of its 100 A²s (peak 70).
HEAVY = train(15, 8.0, 96, 104)
#: 114 s at 6 A, duty 0.55: A1.x plateaus near 92 A²s. Long, so that however long a restart takes
#: the service comes back before LONG would have ended, and restores its whole bound.
LONG = train(600, 6.0, 96, 94)
#: 2.4 s at 10 A: about 92 A²s on a cold coil, too much on one that holds 8 A²s more.
BURST = train(12, 10.0, 96, 104)


def probe(held_a2s: float, later_s: float) -> tuple[dict[str, Any], float]:
    """A 10 A train a cold A1.x takes, but not one holding ``held_a2s`` (cooling ``later_s`` before it plays).

    Its last pulse is cut to the sample so that a cold coil peaks just under the 100 A²s budget,
    leaving out half of what the held heat still adds at that peak: refused as long as that
    heat is there (up to τ·ln 2 = 3.5 s more than ``later_s`` late), taken on a cold coil.
    Sized with the interlocks themselves, on cold coils only. Returns it and the margin, A²s.
    """
    rig = load_rig(ROOT / "deploy/rigs/daa-2x2.toml")

    def cold_peak(doc: dict[str, Any]) -> tuple[float, float]:
        compiled = compile_sequence(rig, parse_sequence(doc))
        peak_s = compiled.summary.duration_s - 0.104  # the end of its last pulse
        try:
            return Interlocks(rig).check(compiled, 0.0).i2t_peak["A1.x"], peak_s
        except InterlockTripped:  # over the budget even on a cold coil
            return math.inf, peak_s

    for n in range(1, 40):
        full = train(n, 10.0, 96, 104)
        peak, peak_s = cold_peak(full)
        margin = held_a2s * math.exp(-(later_s + peak_s) / TAU_S) / 2
        if peak > 100.0 - margin:
            break
    lo, hi = 1, 9600  # the last pulse, in samples of 10 µs: the largest that stays under the target
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if cold_peak(train(n, 10.0, 96, 104, last_ms=mid / 100))[0] <= 100.0 - margin:
            lo = mid
        else:
            hi = mid - 1
    return train(n, 10.0, 96, 104, last_ms=lo / 100), margin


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
    # At the restart LONG counts whole: its 92 A²s bound (it may have played on until it would have
    # ended), whatever the restart took. From then on the outputs are at 0 V and the coil cools.
    (restored,) = [e for e in srv.log_events() if e.get("event") == "heat.restored"]
    assert restored["i2t_headroom"]["A1.x"] < 0.09, restored
    t_restored = datetime.fromisoformat(restored["ts"].replace("Z", "+00:00")).timestamp()
    restored_a2s = 100.0 * (1.0 - restored["i2t_headroom"]["A1.x"])
    with srv.client() as c:
        assert c.get_job(job).state == "interrupted"
        # However long the service took to become ready (warm-up, check workers on a loaded PC),
        # the coil holds what the restored bound has not yet cooled off; a sequence that needs
        # all but half of that is refused, and a cold coil takes it.
        # The probe is sized for the heat 5 s from now (its sizing and the request come first):
        # sooner, the coil holds more; up to 3.5 s later, still more than the margin.
        cooled_s = time.time() - t_restored
        held_a2s = restored_a2s * math.exp(-(cooled_s + 5.0) / TAU_S)
        assert held_a2s > 0.5, f"ready {cooled_s:.1f} s after the restore: the restored heat had cooled off"
        doc, margin = probe(held_a2s, later_s=0.0)
        with pytest.raises(InterlockRefused) as e:
            c.validate(doc)
        assert any("coil A1.x I²t" in p.message for p in e.value.problems), (e.value.problems, margin)
        Interlocks(rig).check(compile_sequence(rig, parse_sequence(doc)), 0.0)  # a cold coil takes it
