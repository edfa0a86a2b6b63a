"""The compile of planned steps to a core sequence document (re-exported as ``daqctl.planner.compile_steps``)."""

from __future__ import annotations

from daqctl.planner.models import PlannedStep
from daqctl.planner.table import StepTable
from daqctl.sequences import parse_sequence

#: The fields two steps share when they make one ``step`` item with a repeat.
_SAME_STEP = ("axis", "direction", "driving_a", "holding_a")


def compile_steps(
    steps: list[PlannedStep], table: StepTable, *, name: str | None = None, home: str | None = None
) -> dict[str, object] | None:
    """The core sequence document of ``steps``: one ``step`` item per run of equal steps, after a
    ``home`` item to ``home`` when given (the corners were unknown).

    Returns ``None`` when there is nothing to play. The document is validated as any sequence; the
    compiler and the interlocks then check it against the rig like any other.
    """
    if not steps and home is None:
        return None
    items: list[dict[str, object]] = []
    if home is not None:
        items.append({"type": "home", "corner": home, "return_a": table.return_a})
    for s in steps:
        item: dict[str, object] = {
            "type": "step",
            "axis": s.axis,
            "direction": s.direction,
            "driving_a": s.driving_a,
            "holding_a": s.holding_a,
            "return_a": s.return_a,
            "repeat": 1,
        }
        last = items[-1] if items else None
        if last is not None and last["type"] == "step" and all(last[f] == item[f] for f in _SAME_STEP):
            repeat = last["repeat"]
            assert isinstance(repeat, int)
            last["repeat"] = repeat + 1
        else:
            items.append(item)
    doc: dict[str, object] = {
        "name": (name or "trajectory")[:200],
        "pulse_ms": table.pulse_ms,
        "settle_ms": table.settle_ms,
        "items": items,
    }
    parse_sequence(doc, "the planned sequence")  # what we hand on is a valid sequence document
    return doc
