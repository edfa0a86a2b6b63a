"""What the multi-object planner's parts share: an object as the search sees it, a step, an attempt."""

from __future__ import annotations

from dataclasses import dataclass, field

from daqctl.planner.geometry import Inflated
from daqctl.planner.trajectory import ObjectSpec

Point = tuple[float, float]


@dataclass
class PlanObject:
    """One object as the search sees it."""

    index: int
    spec: ObjectSpec
    obj: tuple[float, float]
    start: Point
    targets: list[Point]
    boundary: tuple[float, float, float, float]
    inflated: list[Inflated]
    #: Index in the document of ``targets[0]`` (a re-plan part-way).
    first_target: int = 0


@dataclass
class FineStep:
    """A planned step before the forward pass gives it its current and EDAs."""

    window: int
    axis: str
    direction: str
    kind: str
    target: int
    #: A correction's wanted length (µm); a grid step's is the grid's.
    length_um: float


@dataclass
class Found:
    """What one attempt found: per object, its fine steps and its time line."""

    algorithm: str
    order: list[int]
    steps: dict[int, list[FineStep]] = field(default_factory=dict)
    expanded: int = 0
