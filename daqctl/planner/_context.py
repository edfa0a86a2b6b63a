"""What the parts of one plan share: its context, built once per plan, and the steps they predict.

The leg search, the corrections and the assembly of the plan read the same step model,
reachable area, inflated obstacles, objective and integer move costs: one frozen object.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from daqctl.planner._grid import move_cost, move_costs, reposition_cost
from daqctl.planner.geometry import Inflated, Workspace
from daqctl.planner.inverse import StepChoice, StepModel

Point = tuple[float, float]


def add(p: Point, d: tuple[float, float]) -> Point:
    """``p`` moved by ``d``."""
    return (p[0] + d[0], p[1] + d[1])


@dataclass
class Step:
    """One predicted displacement step: its current, why it is there and where it takes the object."""

    choice: StepChoice
    kind: str
    target: int
    repositioned: int
    start: Point
    end: Point
    #: A grid step's node on the lattice (the predicted end differs by the straightness error).
    node: Point | None = None


@dataclass
class Leg:
    """The steps to one target, the grid node the search ended on and the states it expanded."""

    steps: list[Step] = field(default_factory=list)
    node: Point | None = None
    expanded: int = 0


@dataclass(frozen=True, eq=False)
class PlanContext:
    """What every leg of one plan is searched against.

    Attributes:
        model: The step model at the trajectory's holding current.
        workspace: The reachable area of the object's centre.
        inflated: The obstacles inflated by the object's footprint and the safety margin.
        objective: ``"energy"`` or ``"steps"``: what the search minimises.
        cost: The integer cost of each grid move (+x, -x, +y, -y) on each wall.
        reposition: The extra cost of each grid move that first repositions the MPMs.
    """

    model: StepModel
    workspace: Workspace
    inflated: list[Inflated]
    objective: str
    cost: np.ndarray
    reposition: np.ndarray

    @classmethod
    def build(cls, model: StepModel, workspace: Workspace, inflated: list[Inflated], objective: str) -> PlanContext:
        """The context with its move costs computed once."""
        cost, rep = move_costs(model, objective)
        return cls(model, workspace, inflated, objective, cost, rep)

    def grown(self, extra_um: float) -> PlanContext:
        """The same context, every inflated obstacle grown by ``extra_um`` (room for a drifting path)."""
        grown = [Inflated(o.index, o.obstacle, o.box_um, o.radius_um + extra_um) for o in self.inflated]
        return replace(self, inflated=grown)

    def segment_hits(self, p: Point, q: Point) -> str | None:
        """What the predicted move ``p → q`` runs into (an obstacle, the area's edge), ``None``: nothing."""
        for ob in self.inflated:
            if ob.segment_enters(p, q):
                return ob.describe()
        if not self.workspace.contains(q, tol_um=1.0):
            return "the edge of the reachable area"
        return None

    def step_energy_a2s(self, s: Step) -> float:
        """A step's energy, its repositionings included."""
        return self.model.step_energy_a2s(s.choice.driving_a) + s.repositioned * self.model.reposition_a2s

    def step_cost(self, s: Step) -> int:
        """A step's integer cost, as the search counts it."""
        e = self.model.step_energy_a2s(s.choice.driving_a)
        rep = s.repositioned * self.model.reposition_a2s
        return move_cost(e, self.objective) + reposition_cost(rep, self.objective)
