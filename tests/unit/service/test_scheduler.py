"""The scheduler on the simulated card, without HTTP: queue order, one job at a time, cancel, e-stop, restart.

Each test builds the service's core as ``api/container.py`` does (a controller on the simulated
PCI-6733, a journal in a temporary directory, an event bus, real check lanes) and reads what
happened where it is recorded: the journal, the bus's events, and the simulated card's own levels.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.errors import InterlockTripped
from daqctl.rig.config import Rig
from daqctl.service.auth import Principal
from daqctl.service.errors import JobNotCancellable, JobNotFound
from daqctl.service.events import Event, EventBus, Subscription
from daqctl.service.journal import JOURNAL_FILE, Journal
from daqctl.service.models import TERMINAL_STATES, Job
from daqctl.service.scheduler import Scheduler
from daqctl.sim_backend.simdaq import Fault, SimDaq
from tests.conftest import step_seq

OPERATOR = Principal("lab", "operator")
VIEWER = Principal("screen", "viewer")


def body(doc: dict[str, Any]) -> bytes:
    return json.dumps({"sequence": doc}).encode()


def steps(repeat: int, *, name: str | None = None, home: bool = False) -> dict[str, Any]:
    """``repeat`` x-steps on the 2×2 rig, 0.1 s of device time each (``home``: every MPM to x-y- first)."""
    doc = step_seq("x", 3, 1, repeat=repeat)
    if home:  # a step cut short leaves the corners it would change unknown: a home makes them known
        doc["items"].insert(0, {"type": "home", "corner": "x-y-"})
    if name is not None:
        doc["name"] = name
    return doc


def hot() -> dict[str, Any]:
    """~2 s at 59 % duty of 9.5 A on A1.x: within the I²t budget from cold, not right after itself."""
    items: list[dict[str, Any]] = []
    for _ in range(20):
        items += [{"type": "pulse", "coils": ["A1.x"], "current_a": 9.5, "width_ms": 56}, {"type": "wait", "ms": 44}]
    return {"name": "hot", "items": items}


@asynccontextmanager
async def service(state_dir: Path, rig: Rig, *, speed: float = math.inf) -> AsyncIterator[Scheduler]:
    """A started scheduler on a new simulated card; stopped on the way out unless the test stopped it."""
    controller = build_simulator(rig, speed=speed, physics=False, record=True)
    scheduler = Scheduler(controller, Journal(state_dir / JOURNAL_FILE), EventBus(), backend="sim")
    await scheduler.start()
    try:
        yield scheduler
    finally:
        if scheduler.ready:
            await scheduler.stop()


def card_of(scheduler: Scheduler) -> SimDaq:
    card = scheduler.controller.driver
    assert isinstance(card, SimDaq)
    return card


async def submit(scheduler: Scheduler, doc: dict[str, Any]) -> str:
    job, created = await scheduler.submit(body(doc), principal=OPERATOR)
    assert created
    return job.id


async def until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``cond`` on the event loop (the scheduler's worker runs meanwhile) until it holds."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.005)


async def settled(scheduler: Scheduler, job_id: str, timeout_s: float = 60.0) -> Job:
    await until(lambda: scheduler.get(job_id).state in TERMINAL_STATES, timeout_s, f"job {job_id} to end")
    return scheduler.get(job_id)


class Heard:
    """Every event a subscription received so far, in order."""

    def __init__(self, bus: EventBus) -> None:
        self._sub: Subscription = bus.subscribe()
        self._events: list[Event] = []

    def events(self) -> list[Event]:
        while self._sub.queue.qsize():
            ev = self._sub.queue.get_nowait()
            assert ev is not None, "the stream ended"
            self._events.append(ev)
        return list(self._events)

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events()]


def job_changes(events: list[Event]) -> list[tuple[str, str]]:
    """(job id, state) of every job event after its queueing, in the order announced."""
    return [(e.data["id"], e.data["state"]) for e in events if e.kind == "job" and e.data["state"] != "queued"]


def playing(scheduler: Scheduler, job_id: str) -> bool:
    """The job is the running one and the card is driving a coil now."""
    return scheduler.status().running_job == job_id and not card_of(scheduler).all_zero()


# ---- the queue ----------------------------------------------------------------------------------


async def test_jobs_play_one_at_a_time_in_the_order_they_were_submitted(tmp_path: Path, rig_2x2: Rig) -> None:
    async with service(tmp_path, rig_2x2, speed=4.0) as scheduler:
        heard = Heard(scheduler.bus)
        first = await submit(scheduler, steps(20, name="long"))  # 2 s of device time, 0.5 s here
        rest = [await submit(scheduler, steps(2, name=f"short-{k}")) for k in range(3)]
        ids = [first, *rest]
        assert scheduler.status().queue_length >= 2  # they waited behind one another, not each alone
        jobs = [await settled(scheduler, i) for i in ids]
        assert [j.state for j in jobs] == ["succeeded"] * 4
        # Announced in submission order, each job ended before the next started.
        assert job_changes(heard.events()) == [(i, s) for i in ids for s in ("running", "succeeded")]
        for before, after in itertools.pairwise(jobs):
            assert before.finished_at is not None and after.started_at is not None
            assert after.started_at >= before.finished_at
        assert card_of(scheduler).all_zero()


# ---- cancel -------------------------------------------------------------------------------------


async def test_cancel_drops_a_queued_job_and_aborts_the_running_one_to_zero(tmp_path: Path, rig_2x2: Rig) -> None:
    async with service(tmp_path, rig_2x2, speed=2.0) as scheduler:
        card = card_of(scheduler)
        heard = Heard(scheduler.bus)
        running = await submit(scheduler, steps(60, name="long"))  # 6 s of device time, 3 s here
        queued = await submit(scheduler, steps(2, name="queued"))
        await until(lambda: playing(scheduler, running), 10, "the long job to play")
        zeros = card.zero_writes
        # A queued job is dropped in the journal; the running one plays on.
        dropped = await scheduler.cancel(queued, principal=OPERATOR)
        assert dropped.state == "cancelled" and dropped.started_at is None
        assert dropped.error is not None and dropped.error.code == "job.cancelled"
        assert scheduler.status().running_job == running
        # The running one is aborted: its answer comes once it ended, with the card at 0 V.
        t0 = time.monotonic()
        aborted = await scheduler.cancel(running, principal=OPERATOR)
        assert time.monotonic() - t0 < 3.0
        assert aborted.state == "cancelled", aborted
        assert aborted.summary is not None and aborted.summary.outcome == "aborted"
        assert aborted.summary.pulse_count > 0
        assert card.all_zero() and card.zero_writes > zeros
        st = scheduler.status()
        assert st.running_job is None and not st.estop_latched and st.queue_length == 0
        assert st.outputs_v is not None and set(st.outputs_v.values()) == {0.0}
        # The dropped job never started; a finished job cannot be cancelled; an unknown one is not found.
        assert (queued, "running") not in job_changes(heard.events())
        with pytest.raises(JobNotCancellable):
            await scheduler.cancel(running, principal=OPERATOR)
        with pytest.raises(JobNotFound):
            await scheduler.cancel("no-such-job", principal=OPERATOR)
        # No e-stop is involved: the next job plays.
        after = await submit(scheduler, steps(2, name="after", home=True))
        assert (await settled(scheduler, after)).state == "succeeded"


async def test_a_cancel_of_a_job_taken_but_not_yet_generating_stops_it_before_a_sample_is_played(
    tmp_path: Path, rig_2x2: Rig
) -> None:
    async with service(tmp_path, rig_2x2) as scheduler:
        card = card_of(scheduler)
        # Long enough that reading and compiling it on the DAQ thread takes a moment; 15 min if it played.
        doc = steps(3000)
        doc["items"].append({"type": "wait", "ms": 600_000})
        job = await submit(scheduler, doc)
        await until(lambda: scheduler.get(job).state == "running", 30, "the job to be taken")
        # Read at the press: the compile may end while the cancel is on its way.
        generating_at_press = scheduler.controller.running
        ended = await scheduler.cancel(job, principal=OPERATOR)
        assert ended.state == "cancelled", ended  # not still playing its 15 minutes
        assert card.all_zero()
        if generating_at_press is None:  # pressed before the generation existed: nothing may have played
            assert card.recorded()[1].shape[1] == 0


# ---- the e-stop and the status -------------------------------------------------------------------


async def test_the_status_after_an_estop_says_latched_at_zero_and_the_queue_waits_for_the_reset(
    tmp_path: Path, rig_2x2: Rig
) -> None:
    async with service(tmp_path, rig_2x2, speed=2.0) as scheduler:
        card = card_of(scheduler)
        heard = Heard(scheduler.bus)
        running = await submit(scheduler, steps(60))
        queued = [await submit(scheduler, steps(2)) for _ in range(2)]
        await until(lambda: playing(scheduler, running), 10, "the job to play")
        assert scheduler.shared_status(60.0)["estop_latched"] is False
        result = await scheduler.estop("door opened", principal=VIEWER)  # any principal may press it
        assert result.latched and result.aborted_job == running and result.outputs == "zero"
        assert card.all_zero()
        aborted = await settled(scheduler, running)
        assert aborted.state == "failed" and aborted.error is not None and aborted.error.code == "interlock.estop"
        for job_id in queued:  # queued before the latch: failed, never played
            job = await settled(scheduler, job_id)
            assert job.state == "failed" and job.started_at is None
            assert job.error is not None and job.error.code == "interlock.estop"
        await until(lambda: "estop" in heard.kinds(), 5, "the estop event")
        st = scheduler.status()
        assert st.estop_latched and st.estop_reason == "door opened" and st.estops == 1
        assert st.running_job is None and st.queue_length == 0 and st.outputs == "zero"
        assert st.outputs_v is not None and set(st.outputs_v.values()) == {0.0}
        # A snapshot is never shared across an event: the latch shows at once, not after 60 s.
        assert scheduler.shared_status(60.0)["estop_latched"] is True
        # Latched: a job is accepted and held; the reset lets it play.
        held = await submit(scheduler, steps(2, home=True))
        await asyncio.sleep(0.5)
        assert scheduler.get(held).state == "queued" and scheduler.status().queue_length == 1
        after = await scheduler.reset_estop(principal=OPERATOR)
        assert not after.estop_latched
        assert (await settled(scheduler, held)).state == "succeeded"
        st = scheduler.status()
        assert st.estops == 1 and not st.estop_latched  # one press, counted once
        assert [e.data["by"] for e in heard.events() if e.kind == "estop"] == ["screen"]


async def test_a_converter_fault_during_a_job_latches_the_estop_once_at_zero(tmp_path: Path, rig_2x2: Rig) -> None:
    async with service(tmp_path, rig_2x2) as scheduler:
        card = card_of(scheduler)
        heard = Heard(scheduler.bus)
        card.inject_fault(Fault.CONVERTER_FAULT, at_sample=20_000, channel="ao2")
        job = await settled(scheduler, await submit(scheduler, steps(10)))
        assert job.state == "failed" and job.error is not None and job.error.code == "daq.converter_fault"
        st = scheduler.status()
        assert st.estop_latched and st.estops == 1 and st.outputs == "zero"
        assert card.all_zero()
        await until(lambda: "estop" in heard.kinds(), 5, "the estop event")
        assert [e.data["by"] for e in heard.events() if e.kind == "estop"] == ["fault"]


# ---- the interlocks -----------------------------------------------------------------------------


async def test_interlocks_refuse_at_submit_and_again_when_the_job_plays(tmp_path: Path, rig_2x2: Rig) -> None:
    async with service(tmp_path, rig_2x2) as scheduler:
        heard = Heard(scheduler.bus)
        trips = scheduler.controller.interlocks.trips
        over = {"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 500}]}
        with pytest.raises(InterlockTripped, match=r"A1\.x"):
            await scheduler.submit(body(over), principal=OPERATOR)
        assert scheduler.controller.interlocks.trips == trips + 1  # counted here, not only in the worker
        # Held by a latch, two hot jobs are both checked against the cold coil and accepted; once
        # released, the second is checked again after the first warmed it, and refused.
        await scheduler.estop("hold the queue", principal=OPERATOR)
        first = await submit(scheduler, hot())
        second = await submit(scheduler, hot())
        await scheduler.reset_estop(principal=OPERATOR)
        assert (await settled(scheduler, first)).state == "succeeded"
        refused = await settled(scheduler, second)
        assert refused.state == "failed" and refused.summary is None  # nothing of it played
        assert refused.error is not None and refused.error.code.startswith("interlock.")
        assert any("I²t" in p.message for p in refused.error.problems)
        assert scheduler.stats.runtime_interlock_trips == 1
        interlocks = [e.data for e in heard.events() if e.kind == "interlock"]
        assert [(d["source"], d["job_id"]) for d in interlocks] == [("submit", None), ("run", second)]


# ---- shutdown and restart -----------------------------------------------------------------------


async def test_a_stop_interrupts_the_running_job_keeps_the_queue_and_the_restart_plays_it(
    tmp_path: Path, rig_2x2: Rig
) -> None:
    async with service(tmp_path, rig_2x2, speed=2.0) as scheduler:
        card = card_of(scheduler)
        running = await submit(scheduler, steps(60))
        kept = await submit(scheduler, steps(2, home=True))
        await until(lambda: playing(scheduler, running), 10, "the job to play")
        await scheduler.stop()
        assert card.all_zero()
    async with service(tmp_path, rig_2x2) as again:
        assert again.recovery is not None and not again.recovery.unclean
        assert again.recovery.queued == [kept]
        interrupted = again.get(running)
        assert interrupted.state == "interrupted"
        assert interrupted.error is not None and interrupted.error.code == "service.interrupted"
        assert not again.status().estop_latched  # a clean stop: nothing to latch
        assert (await settled(again, kept)).state == "succeeded"
