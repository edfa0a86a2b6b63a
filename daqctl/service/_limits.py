"""What the scheduler accepts (its limits and waits) and what it counts, shared by its collaborators."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SchedulerLimits:
    """What the scheduler accepts."""

    max_queue: int = 1000
    max_sequence_s: float = 3600.0
    max_segments: int = 1_000_000
    cancel_wait_s: float = 5.0
    stop_wait_s: float = 10.0
    #: Longest an e-stop (or a reset) waits for the abort and 0 V write before it answers
    #: with the outputs ``unknown`` (the zero goes on, and an ``outputs`` event follows it).
    estop_zero_wait_s: float = 0.5


@dataclass
class SchedulerStats:
    """Counters for ``/metrics`` (the service adds them to the controller's own; e-stops: ``Scheduler.latch.count``)."""

    submitted: int = 0
    runtime_interlock_trips: int = 0
