"""A cheap bound on what a sequence document asks of the compiler, checked before compiling.

Why: the document model allows 100 000 items each repeated 100 000 times and
waits of an hour; compiling such a document costs CPU and memory in proportion to
its segments (10^10 of them: hours and terabytes, even though the interlock scan
itself is now closed-form per segment), which a service must not spend on a typo
or a fuzzer. The bound is computed from the document alone,
in one pass over its items.
"""

from __future__ import annotations

from daqctl.errors import Problem
from daqctl.rig import Rig
from daqctl.sequences import HomeItem, PulseItem, RampItem, Sequence, StepItem, WaitItem, WindowItem
from daqctl.service.errors import SequenceTooLarge


def sequence_bounds(sequence: Sequence, n_actuators: int) -> tuple[float, int]:
    """A lower bound on the duration (s) and an upper bound on the segments of ``sequence``.

    A step repeat is at least one driving pulse plus one return pulse per MPM (unless
    ``skip_return``), each ``pulse_ms`` long; at most it also repositions every MPM, and
    each pulse may be followed by a settle segment.
    """
    pulse_ms = sequence.pulse_ms
    settle_ms = sequence.settle_ms
    settle_factor = 2 if settle_ms > 0 else 1
    duration_ms = 0.0
    segments = 1  # the trailing 0 V sample
    for item in sequence.items:
        if isinstance(item, StepItem):
            pulses_min = 1 + (0 if item.skip_return else n_actuators)
            pulses_max = 1 + 2 * n_actuators
            duration_ms += item.repeat * pulses_min * (pulse_ms + settle_ms)
            segments += item.repeat * pulses_max * settle_factor
        elif isinstance(item, PulseItem):
            duration_ms += item.width_ms if item.width_ms is not None else pulse_ms
            segments += 1
        elif isinstance(item, RampItem | WaitItem):
            duration_ms += item.ms
            segments += 1
        elif isinstance(item, WindowItem):  # a driving pulse and the longest move's returns; as many repositionings
            longest = max(len(m.actuators) for m in item.moves)
            duration_ms += (1 + longest) * (pulse_ms + settle_ms)
            segments += (1 + 2 * longest) * settle_factor
        elif isinstance(item, HomeItem):  # up to an x and a y pulse per MPM (an unwired axis has none)
            segments += 2 * n_actuators * settle_factor
    return duration_ms / 1000.0, segments


def check_budget(sequence: Sequence, rig: Rig, *, max_duration_s: float, max_segments: int) -> None:
    """Refuse a document that is certainly longer than ``max_duration_s`` or may exceed ``max_segments``.

    Raises:
        SequenceTooLarge: with the bound that was broken.
    """
    duration_s, segments = sequence_bounds(sequence, len(rig.actuator_ids))
    problems: list[Problem] = []
    if duration_s > max_duration_s:
        problems.append(
            Problem(
                loc="items",
                message=f"the sequence lasts at least {duration_s:.6g} s, longer than "
                f"this service accepts ({max_duration_s:g} s)",
                value=duration_s,
                limit=max_duration_s,
            )
        )
    if segments > max_segments:
        problems.append(
            Problem(
                loc="items",
                message=f"the sequence may expand to {segments} segments, more than "
                f"this service compiles ({max_segments})",
                value=segments,
                limit=max_segments,
            )
        )
    if problems:
        raise SequenceTooLarge(f"sequence too large ({len(problems)} problem(s))", problems, code="sequence.too_large")
