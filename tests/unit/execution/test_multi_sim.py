"""Two plates swap places on the simulator, planned together, each corrected from its own camera reading.

daa-5x5 (deploy/rigs/daa-5x5.toml): two 22 mm plates on the bottom rows, 29.7 mm apart, trade places;
one passes over the other. Everything asserted is measured on the simulated plates (their trails and
poses, the kernel's contacts), not taken from the plan. About 30 s (the plan's ~640 windows and its
re-plans), so it is marked slow.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from daqctl.backends import build_simulator
from daqctl.execution.multi import FINE_UM, MultiExecutor, WindowEvent
from daqctl.planner.multi import MultiPlanner
from daqctl.planner.support import ArrayTops
from daqctl.planner.table import resolve_step_table
from daqctl.planner.trajectory import MultiTrajectory, parse_trajectory_document
from daqctl.rig import load_rig
from tests.conftest import RIGS

MARGIN_UM = 1000.0
SIZE_UM = 22_000.0
TARGETS = {"left": (34_650.0, 4_950.0), "right": (4_950.0, 4_950.0)}


def _turned_half_um(theta_mrad: float) -> float:
    """Half the bounding box of a square plate turned by ``theta``."""
    t = abs(theta_mrad) / 1000.0
    return SIZE_UM / 2 * (math.cos(t) + math.sin(t))


@pytest.mark.slow
def test_two_plates_swap_places_closed_loop_keeping_the_margin() -> None:
    rig = load_rig(RIGS / "daa-5x5.toml")
    table = resolve_step_table(rig, RIGS / "daa-5x5.toml")
    doc = parse_trajectory_document(
        {
            "objects": [{"name": n, "targets_um": [list(t)]} for n, t in TARGETS.items()],
            "safety_margin_um": MARGIN_UM,
            "replan_every_steps": 80,
        }
    )
    assert isinstance(doc, MultiTrajectory)
    planner = MultiPlanner(table, rig)
    tops = ArrayTops.of(rig)
    with build_simulator(rig) as controller:
        plant = controller.plant
        assert plant is not None
        origin = {p.name: p.start_center_mm for p in rig.physics.all_plates}  # type: ignore[union-attr]
        gaps: list[float] = []
        carried: list[bool] = []
        last = {"t": plant.end_s or 0.0, "left": 0.0, "right": 0.0}

        def on_window(e: WindowEvent) -> None:
            # the chunk just played, from the plates' trails at 1 kHz (the simulator keeps the last run's),
            # each footprint grown to the bounding box of its plate turned as far as at either end of the chunk
            end = plant.end_s
            assert end is not None
            times = np.arange(last["t"], end, 1e-3)
            for n in TARGETS:  # the trail covers the chunk: from its start, or the plate stood still (end rows only)
                t_rows = plant.history(n)[0]
                assert t_rows.size <= 2 or t_rows[0] <= last["t"] + 0.05, (n, t_rows[:1], last["t"])
            turn = {n: max(abs(last[n]), abs(plant.plate_pose(n)[2])) for n in TARGETS}
            xy = {}
            for n in TARGETS:
                x, y = plant.positions_at_um(times, n)
                ox, oy = origin[n]  # type: ignore[misc]
                xy[n] = (x + ox * 1000.0, y + oy * 1000.0)
            half = _turned_half_um(turn["left"]) + _turned_half_um(turn["right"])
            dx = np.maximum(np.abs(xy["left"][0] - xy["right"][0]) - half, 0.0)
            dy = np.maximum(np.abs(xy["left"][1] - xy["right"][1]) - half, 0.0)
            gaps.append(float(np.min(np.hypot(dx, dy))))
            last.update({"t": end, **{n: plant.plate_pose(n)[2] for n in TARGETS}})
            carried.extend(tops.carried(plant.plate_centre_um(n), (SIZE_UM, SIZE_UM)) for n in TARGETS)

        summary, result = MultiExecutor(controller, planner).run(doc, on_window=on_window)
        assert summary.outcome == "completed", summary.outcome

        # both end within 5 µm of their targets (the simulated plates, not the camera)
        for name, target in TARGETS.items():
            x, y = plant.plate_centre_um(name)
            assert math.hypot(x - target[0], y - target[1]) <= 5.0, (name, x, y)
        assert all(o.reached for o in result.objects)
        assert FINE_UM < 5.0
        smallest = min(gaps)
        print(
            f"\nswap on daa-5x5: {result.windows} windows played ({result.planned_windows} planned, "
            f"{result.one_at_a_time_windows} one at a time), {result.replans} re-plans, smallest gap "
            f"{smallest:.0f} µm, turns {[round(last[n], 1) for n in TARGETS]} mrad, "
            f"final errors {[o.final_error_um for o in result.objects]}"
        )
        assert len(gaps) >= result.windows // 80
        assert smallest >= MARGIN_UM
        # the kernel never saw them within 10 µm of touching, and no touch was reported
        (gap,) = plant.plate_gaps()
        assert gap["smallest_gap_um"] is None or gap["smallest_gap_um"] >= MARGIN_UM
        assert plant.plates_touched() == []
        # never where too few MPMs carry it, measured after every chunk
        assert carried and all(carried)
        # the makespan below moving one object at a time (corrections included)
        assert result.windows < result.one_at_a_time_windows
