"""The simulated plant remembers a bounded history: one run's, however many runs the service plays.

The service plays jobs for weeks on one plant; the full time series of every played part
(MPMs, coil currents, normal forces, plate) must not pile up (35 MB per 678 jobs before).
"""

from __future__ import annotations

import itertools

import numpy as np

from daqctl.backends import build_simulator
from daqctl.rig.config import Rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.physics import ArrayPlant
from tests.conftest import step_seq

#: Four +x then four −x steps with 1 A holding: the plate ends near where it started.
JOB = {
    "pulse_ms": 20,
    "items": [
        {"type": "step", "axis": "x", "direction": d, "driving_a": 3, "holding_a": 1, "return_a": 7, "repeat": 4}
        for d in ("+", "-")
    ],
}


def test_the_service_plant_keeps_one_runs_history_however_many_runs_it_plays(rig_2x2: Rig) -> None:
    """What the controller's plant holds after 40 runs is what it held after 5."""
    sequence = parse_sequence(JOB)
    with build_simulator(rig_2x2) as controller:
        plant = controller.plant
        assert isinstance(plant, ArrayPlant)
        for _ in range(5):
            summary = controller.run(sequence)
            assert summary.plate is not None and len(summary.plate.steps_um) == 8
        rows_5 = plant.mpm_history()["t_s"].size, plant.history()[0].size
        for _ in range(35):
            summary = controller.run(sequence)
        rows_40 = plant.mpm_history()["t_s"].size, plant.history()[0].size
    # each run is 0.85 s of device time: 850 more history rows of 184 bytes were kept per run before
    assert rows_40 == rows_5
    assert rows_40[0] <= 2, rows_40  # what is left after the report: the row to interpolate from
    assert summary.plate is not None and abs(summary.plate.steps_um[0][0]) > 10.0  # reports still made


def test_the_plants_stores_stay_the_size_of_one_run(rig_2x2: Rig) -> None:
    """The arrays behind the history are allocated for one run, and stay so over many."""
    sequence = parse_sequence(JOB)
    with build_simulator(rig_2x2) as controller:
        plant = controller.plant
        assert isinstance(plant, ArrayPlant)
        controller.run(sequence)
        first = plant.history_rows()
        for _ in range(20):
            controller.run(sequence)
        assert plant.history_rows() == first
    assert first["detail_capacity"] <= 4 * 1024, first  # 850 rows a run, in a store that doubles


def test_the_full_time_series_is_kept_for_detail_s_only(rig_2x2: Rig) -> None:
    plant = ArrayPlant(rig_2x2, detail_s=0.5)
    compiled = compile_sequence(rig_2x2, parse_sequence(step_seq("x", 3.0, 1.0, repeat=4)))
    volts = compiled.volts()
    rate = compiled.sample_rate_hz
    t0 = 0.0
    for _ in range(6):  # 6 × 0.42 s of device time, in blocks of 1000 samples
        for a in range(0, volts.shape[1], 1000):
            plant.on_played(t0 + a / rate, rate, compiled.channels, volts[:, a : a + 1000])
        t0 += volts.shape[1] / rate
    t = plant.mpm_history()["t_s"]
    assert t[-1] - t[0] <= 0.5
    assert t.size <= 0.5 * 1000 + 1  # 1 kHz history rows
    rows = plant.history_rows()
    assert rows["detail_capacity"] <= 4 * 1024, rows  # the store follows what is kept
    # the plate's trail (what reports read) is longer: the whole 2.5 s
    trail_t = plant.history()[0]
    assert trail_t[0] < 0.01 and trail_t[-1] >= 2.39


def test_the_trail_drops_only_rows_it_can_give_back_exactly(rig_2x2: Rig) -> None:
    """Rows where the plate stood still are dropped; interpolating the trail gives every row back bit for bit."""
    plant = ArrayPlant(rig_2x2)
    compiled = compile_sequence(rig_2x2, parse_sequence(step_seq("x", 3.0, 1.0, repeat=3)))
    volts = compiled.volts()
    rate = compiled.sample_rate_hz
    edges = [0, 1, 99, 100, 101, 2000, 2001, 7777, volts.shape[1]]
    for a, b in itertools.pairwise(edges):
        plant.on_played(a / rate, rate, compiled.channels, volts[:, a:b])
    full = plant.mpm_history()
    t_trail, _, _ = plant.history()
    assert t_trail.size < full["t_s"].size / 2  # the plate stands still through each return phase
    x, y = plant.positions_at_um(full["t_s"])
    np.testing.assert_array_equal(x, full["plate_um"][:, 0])
    np.testing.assert_array_equal(y, full["plate_um"][:, 1])


def test_forget_before_keeps_the_row_to_interpolate_from(rig_2x2: Rig) -> None:
    """After a forget, the next run's report reads the same positions as on a plant that forgot nothing."""
    compiled = compile_sequence(rig_2x2, parse_sequence(step_seq("x", 3.0, repeat=2)))
    volts = compiled.volts()
    rate = compiled.sample_rate_hz
    end_s = volts.shape[1] / rate
    forgetful, keeper = ArrayPlant(rig_2x2), ArrayPlant(rig_2x2)
    for plant in (forgetful, keeper):
        plant.on_played(0.0, rate, compiled.channels, volts)
    forgetful.forget_before(end_s)
    assert forgetful.mpm_history()["t_s"].size <= 1
    assert forgetful.position_at_um(end_s) == keeper.position_at_um(end_s)
    for plant in (forgetful, keeper):
        plant.on_played(end_s, rate, compiled.channels, volts)  # the next run plays on
    times = end_s + np.linspace(0.0, end_s, 101)
    np.testing.assert_array_equal(forgetful.positions_at_um(times), keeper.positions_at_um(times))
    assert forgetful.plate_position_um()[0] > forgetful.position_at_um(end_s)[0] + 10.0


def test_the_row_store_keeps_exactly_the_window_through_moves_and_shrinks() -> None:
    """The store against a plain list: appends of every size, windows that drop part of a block, forgets."""
    from daqctl.sim_backend.physics._history import Rows as _Rows

    rng = np.random.default_rng(5)
    store = _Rows({"v": (2,)}, window_s=3.0)
    t_all: list[float] = []
    t_next = 0.0
    for step in range(400):
        n = int(rng.integers(0, 300))
        t = t_next + np.arange(n) * 0.001
        t_next += n * 0.001 + 0.0005
        store.append({"t_s": t, "v": np.stack([t, -t], axis=1)})
        t_all += t.tolist()
        if t_all:
            t_all = [x for x in t_all if x >= t_all[-1] - 3.0]
        if step % 97 == 96 and t_all:  # a report was made: forget before its end
            cut = t_all[len(t_all) // 2]
            store.forget_before(cut)
            t_all = t_all[t_all.index(cut) :]
        np.testing.assert_array_equal(store.column("t_s"), t_all)
        np.testing.assert_array_equal(store.column("v"), np.stack([t_all, [-x for x in t_all]], axis=1).reshape(-1, 2))
        assert store.capacity <= max(1024, 4 * len(store) + 600)
