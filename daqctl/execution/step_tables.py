"""Make a step table by playing steps on a rig and measuring what each one did.

For every holding current, axis and driving current: one sequence of ``repeat`` steps in +
then ``repeat`` in − (so the plate comes back), each step measured from the run's plate
motion (the simulator reports it; [DAA2x2] Fig. 9 measured 20 repetitions a point with the
camera). When the plate has wandered more than ``recentre_um`` from where it began (the two
directions rarely step exactly alike), a few unrecorded steps bring it back, so a long scan
never walks it off the array. Every sequence is played through the controller: compiled,
checked by the interlocks, like any other.
"""

from __future__ import annotations

import datetime as dt
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from daqctl.control import RigController
from daqctl.errors import PlanningError
from daqctl.execution.cooling import run_cooled
from daqctl.planner.table import StepRow, StepTable, parse_step_table
from daqctl.sequences import parse_sequence

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class ScanPlan:
    """What to measure.

    Attributes:
        holdings_a: Holding currents ([DAA2x2] Fig. 9: 0 and 1 A).
        currents_a: Driving currents of the first pass.
        refine_levels: Passes that then measure half-way between two neighbouring currents whose
            steps differ by more than ``refine_um`` and ``refine_ratio`` of the larger: the table
            is dense where the step changes fast (near the threshold, [DAA2x2] Fig. 9), where
            linear interpolation between rows would otherwise err most.
        axes: Axes to scan.
        repeat: Steps per direction and point.
        return_a, pulse_ms: How every step is made ([DAA2x2]: 7 A, 20 ms).
        recentre_um: Bring the plate back when it is further than this from its start.
    """

    holdings_a: Sequence[float] = (0.0, 1.0)
    currents_a: Sequence[float] = tuple(round(1.0 + 0.25 * k, 2) for k in range(37))
    refine_levels: int = 3
    refine_um: float = 3.0
    refine_ratio: float = 0.1
    axes: Sequence[str] = ("x", "y")
    repeat: int = 4
    return_a: float = 7.0
    pulse_ms: float = 20.0
    recentre_um: float = 800.0


def _steps_doc(axis: str, moves: list[tuple[str, float, int]], holding_a: float, scan: ScanPlan) -> dict[str, object]:
    return {
        "name": "step-table scan",
        "pulse_ms": scan.pulse_ms,
        "items": [
            {
                "type": "step",
                "axis": axis,
                "direction": d,
                "driving_a": current,
                "holding_a": holding_a,
                "return_a": scan.return_a,
                "repeat": n,
            }
            for d, current, n in moves
        ],
    }


def _play(controller: RigController, doc: dict[str, object]) -> tuple[np.ndarray, np.ndarray]:
    """Play ``doc``; the per-step displacements (n, 2) and the plate's position after it (µm, from its start)."""
    summary, _waited = run_cooled(controller, parse_sequence(doc, "step-table scan"))
    if summary.outcome != "completed":
        raise PlanningError(
            f"a step-table sequence ended {summary.outcome}; the table is incomplete", code="step_table.aborted"
        )
    plate = summary.plate
    if plate is None or plate.final_position_um is None:
        raise PlanningError(
            "a step table needs each step's measured displacement: this backend reports no plate motion "
            "(the simulator does; on a real rig, measure with the camera and give the CSV)",
            code="step_table.no_measurement",
        )
    return np.asarray(plate.steps_um, dtype=np.float64).reshape(-1, 2), np.asarray(plate.final_position_um)


def _recentre(
    controller: RigController, pos: np.ndarray, home: np.ndarray, holding_a: float, scan: ScanPlan
) -> np.ndarray:
    """A few unrecorded steps towards ``home`` (bounded: 6 rounds), at a mid current that steps reliably."""
    current = 4.0
    for _round in range(6):
        off = pos - home
        a = int(np.argmax(np.abs(off)))
        if abs(off[a]) <= scan.recentre_um / 2:
            break
        axis = "xy"[a]
        direction = "-" if off[a] > 0 else "+"
        steps, pos = _play(controller, _steps_doc(axis, [(direction, current, 1)], holding_a, scan))
        size = abs(float(steps[0, a])) if steps.size else 0.0
        if size < 1.0:
            current = max(2.5, current - 0.5)  # too fast to carry the plate: lower the current
            continue
        n = int(min(200, max(0, round((abs(pos[a] - home[a]) - scan.recentre_um / 4) / size))))
        if n:
            _, pos = _play(controller, _steps_doc(axis, [(direction, current, n)], holding_a, scan))
    return pos


def _midpoints(rows: dict[float, list[StepRow]], scan: ScanPlan) -> list[float]:
    """Currents half-way between neighbours whose steps differ much (either direction)."""
    currents = sorted(rows)
    out = []
    for a, b in itertools.pairwise(currents):
        if b - a < 0.02:
            continue
        for ra, rb in zip(rows[a], rows[b], strict=True):
            big = max(ra.step_um, rb.step_um)
            if abs(ra.step_um - rb.step_um) > max(scan.refine_um, scan.refine_ratio * big):
                out.append(round((a + b) / 2, 4))
                break
    return out


def measure_step_table(
    controller: RigController, scan: ScanPlan, *, meta: dict[str, str], progress: Progress | None = None
) -> StepTable:
    """Scan ``scan`` on ``controller`` (open) and return the table, with ``meta`` as its provenance.

    Args:
        controller: An open controller whose runs report the plate's motion (the simulator).
        scan: What to measure.
        meta: Provenance of the table (source, rig, command).
        progress: Called with (points measured, points planned so far) after each point.

    Raises:
        PlanningError: the backend reports no plate motion, or a sequence did not complete.
        DaqctlError: as :meth:`RigController.run` (interlocks, DAQ).
    """
    limit = min(controller.rig.coil_limits(c.name).max_current_a for c in controller.rig.coils if c.channel)
    coarse = [c for c in scan.currents_a if 0 < c <= limit]
    state = _ScanState()
    total = len(scan.holdings_a) * len(scan.axes) * len(coarse)
    rows: list[StepRow] = []
    for holding in scan.holdings_a:
        for axis in scan.axes:
            curve: dict[float, list[StepRow]] = {}
            todo = coarse
            for level in range(scan.refine_levels + 1):
                for current in todo:
                    curve[current] = _measure_point(controller, scan, state, axis, holding, current)
                    state.done += 1
                    if progress is not None:
                        progress(state.done, total)
                if level == scan.refine_levels:
                    break
                todo = _midpoints(curve, scan)
                total += len(todo)
            for current in sorted(curve):
                rows.extend(curve[current])
    info = dict(meta)
    info.setdefault("created", dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    info["return_a"] = f"{scan.return_a:g}"
    info["pulse_ms"] = f"{scan.pulse_ms:g}"
    info["repeats"] = str(scan.repeat)
    table = StepTable(rows=tuple(rows), meta=info, return_a=scan.return_a, pulse_ms=scan.pulse_ms)
    # what is handed back is exactly what a reader of the CSV gets (rounding included)
    return parse_step_table(table.to_csv(), "measured table")


@dataclass
class _ScanState:
    home: np.ndarray | None = None
    done: int = 0


def _side_pulses(controller: RigController, axis: str, side: str, scan: ScanPlan) -> list[dict[str, object]]:
    """Raw pulses that put every MPM on ``side`` of the other axis, one MPM at a time (the plate stays,
    as in a return phase); none for an MPM already there."""
    other = "y" if axis == "x" else "x"
    at = 1 if other == "x" else 3  # the sign in a corner name such as "x-y+"
    out: list[dict[str, object]] = []
    for actuator, corner in controller.corners.items():
        if corner[at] != side:
            current = scan.return_a if side == "+" else -scan.return_a
            out.append({"type": "pulse", "coils": [f"{actuator}.{other}"], "current_a": current})
    return out


def _walls(controller: RigController, axis: str) -> list[str | None]:
    """The other axis's sides to measure on: both when its coils are wired, else "either" (``None``)."""
    other = "y" if axis == "x" else "x"
    wired = all(
        (c := controller.rig.coil_by_name.get(f"{a}.{other}")) is not None and c.channel is not None
        for a in controller.rig.actuator_ids
    )
    return ["-", "+"] if wired else [None]


def _measure_point(
    controller: RigController, scan: ScanPlan, state: _ScanState, axis: str, holding: float, current: float
) -> list[StepRow]:
    """On each wall of the other axis: ``repeat`` steps in + then in − at one current; one row per direction."""
    a = 0 if axis == "x" else 1
    out: list[StepRow] = []
    for wall in _walls(controller, axis):
        doc = _steps_doc(axis, [("+", current, scan.repeat), ("-", current, scan.repeat)], holding, scan)
        if wall is not None:
            pulses = _side_pulses(controller, axis, wall, scan)
            doc["items"] = [*pulses, *doc["items"]]  # type: ignore[misc]  # a list of items
        steps, pos = _play(controller, doc)
        if state.home is None:
            state.home = pos - steps.sum(axis=0)
        for k, d in enumerate("+-"):
            chunk = steps[k * scan.repeat : (k + 1) * scan.repeat]
            along = chunk[:, a] * (1.0 if d == "+" else -1.0)
            cross = chunk[:, 1 - a]
            out.append(
                StepRow(
                    axis=axis,  # type: ignore[arg-type]  # "x" | "y"
                    direction=d,  # type: ignore[arg-type]  # "+" | "-"
                    holding_a=holding,
                    driving_a=current,
                    step_um=round(max(0.0, float(along.mean())), 3),
                    spread_um=round(float(along.std()), 3),
                    cross_um=round(float(cross.mean()), 3),
                    cross_spread_um=round(float(cross.std()), 3),
                    n=int(chunk.shape[0]),
                    side=wall,  # type: ignore[arg-type]  # "-" | "+" | None
                )
            )
        if np.max(np.abs(pos - state.home)) > scan.recentre_um:
            _recentre(controller, pos, state.home, holding, scan)
    return out
