"""The forward pass of a plan of several objects: its windows in order, each step's current and EDAs, the compile.

Each step's current is chosen from the MPMs' corners as the windows before it leave them; each
object's predicted position adds the table's straightness error; the margin is checked again on
those positions, swept over every window; the windows compile to ``window`` items.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daqctl.errors import PlanningError, Problem
from daqctl.planner._assembly import inflated_models
from daqctl.planner._mapf import box_gap_um, box_of, hull
from daqctl.planner._multi_records import FineStep, Found, PlanObject, Point
from daqctl.planner._sides import HOME_CORNER
from daqctl.planner.inverse import StepChoice, StepModel
from daqctl.planner.multi_models import ObjectLeg, ObjectPlan, ObjectStep, PlanWindow, WindowEntry
from daqctl.planner.support import ArrayTops
from daqctl.rig import Rig
from daqctl.sequences import parse_sequence

Box = tuple[float, float, float, float]


@dataclass
class Forward:
    """What the forward pass made: the windows, the sequence's items, each object's tally and end."""

    windows: list[PlanWindow]
    items: list[dict[str, object]]
    tallies: dict[int, ObjectTally]
    ends: dict[int, Point]
    smallest_gap_um: float
    one_at_a_time_s: float
    home: str | None


class ForwardPass:
    """Plays a found plan forward, window by window (see the module docstring)."""

    def __init__(
        self, rig: Rig, tops: ArrayTops, model: StepModel, objs: list[PlanObject], found: Found, return_a: float
    ) -> None:
        self.rig = rig
        self.tops = tops
        self.model = model
        self.objs = objs
        self.found = found
        self.return_a = return_a
        self.pulse_s = (model.pulse_ms + model.settle_ms) / 1000.0

    def run(self, corners: dict[str, str]) -> Forward:
        """Every window in order, from the MPMs' ``corners`` (unknown ones: homed first)."""
        now = dict(corners)
        home = HOME_CORNER if any("?" in c for c in now.values()) else None
        if home is not None:
            now = {a: HOME_CORNER for a in now}
        by_window: dict[int, list[tuple[int, FineStep]]] = {}
        for k, steps in self.found.steps.items():
            for s in steps:
                by_window.setdefault(s.window, []).append((k, s))
        out = Forward(
            [],
            [],
            {o.index: ObjectTally(o) for o in self.objs},
            {o.index: o.start for o in self.objs},
            math.inf,
            0.0,
            home,
        )
        if home is not None:
            out.items.append({"type": "home", "corner": home, "return_a": self.return_a})
        for w in sorted(by_window):
            self._window(sorted(by_window[w], key=lambda e: e[0]), now, out)
        return out

    def _window(self, entries: list[tuple[int, FineStep]], now: dict[str, str], out: Forward) -> None:
        """One window: each moving object's step, the swept gaps, its item."""
        moves: list[dict[str, object]] = []
        sweeps: dict[int, Box] = {}
        longest = reps = 0
        index = len(out.windows)
        listed: list[WindowEntry] = []
        for k, s in entries:
            o = self.objs[k]
            move, rep, sweep = self._step(k, s, index, now, out)
            moves.append(move)
            longest = max(longest, len(move["actuators"]))  # type: ignore[arg-type]
            reps = max(reps, rep)
            out.one_at_a_time_s += (1 + len(move["actuators"]) + rep) * self.pulse_s  # type: ignore[arg-type]
            listed.append(WindowEntry(object=o.spec.name, step=len(out.tallies[k].steps) - 1))
            sweeps[k] = sweep
        for o in self.objs:
            sweeps.setdefault(o.index, box_of(out.ends[o.index], o.obj))
        for oa in self.objs:
            for ob in self.objs[oa.index + 1 :]:
                out.smallest_gap_um = min(out.smallest_gap_um, box_gap_um(sweeps[oa.index], sweeps[ob.index]))
        out.items.append({"type": "window", "moves": moves, "return_a": self.return_a})
        out.windows.append(PlanWindow(index=index, moves=listed, duration_s=(1 + longest + reps) * self.pulse_s))

    def _step(
        self, k: int, s: FineStep, index: int, now: dict[str, str], out: Forward
    ) -> tuple[dict[str, object], int, Box]:
        """One object's step in window ``index``: its move of the item, its repositionings, the box it sweeps."""
        o = self.objs[k]
        p = out.ends[k]
        driven_p = self.tops.driven(p, o.obj)
        wall = _wall(now, driven_p, s.axis)
        if s.kind == "correction":  # aim at the target from where the object is predicted to be
            s = _aimed(s, p, o.targets[s.target], self.found.steps[k])
        ch = _choice(self.model, s, wall)
        q = (p[0] + ch.expected_um[0], p[1] + ch.expected_um[1])
        if not self.tops.carried(q, o.obj):
            raise PlanningError(
                f"objects[{k}]: the predicted step to ({q[0]:.0f}, {q[1]:.0f}) µm leaves {o.spec.name!r} "
                "on fewer than 3 MPMs (the table's straightness error): move the target",
                [Problem(loc=f"objects[{k}].targets_um", message="a predicted step is not carried")],
                code="trajectory.unreachable",
            )
        driven = sorted(set(driven_p) | set(self.tops.driven(q, o.obj)), key=self.rig.actuator_ids.index)
        if len(out.tallies[k].steps) % 2:
            # every other step returns its MPMs in the reverse order: the friction each return
            # leaves on the plate turns it one way in one order and back in the other
            driven.reverse()
        from_side = "-" if s.direction == "+" else "+"
        ax = 1 if s.axis == "x" else 3
        rep = sum(1 for a in driven if now[a][ax] != from_side)
        for a in driven:
            now[a] = now[a][:ax] + from_side + now[a][ax + 1 :]
        out.tallies[k].add(
            ObjectStep(
                window=index,
                axis=s.axis,  # type: ignore[arg-type]
                direction=s.direction,  # type: ignore[arg-type]
                driving_a=ch.driving_a,
                holding_a=self.model.holding_a,
                return_a=self.model.return_a,
                expected_um=list(ch.expected_um),
                kind=s.kind,  # type: ignore[arg-type]
                target=s.target,
                actuators=driven,
                repositioned=rep,
            ),
            q,
        )
        out.ends[k] = q
        move: dict[str, object] = {
            "actuators": driven,
            "axis": s.axis,
            "direction": s.direction,
            "driving_a": ch.driving_a,
            "holding_a": self.model.holding_a,
        }
        return move, rep, hull(box_of(p, o.obj), box_of(q, o.obj))


def compiled(name: str | None, model: StepModel, items: list[dict[str, object]]) -> dict[str, object] | None:
    """The core sequence document of the windows' items (validated as any sequence), ``None`` when empty."""
    if not items:
        return None
    doc: dict[str, object] = {
        "name": (name or "objects")[:200],
        "pulse_ms": model.pulse_ms,
        "settle_ms": model.settle_ms,
        "items": items,
    }
    parse_sequence(doc, "the planned sequence")
    return doc


class ObjectTally:
    """One object's steps and predicted positions as the forward pass makes them."""

    def __init__(self, o: PlanObject) -> None:
        self.o = o
        self.steps: list[ObjectStep] = []
        self.predicted: list[Point] = [o.start]

    def add(self, step: ObjectStep, end: Point) -> None:
        self.steps.append(step)
        self.predicted.append(end)

    def model(self, end: Point) -> ObjectPlan:
        o = self.o
        legs: list[ObjectLeg] = []
        for k, target in enumerate(o.targets):
            idx = [n for n, s in enumerate(self.steps) if s.target == k]
            first = idx[0] if idx else (legs[-1].first_step + legs[-1].step_count if legs else 0)
            reached = (
                self.predicted[idx[-1] + 1] if idx else (self.predicted[first] if first < len(self.predicted) else end)
            )
            legs.append(
                ObjectLeg(
                    target=k,
                    target_um=list(target),
                    first_step=first,
                    step_count=len(idx),
                    predicted_end_um=list(reached),
                    residual_um=[target[0] - reached[0], target[1] - reached[1]],
                )
            )
        last = o.targets[-1] if o.targets else end
        return ObjectPlan(
            name=o.spec.name,
            object_um=list(o.obj),
            start_um=list(o.start),
            first_target=o.first_target,
            targets_um=[list(t) for t in o.targets],
            boundary_um=list(o.boundary),
            inflated_obstacles=inflated_models(o.inflated),
            steps=self.steps,
            predicted_um=[list(p) for p in self.predicted],
            legs=legs,
            step_count=len(self.steps),
            predicted_final_error_um=[last[0] - end[0], last[1] - end[1]],
        )


def _wall(corners: dict[str, str], driven: list[str], axis: str) -> str:
    """The side of the other axis most of the driven MPMs rest on (which of the table's curves applies)."""
    k = 3 if axis == "x" else 1
    minus = sum(1 for a in driven if corners[a][k] == "-")
    return "-" if minus * 2 >= len(driven) else "+"


def _choice(model: StepModel, s: FineStep, wall: str) -> StepChoice:
    """The step's current on ``wall``: the grid step there, or the correction of its length."""
    if s.kind == "grid":
        return model.grid_steps[(s.axis, s.direction, wall)]
    ch = model.choice(s.axis, s.direction, s.length_um, wall) or model.choice(s.axis, s.direction, s.length_um, "-")
    if ch is None:  # aimed out of the table's range: the length planned
        lo, hi = model.correction_range_um(s.axis, s.direction, "-")
        ch = model.choice(s.axis, s.direction, min(max(s.length_um, lo), hi), "-")
    assert ch is not None  # within the range found when planned
    return ch


def _aimed(s: FineStep, p: Point, target: Point, steps: list[FineStep]) -> FineStep:
    """A correction step's length made good for the path's drift: what is left to the target along its
    axis from ``p``, less the leg's later corrections along that axis (as planned)."""
    a = 0 if s.axis == "x" else 1
    later = [q for q in steps if q.kind == "correction" and q.target == s.target and q.axis == s.axis]
    rest = sum((q.length_um if q.direction == "+" else -q.length_um) for q in later if q.window > s.window)
    want = target[a] - p[a] - rest
    if (want > 0) != (s.direction == "+") or abs(want) < 1e-9:
        return s
    return FineStep(s.window, s.axis, s.direction, s.kind, s.target, abs(want))
