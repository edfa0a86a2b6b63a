"""`--backend nidaqmx` against the simulated device server reports what `--backend sim` reports, plate included."""

from __future__ import annotations

from typing import Any

import grpc
import pytest

from daqctl.backends import build_controller, build_simulator
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.grpc_server import start_server
from daqctl.sim_backend.plant_service import RemotePlant

STEPS: dict[str, Any] = {
    "items": [
        {"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "holding_a": 1, "return_a": 7, "repeat": 2},
        {"type": "step", "axis": "y", "direction": "+", "driving_a": 2, "return_a": 7},
    ]
}


@pytest.mark.slow
def test_same_summary_and_plate_motion_over_grpc(rig_2x2: Rig) -> None:
    assert rig_2x2.physics is not None
    seq = parse_sequence(STEPS)
    local = build_simulator(rig_2x2)
    with local:
        expected = local.run(seq)
    srv = start_server(rig_2x2)
    try:
        remote = build_controller(rig_2x2, "nidaqmx", grpc=srv.address)
        with remote:
            got = remote.run(seq)
        assert srv.card.all_zero()
    finally:
        srv.stop()
    assert expected.plate is not None and len(expected.plate.steps_um) == 3
    assert expected.plate.steps_um[0][0] > 10 and expected.plate.steps_um[2][1] > 10  # it did move, x then y
    assert got.model_dump() == expected.model_dump()


@pytest.mark.slow
def test_the_servers_plant_forgets_each_run_once_it_is_reported(rig_2x2: Rig) -> None:
    """Over gRPC too, the plant keeps one run's history, not every run's (the server may run for weeks)."""
    seq = parse_sequence(STEPS)
    srv = start_server(rig_2x2)
    try:
        remote = build_controller(rig_2x2, "nidaqmx", grpc=srv.address)
        with remote:
            first = remote.run(seq)
            rows = [srv.plant.mpm_history()["t_s"].size]
            for _ in range(4):
                again = remote.run(seq)
                rows.append(srv.plant.mpm_history()["t_s"].size)
    finally:
        srv.stop()
    assert rows == [rows[0]] * 5 and rows[0] <= 2, rows  # 0.9 s of 1 kHz rows were kept per run before
    assert first.plate is not None and again.plate is not None
    assert again.plate.steps_um[0][0] > 10


@pytest.mark.slow
def test_a_server_without_physics_reports_no_plate(rig_2x2: Rig) -> None:
    srv = start_server(rig_2x2, physics=False)
    try:
        assert srv.plant is None
        assert RemotePlant.connect(grpc.insecure_channel(srv.address)) is None
        c = build_controller(rig_2x2, "nidaqmx", grpc=srv.address)
        with c:
            s = c.run(parse_sequence(STEPS))
        assert s.plate is None and s.outcome == "completed"
    finally:
        srv.stop()
