"""Trajectories through the real service: ``POST /trajectories/plan``."""

from __future__ import annotations

from typing import Any

from tests.integration.conftest import LiveServer

START = [4950.0, 4950.0]  # the daa-2x2 plate's start (the centre of the actuators)
RECT = {"start_um": START, "targets_um": [[4950, 4691], [5246, 4691], [5246, 4950], [4950, 4950]], "holding_a": 1.0}


def _plan(server: LiveServer, traj: dict[str, Any], role: str | None = "viewer") -> Any:
    with server.http(role) as h:
        return h.post("/api/v1/trajectories/plan", json={"trajectory": traj})


def test_plan_route_answers_the_documented_plan(server: LiveServer) -> None:
    r = _plan(server, RECT)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["start_um"] == START and len(plan["targets_um"]) == 4
    assert plan["grid_um"][0] > 50 and plan["grid_um"][1] > 50
    assert plan["boundary_um"] == [-100.0, -100.0, 10000.0, 10000.0]
    assert len(plan["predicted_um"]) == len(plan["steps"]) + 1 == plan["step_count"] + 1
    for s in plan["steps"]:
        assert set(s) >= {"axis", "direction", "driving_a", "holding_a", "return_a", "expected_um"}
        assert s["holding_a"] == 1.0 and s["return_a"] == 7.0
    assert plan["energy"]["total_a2s"] > 0
    assert plan["sequence"]["items"][0]["type"] == "step"
    with server.http("viewer") as h:
        paths = h.get("/openapi.json").json()["paths"]
    assert "/api/v1/trajectories/plan" in paths


def test_plan_route_starts_from_the_camera_when_start_is_omitted(server: LiveServer) -> None:
    r = _plan(server, {"targets_um": [[5200, 4950]], "holding_a": 1.0})
    assert r.status_code == 200, r.text
    x, y = r.json()["start_um"]
    assert abs(x - START[0]) < 5 and abs(y - START[1]) < 5  # the simulated camera, where the plate is now


def test_unreachable_target_is_422_naming_target_and_obstacle(server: LiveServer) -> None:
    traj = {
        "start_um": [3000, 8000],
        "targets_um": [[8000, 3000], [8000, 6000]],
        "obstacles": [{"circle_um": [15500, 16500, 300], "name": "screw"}],
        "safety_margin_um": 500,
    }
    r = _plan(server, traj)
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["code"] == "trajectory.unreachable"
    (p,) = err["problems"]
    assert p["loc"] == "trajectory.targets_um[1]"
    assert "target 1 (8000, 6000) µm" in p["message"] and "obstacles[0] 'screw'" in p["message"]


def test_plan_route_refuses_bad_documents_and_no_token(server: LiveServer) -> None:
    r = _plan(server, {"targets_um": [[1, 2]], "holding_a": "1"})
    assert r.status_code == 422
    assert [p["loc"] for p in r.json()["error"]["problems"]] == ["trajectory.holding_a"]
    assert _plan(server, RECT, role=None).status_code == 401
