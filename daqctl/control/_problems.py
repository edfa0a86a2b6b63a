"""Every problem of a refused sequence at once: the rig's checks run over the items that read and compile.

A refusal that names one stage's problems at a time (the schema's, then the compiler's, then
the interlocks') makes a lab user fix, resubmit and learn the next one. See
docs/internals/control.md.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable

from daqctl.errors import DaqctlError, InterlockTripped, Problem, SequenceError
from daqctl.safety import CheckedSequence, Interlocks
from daqctl.sequences import AnyItem, Sequence, WaitItem, compile_sequence

#: The time of a problem in the sequence, as the interlocks say it ("… 0.25 s into the sequence, in item 4").
_SINCE_START = re.compile(r"\S+ s into the sequence, (in item \d+)")


def item_of(p: Problem) -> int | None:
    """The item index a problem names (``items[3].current_a`` → 3), if any."""
    loc = p.loc.removeprefix("sequence.")
    if not loc.startswith("items["):
        return None
    end = loc.find("]")
    return int(loc[6:end]) if loc[6:end].isdigit() else None


def items_of(problems: list[Problem]) -> set[int]:
    """The item indices the problems name."""
    return {i for p in problems if (i := item_of(p)) is not None}


def check_sequence(
    sequence: Sequence,
    *,
    interlocks: Interlocks,
    corners: dict[str, str],
    clock_s: Callable[[], float],
    validation_only: bool,
) -> CheckedSequence:
    """Compile against ``corners`` and check every interlock; a compile refusal names every problem at once.

    Raises:
        SequenceError: the compiler refused (with the problems of the items that compile, when
            some do); InterlockTripped, EStopLatched: the interlocks refused.
    """
    try:
        compiled = compile_sequence(interlocks.rig, sequence, corners)
    except SequenceError as e:
        # the items that compile are judged too, so the answer lists every problem at once
        bad = items_of(e.problems)
        if not bad or len(bad) == len(sequence.items):
            raise
        items: list[AnyItem | None] = [None if i in bad else it for i, it in enumerate(sequence.items)]
        raise every_problem(e, sequence, items, interlocks=interlocks, corners=corners, clock_s=clock_s) from None
    return interlocks.check(compiled, clock_s(), validation_only=validation_only)


def every_problem(
    error: DaqctlError,
    top: Sequence,
    items: list[AnyItem | None],
    *,
    interlocks: Interlocks,
    corners: dict[str, str],
    clock_s: Callable[[], float],
) -> DaqctlError:
    """``error`` with every problem the rig's checks find in the items that read and compile.

    Each item that is ``None`` (it does not read, or does not compile) is left out *in its
    place* (a one-sample wait, so every other item keeps its index), and the rest is compiled
    and checked (validation only: nothing is played, the refusal stands). Of what that finds,
    only what the left-out items cannot change is kept: what an item asks for alone (a
    current over a limit, a coil unknown, a pulse too long when no left-out item touches it),
    and the heat (I²t, duty) and corners before the first left-out item; the message says
    from which item the heat is judged once every item reads.

    Args:
        error: The refusal so far (schema or compile problems), kept first.
        top: The document's own fields (``pulse_ms``, ``settle_ms``, ``initial_corners``).
        items: Each item, ``None`` where it is left out.
        interlocks: The rig's interlocks, in the present thermal state.
        corners: The tracked corners the sequence starts from.
        clock_s: The device clock the interlocks judge the heat at.
    """
    left_out = {i for i, it in enumerate(items) if it is None}
    if not left_out or not error.problems or any(item_of(p) is None for p in error.problems):
        return error  # a problem outside the items (the body, the document's own fields): it stands alone
    problems = list(error.problems)
    first = min(left_out)
    found, left_out = _found_without(top, items, left_out, interlocks, corners, clock_s)
    problems += _kept(found, left_out, first, seen={(p.loc, p.message) for p in problems})
    message = (
        f"{error.message.split(' (')[0]} ({len(problems)} problem(s)); the coils' heat (I²t, duty) from item "
        f"{first + 1} on is judged once every item reads"
    )
    return type(error)(message, problems, code=error.code)


def _found_without(
    top: Sequence,
    items: list[AnyItem | None],
    left_out: set[int],
    interlocks: Interlocks,
    corners: dict[str, str],
    clock_s: Callable[[], float],
) -> tuple[list[Problem], set[int]]:
    """What compiling and checking the items finds, each left-out item a one-sample gap in its place.

    Returns:
        The problems found, and the items left out: ``left_out`` and those that did not compile
        either (left out too for a second and last attempt).
    """
    rig = interlocks.rig
    left_out = set(left_out)
    # A one-sample gap: a left-out item adds no current, so it can hide a problem, never make one.
    gap = WaitItem(type="wait", ms=1000.0 / rig.daq.sample_rate_hz)
    found: list[Problem] = []
    for _attempt in range(2):  # once more if some items do not compile either
        doc = top.model_copy(update={"items": [gap if i in left_out else it for i, it in enumerate(items)]})
        try:
            compiled = compile_sequence(rig, doc, corners)
        except SequenceError as e:
            found += e.problems
            more = items_of(e.problems) - left_out
            if not more or any(item_of(p) is None for p in e.problems):
                break
            left_out |= more
            continue
        try:
            interlocks.check(compiled, clock_s(), validation_only=True)
        except InterlockTripped as e:
            found += e.problems
        break
    return found, left_out


def _kept(found: list[Problem], left_out: set[int], first: int, *, seen: set[tuple[str, str]]) -> list[Problem]:
    """The problems found that the left-out items cannot change, each once (``seen`` grows)."""
    near = {j for i in left_out for j in (i - 1, i + 1)}
    kept: list[Problem] = []
    for p in found:
        i = item_of(p)
        if i is None or (p.loc, p.message) in seen:
            continue
        if p.kind in ("i2t", "duty", "corners") and i >= first:
            continue  # heat and corners after a left-out item depend on what it would have done
        if p.kind in ("width", "duty") and i in near:
            continue  # a pulse beside a left-out item may join (or be cut by) what it played
        seen.add((p.loc, p.message))
        if i > first:  # its time is shifted by the left-out items' own: the item alone is said
            p = dataclasses.replace(p, message=_SINCE_START.sub(r"\1", p.message))
        kept.append(p)
    return kept
