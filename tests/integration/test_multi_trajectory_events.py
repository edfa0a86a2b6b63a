"""A trajectory job of several objects announces each played chunk of windows (``trajectory_windows``), on daa-5x5."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.integration.conftest import LiveServer
from tests.integration.test_ids_tokens_keys import events_after
from tests.integration.test_multi_trajectories import UP, FiveByFive

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def server_5x5(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A server per test: each test moves both plates from their starts."""
    s = FiveByFive(tmp_path_factory.mktemp("five-events") / "state", 50.0)
    s.start()
    yield s
    s.stop()


def _windows_events(server: LiveServer, job_id: str) -> list[dict[str, Any]]:
    return [e.data for e in events_after(server, 0) if e.kind == "trajectory_windows" and e.data["job_id"] == job_id]


def test_a_closed_loop_job_announces_every_chunk_and_its_last_is_the_result(server_5x5: LiveServer) -> None:
    doc = {**UP, "replan_every_steps": 8}
    with server_5x5.client() as c:
        job = c.wait(c.submit(trajectory=doc).id, timeout=120)
    assert job.state == "succeeded", job.error
    assert job.summary is not None and job.summary.multi_trajectory is not None
    result = job.summary.multi_trajectory
    events = _windows_events(server_5x5, job.id)
    # one event per chunk: every 8 windows, the corrections included; the windows played only grow
    assert len(events) >= 3, events
    played = [e["windows"] for e in events]
    assert played == sorted(played) and played[-1] == result.windows, (played, result.windows)
    assert all(e["windows"] <= e["windows_total"] for e in events)
    # each event's measured positions are the result's, chunk by chunk (after the start)
    for obj in result.objects:
        assert [e["measured_um"][obj.name] for e in events] == obj.measured_um[1:], obj.name
        assert [e["predicted_um"][obj.name] for e in events] == obj.predicted_um[1:], obj.name


def test_an_open_loop_job_is_one_chunk_announced_at_its_end(server_5x5: LiveServer) -> None:
    with server_5x5.client() as c:
        job = c.wait(c.submit(trajectory=UP).id, timeout=120)
    assert job.state == "succeeded", job.error
    assert job.summary is not None and job.summary.multi_trajectory is not None
    events = _windows_events(server_5x5, job.id)
    assert job.summary.multi_trajectory.windows > 0
    assert [e["windows"] for e in events] == [job.summary.multi_trajectory.windows]
    assert events[0]["windows_total"] == events[0]["windows"]


def test_a_job_of_several_objects_beyond_its_tolerance_fails_naming_each_object_missed(
    server_5x5: LiveServer,
) -> None:
    doc = {**UP, "tolerance_um": 1.0}  # open loop: the simulated plates end some µm off the table's prediction
    with server_5x5.client() as c:
        job = c.wait(c.submit(trajectory=doc).id, timeout=120)
    assert job.state == "failed" and job.error is not None
    assert job.summary is not None and job.summary.multi_trajectory is not None
    assert job.summary.outcome == "off_target"
    missed = [o for o in job.summary.multi_trajectory.objects if o.reached is False]
    assert missed, job.summary.multi_trajectory.objects
    assert job.error.code == "trajectory.off_target", job.error  # not "the generation was aborted"
    for o in missed:
        assert f"{o.name} (" in job.error.message, job.error.message
    assert "beyond the tolerance of 1 µm" in job.error.message and "replan_every_steps: 8" in job.error.message
