"""``kill -9`` during a running job, then a restart on the same state directory."""

from __future__ import annotations

import pytest

from daqctl.client import SequenceRejected
from daqctl.service.scheduler import RECOVERY_REASON
from tests.integration.conftest import ROOT, ServerFactory, step_sequence, wait_until


@pytest.mark.timeout(120)
def test_kill_9_during_a_job_then_restart(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=2.0)
    with srv.client() as c:
        running = c.submit(step_sequence(80, name="interrupted")).id  # 8 s of device time
        queued = [c.submit(step_sequence(2, name=f"queued-{i}")).id for i in range(3)]

        def playing() -> bool:
            st = c.status()
            return st.running_job == running and any(v != 0.0 for v in (st.outputs_v or {}).values())

        wait_until(playing, 10, "the job to play")
        corners_before = c.status().corners
    srv.kill9()  # no handler runs; only what was committed survives

    srv.start()
    with srv.client() as c:
        st = c.status()
        # Outputs zeroed, nothing running, the e-stop latched until an operator resets it.
        assert all(v == 0.0 for v in (st.outputs_v or {}).values())
        assert st.running_job is None
        assert st.estop_latched and st.estop_reason == RECOVERY_REASON
        # The running job is interrupted; the queue is intact, in order, and held.
        job = c.get_job(running)
        assert job.state == "interrupted"
        assert job.error is not None and job.error.code == "service.interrupted"
        assert job.finished_at is not None
        assert [c.get_job(q).state for q in queued] == ["queued"] * 3
        assert st.queue_length == 3
        assert [j.id for j in reversed(c.list_jobs(state="queued").jobs)] == queued
        # The MPMs moved during the interrupted job: the corners journaled before it are stale,
        # so every corner is unknown, and a step (which needs them) is refused, saying how to home.
        assert corners_before == {a: "x-y-" for a in ACTUATORS}
        assert st.corners == {a: None for a in ACTUATORS}
        with pytest.raises(SequenceRejected) as refused:
            c.validate(step_sequence(1))
        (problem,) = refused.value.problems
        assert problem.loc == "items[0]" and "A1, A2, A3, A4" in problem.message
        assert '{"type": "home", "corner": "x-y-"}' in problem.message
        # validation answers and says the latched e-stop would hold the job
        assert c.validate(HOME_THEN_STEP).estop_latched is True
        # Reset: the kept queue runs, in submission order; its steps are refused for the corners.
        c.reset()
        finished = [c.wait(q, timeout=30) for q in queued]
        assert [j.state for j in finished] == ["failed"] * 3
        assert all(j.error is not None and '"home"' in j.error.problems[0].message for j in finished)
        assert [j.started_at for j in finished] == sorted(j.started_at or "" for j in finished)
        # Home, then step: every simulated MPM goes to x+ alone (the plate stays), then the −x
        # step moves the plate as a step from x+ does on a fresh simulated array.
        done = c.run(HOME_THEN_STEP, timeout=60)
        assert done.state == "succeeded", done.error
        assert c.status().corners == {a: "x+y-" for a in ACTUATORS}
    assert done.summary is not None and done.summary.plate is not None
    plate = done.summary.plate
    assert done.summary.simulated_corners == {a: "x+y-" for a in ACTUATORS}
    (step_um,) = plate.steps_um
    reference = _fresh_step_from_x_plus()
    assert reference < -20.0  # a real step, tens of µm
    assert step_um[0] == pytest.approx(reference, rel=0.3), (step_um, reference)
    assert abs(plate.displacement_um[0] - step_um[0]) < 1.0  # the homing moved the plate by < 1 µm
    events = [e.get("event") for e in srv.log_events()]
    assert "recovery.unclean" in events


ACTUATORS = ("A1", "A2", "A3", "A4")
#: Every MPM to x+y−, then one −x displacement step (3 A driving, 1 A holding, 7 A return).
HOME_THEN_STEP = {
    "items": [
        {"type": "home", "corner": "x+y-"},
        {"type": "step", "axis": "x", "direction": "-", "driving_a": 3, "holding_a": 1, "return_a": 7},
    ]
}


def _fresh_step_from_x_plus() -> float:
    """The −x plate step of a fresh simulated 2×2 array whose MPMs were switched to x+ (in this process)."""
    from daqctl.backends import build_simulator
    from daqctl.rig.config import load_rig
    from daqctl.sequences.document import parse_sequence

    c = build_simulator(load_rig(ROOT / "deploy/rigs/daa-2x2.toml"))
    with c:
        switch = [{"type": "pulse", "coils": [f"{a}.x"], "current_a": 7} for a in ACTUATORS]
        s = c.run(parse_sequence({"items": [*switch, HOME_THEN_STEP["items"][1]]}))
    assert s.simulated_corners == {a: "x+y-" for a in ACTUATORS} and s.plate is not None
    return s.plate.steps_um[0][0]


def test_clean_restart_keeps_a_latched_estop(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=10.0)
    with srv.client() as c:
        c.estop("door open")
    assert srv.stop() == 0
    srv.start()
    with srv.client() as c:
        st = c.status()
        assert st.estop_latched and st.estop_reason == "door open"
        c.reset()
        assert c.run(step_sequence(1), timeout=30).state == "succeeded"
