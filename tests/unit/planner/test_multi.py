"""Several objects planned together: the document, the support rule, windows, swept margins, makespan, the compile.

The swap is daa-5x5's two 22 mm plates trading places (deploy/rigs/daa-5x5.toml says why that array);
every check of a plan here recomputes what it checks from the plan's own predicted positions and the
rig, not from the numbers the planner reports about itself.
"""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.errors import PlanningError
from daqctl.planner import StepTable
from daqctl.planner.multi import MultiPlanner
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.support import ArrayTops, hull_depth_um
from daqctl.planner.table import resolve_step_table
from daqctl.planner.trajectory import MultiTrajectory, Trajectory, parse_trajectory_document
from daqctl.rig import Rig, load_rig
from daqctl.sequences import parse_sequence
from tests.conftest import RIGS

PLATE = (22_000.0, 22_000.0)
SWAP: dict[str, Any] = {
    "objects": [
        {"name": "left", "targets_um": [[34_650, 4_950]]},
        {"name": "right", "targets_um": [[4_950, 4_950]]},
    ],
    "safety_margin_um": 1000,
}


@pytest.fixture(scope="module")
def rig_5x5() -> Rig:
    return load_rig(RIGS / "daa-5x5.toml")


@pytest.fixture(scope="module")
def table_5x5(rig_5x5: Rig) -> StepTable:
    return resolve_step_table(rig_5x5, RIGS / "daa-5x5.toml")


@pytest.fixture(scope="module")
def swap_plan(rig_5x5: Rig, table_5x5: StepTable) -> MultiPlan:
    doc = parse_trajectory_document(SWAP)
    assert isinstance(doc, MultiTrajectory)
    return MultiPlanner(table_5x5, rig_5x5).plan(doc)


# ---- the document ------------------------------------------------------------------------


def test_a_document_of_one_object_reads_as_before() -> None:
    doc = parse_trajectory_document({"start_um": [1, 2], "targets_um": [[3, 4]]})
    assert isinstance(doc, Trajectory) and doc.targets_um == [(3.0, 4.0)]


def test_objects_and_one_object_fields_together_are_refused_naming_both() -> None:
    with pytest.raises(PlanningError) as e:
        parse_trajectory_document({**SWAP, "targets_um": [[1, 2]], "start_um": [0, 0]})
    locs = [p.loc for p in e.value.problems]
    assert "objects" in locs and "targets_um" in locs and "start_um" in locs
    assert "objects" in str(e.value) and "targets_um" in str(e.value)


def test_duplicate_object_names_and_unknown_fields_are_refused() -> None:
    twice = {"objects": [{"name": "a", "targets_um": [[1, 2]]}, {"name": "a", "targets_um": [[3, 4]]}]}
    with pytest.raises(PlanningError, match="'a' appear"):
        parse_trajectory_document(twice)
    with pytest.raises(PlanningError) as e:
        parse_trajectory_document({"objects": [{"name": "a", "targets_um": [[1, 2]], "speed": 3}]})
    assert any(p.loc == "objects[0].speed" for p in e.value.problems)
    with pytest.raises(PlanningError):  # strict: "3" is not 3 µm
        parse_trajectory_document({"objects": [{"name": "a", "targets_um": [["3", 2]]}]})


# ---- which EDAs carry an object --------------------------------------------------------------


def test_three_mpms_not_in_a_line_with_the_centre_inside_carry_a_plate(rig_5x5: Rig) -> None:
    tops = ArrayTops.of(rig_5x5)
    # a 22 mm plate centred on a 2 x 2 block: four carriers, centre 4.95 mm inside them
    assert tops.carriers((4_950, 4_950), PLATE) == ["A1", "A2", "A6", "A7"]
    assert tops.carried((4_950, 4_950), PLATE)
    # a 12 mm plate over one column only: two MPMs in a line, it would tip
    assert len(tops.carriers((0, 4_950), (3_000, 12_000))) == 2
    assert not tops.carried((0, 4_950), (3_000, 12_000))
    # centred on the array's corner MPM: on the edge of its carriers' hull, on the point of tipping
    assert not tops.carried((0, 0), PLATE)
    # a 22 mm plate anywhere between the outermost MPMs (0.5 mm in) is carried: it can go anywhere
    xs = [500 + k * 1_000 for k in range(39)]
    assert all(tops.carried((x, y), PLATE) for x in xs for y in (500, 19_800, 39_100))


def test_hull_depth() -> None:
    import numpy as np

    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=np.float64)
    assert hull_depth_um(square, (5, 5)) == pytest.approx(5.0)
    assert hull_depth_um(square, (1, 5)) == pytest.approx(1.0)
    assert hull_depth_um(square, (-1, 5)) == pytest.approx(-1.0)
    assert hull_depth_um(np.array([[0, 0], [5, 0], [10, 0]], dtype=np.float64), (5, 0)) == -np.inf


def test_an_object_is_never_sent_where_too_few_mpms_carry_it(rig_5x5: Rig, table_5x5: StepTable) -> None:
    """A target over the corner MPM alone is refused, naming the object, the target and the rule."""
    doc = parse_trajectory_document(
        {"objects": [{"name": "left", "targets_um": [[0, 0]]}, {"name": "right", "targets_um": [[34_650, 4_950]]}]}
    )
    assert isinstance(doc, MultiTrajectory)
    with pytest.raises(PlanningError) as e:
        MultiPlanner(table_5x5, rig_5x5).plan(doc)
    assert e.value.problems[0].loc == "objects[0].targets_um[0]"
    assert "'left'" in str(e.value) and "at least 3" in str(e.value)


def test_starts_closer_than_the_margin_are_refused(rig_5x5: Rig, table_5x5: StepTable) -> None:
    doc = parse_trajectory_document(
        {
            "objects": [
                {"name": "a", "start_um": [11_000, 11_000], "targets_um": [[11_000, 11_000]]},
                {"name": "b", "start_um": [33_500, 11_000], "targets_um": [[33_500, 11_000]]},
            ],
            "safety_margin_um": 1000,
        }
    )
    assert isinstance(doc, MultiTrajectory)
    with pytest.raises(PlanningError, match="under the 1000 µm margin"):
        MultiPlanner(table_5x5, rig_5x5).plan(doc)


# ---- the swap ----------------------------------------------------------------------------


def _positions_by_window(plan: MultiPlan) -> dict[str, list[tuple[float, float]]]:
    """Each object's predicted position before window 0 and after every window (it stays when it does not move)."""
    out: dict[str, list[tuple[float, float]]] = {}
    for op in plan.objects:
        by_window = {s.window: k for k, s in enumerate(op.steps)}
        pos = [(op.start_um[0], op.start_um[1])]
        for w in range(plan.window_count):
            k = by_window.get(w)
            pos.append((op.predicted_um[k + 1][0], op.predicted_um[k + 1][1]) if k is not None else pos[-1])
        out[op.name] = pos
    return out


def _box(p: tuple[float, float], q: tuple[float, float]) -> tuple[float, float, float, float]:
    hw, hh = PLATE[0] / 2, PLATE[1] / 2
    return (min(p[0], q[0]) - hw, min(p[1], q[1]) - hh, max(p[0], q[0]) + hw, max(p[1], q[1]) + hh)


def _gap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return float((dx * dx + dy * dy) ** 0.5)


def test_the_swap_keeps_the_margin_swept_over_every_window(swap_plan: MultiPlan) -> None:
    """Over every window, the boxes the two footprints sweep are at least the margin apart."""
    pos = _positions_by_window(swap_plan)
    smallest = min(
        _gap(_box(pos["left"][w], pos["left"][w + 1]), _box(pos["right"][w], pos["right"][w + 1]))
        for w in range(swap_plan.window_count)
    )
    assert smallest >= 1000.0
    assert swap_plan.smallest_gap_um == pytest.approx(smallest)
    # they do pass each other: at some window their x ranges overlap (one is over the other)
    assert any(abs(pos["left"][w][0] - pos["right"][w][0]) < PLATE[0] for w in range(swap_plan.window_count))


def test_the_swap_steps_both_in_one_window_on_disjoint_edas_and_beats_one_at_a_time(
    swap_plan: MultiPlan, rig_5x5: Rig
) -> None:
    tops = ArrayTops.of(rig_5x5)
    pos = _positions_by_window(swap_plan)
    both = 0
    for w in swap_plan.windows:
        item = swap_plan.sequence["items"][w.index] if swap_plan.sequence else None
        assert item is not None and item["type"] == "window"
        sets = [set(m["actuators"]) for m in item["moves"]]
        assert all(a.isdisjoint(b) for a, b in itertools.combinations(sets, 2))
        both += len(w.moves) == 2
        # each move drives every MPM its footprint touches, start and end, and no MPM under the other object
        for entry, move in zip(w.moves, item["moves"], strict=True):
            p, q = pos[entry.object][w.index], pos[entry.object][w.index + 1]
            assert set(tops.driven(p, PLATE)) | set(tops.driven(q, PLATE)) == set(move["actuators"])
            for other in pos:
                if other != entry.object:
                    assert set(move["actuators"]).isdisjoint(tops.driven(pos[other][w.index], PLATE))
    assert both > 100  # most of the run moves both
    assert swap_plan.window_count < swap_plan.one_at_a_time_windows
    assert swap_plan.duration_s < swap_plan.one_at_a_time_s
    assert swap_plan.one_at_a_time_windows == sum(op.step_count for op in swap_plan.objects)


def test_the_planner_never_sends_a_plate_where_too_few_mpms_carry_it(swap_plan: MultiPlan, rig_5x5: Rig) -> None:
    tops = ArrayTops.of(rig_5x5)
    for op in swap_plan.objects:
        assert all(tops.carried((p[0], p[1]), PLATE) for p in op.predicted_um), op.name
        # the grid steps between predicted positions are one step long: no position in between is skipped
        assert all(abs(s.expected_um[0]) + abs(s.expected_um[1]) < 140 for s in op.steps)
        assert abs(op.predicted_final_error_um[0]) < 100 and abs(op.predicted_final_error_um[1]) < 100


def test_the_swap_compiles_and_passes_the_interlocks(swap_plan: MultiPlan, rig_5x5: Rig) -> None:
    """What `daqctl validate` does with the plan's sequence: compile on the rig, every interlock."""
    assert swap_plan.sequence is not None
    seq = parse_sequence(swap_plan.sequence, "plan")
    with build_simulator(rig_5x5) as controller:
        summary = controller.validate(seq)
    assert summary.duration_s == pytest.approx(swap_plan.duration_s, rel=1e-6)
    assert summary.step_count == swap_plan.window_count  # one driving pulse a window
    assert summary.pulse_count > swap_plan.window_count


def test_an_obstacle_between_is_kept_clear_along_every_move(rig_5x5: Rig, table_5x5: StepTable) -> None:
    """One plate across the array past a post in the middle: every move's swept footprint keeps the margin."""
    doc = parse_trajectory_document(
        {
            "objects": [{"name": "left", "targets_um": [[34_650, 4_950]]}],
            "obstacles": [{"circle_um": [19_800, 19_800, 1_500], "name": "post"}],
            "safety_margin_um": 1000,
        }
    )
    assert isinstance(doc, MultiTrajectory)
    plan = MultiPlanner(table_5x5, rig_5x5).plan(doc)
    op = plan.objects[0]
    for p, q in itertools.pairwise(op.predicted_um):
        box = _box((p[0], p[1]), (q[0], q[1]))
        dx = max(box[0] - 19_800, 19_800 - box[2], 0.0)
        dy = max(box[1] - 19_800, 19_800 - box[3], 0.0)
        assert (dx * dx + dy * dy) ** 0.5 - 1_500 >= 1_000 - 1e-6
    assert plan.smallest_gap_um is None


def test_one_at_a_time_moves_one_object_a_window(rig_5x5: Rig, table_5x5: StepTable) -> None:
    """Two plates that need not pass: one at a time plans, and never two in a window."""
    doc = parse_trajectory_document(
        {
            "objects": [
                {"name": "left", "targets_um": [[4_950, 34_650]]},
                {"name": "right", "targets_um": [[34_650, 34_650]]},
            ]
        }
    )
    assert isinstance(doc, MultiTrajectory)
    planner = MultiPlanner(table_5x5, rig_5x5)
    serial = planner.plan(doc, strategy="one_at_a_time")
    together = planner.plan(doc)
    assert all(len(w.moves) == 1 for w in serial.windows)
    assert together.algorithm.startswith("prioritised")
    assert together.window_count < serial.window_count


def test_an_object_no_camera_sees_needs_its_start(rig_5x5: Rig, table_5x5: StepTable) -> None:
    """On the simulator a plate's camera gives its start; an object of another name must say where it is."""
    from daqctl.execution.multi import MultiExecutor

    doc = parse_trajectory_document(
        {
            "objects": [
                {"name": "left", "targets_um": [[4_950, 9_950]]},
                {"name": "ghost", "targets_um": [[34_650, 9_950]]},
            ]
        }
    )
    assert isinstance(doc, MultiTrajectory)
    with build_simulator(rig_5x5) as controller:
        ex = MultiExecutor(controller, MultiPlanner(table_5x5, rig_5x5))
        with pytest.raises(PlanningError) as e:
            ex.starts(doc)
        assert e.value.problems[0].loc == "objects[1].start_um" and "'ghost'" in str(e.value)
        starts = ex.starts(doc.model_copy(update={"objects": doc.objects[:1]}))
    assert starts["left"] == pytest.approx((4_950.0, 4_950.0), abs=1.0)  # the camera: where the plate is
