"""Several objects through the real service on daa-5x5: ``POST /trajectories/plan``, a trajectory job, the client."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from daqctl.planner.multi_models import MultiPlan
from tests.integration.conftest import ROOT, LiveServer

#: Each plate 3 mm up: a short job, both plates moving in the same windows.
UP: dict[str, Any] = {
    "name": "both up",
    "objects": [
        {"name": "left", "targets_um": [[4950, 7950]]},
        {"name": "right", "targets_um": [[34650, 7950]]},
    ],
    "safety_margin_um": 1000,
}
SWAP: dict[str, Any] = {
    "objects": [
        {"name": "left", "start_um": [4950, 4950], "targets_um": [[34650, 4950]]},
        {"name": "right", "start_um": [34650, 4950], "targets_um": [[4950, 4950]]},
    ],
    "safety_margin_um": 1000,
}


class FiveByFive(LiveServer):
    """The service on the simulated 5 × 5 array of two plates."""

    def command(self) -> list[str]:
        cmd = super().command()
        cmd[cmd.index("--rig") + 1] = str(ROOT / "deploy/rigs/daa-5x5.toml")
        return cmd


@pytest.fixture(scope="module")
def server_5x5(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    s = FiveByFive(tmp_path_factory.mktemp("five") / "state", 50.0)
    s.start()
    yield s
    s.stop()


def test_plan_route_answers_a_plan_of_several_objects(server_5x5: LiveServer) -> None:
    with server_5x5.http("viewer") as h:
        r = h.post("/api/v1/trajectories/plan", json={"trajectory": SWAP})
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["kind"] == "multi" and [o["name"] for o in plan["objects"]] == ["left", "right"]
    assert plan["window_count"] < plan["one_at_a_time_windows"]
    assert plan["smallest_gap_um"] >= 1000
    items = plan["sequence"]["items"]
    assert len(items) == plan["window_count"] and {i["type"] for i in items} == {"window"}
    both = [w for w in plan["windows"] if len(w["moves"]) == 2]
    assert both and all(len(items[w["index"]]["moves"]) == 2 for w in both)


def test_plan_route_refuses_objects_with_one_object_fields_naming_both(server_5x5: LiveServer) -> None:
    with server_5x5.http("viewer") as h:
        r = h.post("/api/v1/trajectories/plan", json={"trajectory": {**SWAP, "targets_um": [[1, 2]]}})
        dup = h.post(
            "/api/v1/trajectories/plan",
            json={"trajectory": {"objects": [SWAP["objects"][0], SWAP["objects"][0]]}},
        )
    assert r.status_code == 422, r.text
    (p,) = r.json()["error"]["problems"]
    assert p["loc"].startswith("trajectory") and "objects" in p["message"] and "targets_um" in p["message"]
    assert dup.status_code == 422 and "'left' appear" in dup.text


def test_a_job_of_several_objects_moves_each_plate_to_its_target(server_5x5: LiveServer) -> None:
    with server_5x5.client() as c:
        job = c.wait(c.submit(trajectory=UP).id, timeout=120)
        again = c.get_job(job.id)
    assert job.state == "succeeded", job
    assert job.summary is not None and job.summary.multi_trajectory is not None
    result = job.summary.multi_trajectory
    assert [o.name for o in result.objects] == ["left", "right"]
    for o in result.objects:
        assert o.final_error_um is not None and max(abs(e) for e in o.final_error_um) < 100.0, o
        assert o.measured_um[0] is not None and o.measured_um[-1] is not None
        assert o.measured_um[-1][1] - o.measured_um[0][1] > 2500.0  # it did move up
    assert result.windows == result.planned_windows < result.one_at_a_time_windows
    assert again.trajectory is not None and [o["name"] for o in again.trajectory["objects"]] == ["left", "right"]


def test_the_client_plans_several_objects(server_5x5: LiveServer) -> None:
    with server_5x5.client("viewer") as c:
        plan = c.plan(SWAP)
    assert isinstance(plan, MultiPlan)
    assert plan.objects[0].predicted_um[0] == [4950.0, 4950.0]
