"""The scheduler's use of the check lanes: a body read and checked in a worker, its verdict brought back here.

The workers (:mod:`daqctl.service.checks`) check against a snapshot of the live controller;
what they find is raised here, and an interlock that tripped there is counted on the live
interlocks and announced, as one that trips here would be.
"""

from __future__ import annotations

import json
from typing import Any

from daqctl.control import RigController
from daqctl.errors import EStopLatched, InterlockTripped
from daqctl.models import SequenceSummary
from daqctl.sequences import Waveform
from daqctl.service._announcer import Announcer
from daqctl.service.checks import CheckLanes, Kind, Lane, Limits, Outcome, outcome_error, snapshot
from daqctl.service.models import ErrorInfo


class BodyChecks:
    """Reads and checks request bodies in the lanes' worker processes; nothing here plays.

    Args:
        lanes: The validation and submission lanes.
        controller: The live controller (its state is what a body is checked against).
        announcer: Where an interlock that tripped is announced.
        limits: The budget every body is held to.
    """

    def __init__(self, lanes: CheckLanes, controller: RigController, announcer: Announcer, limits: Limits) -> None:
        self.lanes = lanes
        self.controller = controller
        self.announcer = announcer
        self.limits = limits

    async def check(self, lane: Lane, kind: Kind, body: bytes, principal: str) -> Outcome:
        """``body`` read and checked in ``lane``'s worker from the present state (``principal``'s share of it)."""
        return await self.lanes.run(lane, principal, kind, body, snapshot(self.controller), self.limits)

    def raise_for(self, outcome: Outcome, *, source: str) -> None:
        """Raise the worker's error, if any; an interlock that tripped counts and is announced."""
        err = outcome_error(outcome)
        if err is None:
            return
        if outcome.tripped and isinstance(err, InterlockTripped) and not isinstance(err, EStopLatched):
            self.controller.interlocks.trips += 1  # the worker counted it on its copy
            self.announcer.interlock(source, None, ErrorInfo.from_error(err))
        raise err

    async def validate(self, body: bytes, principal: str) -> SequenceSummary:
        """The summary of a body checked in the validation lane, with the simulated MPMs' corners now."""
        outcome = await self.check("validate", "validate", body, principal)
        self.raise_for(outcome, source="validate")
        assert outcome.answer_json is not None
        summary = SequenceSummary.model_validate_json(outcome.answer_json)
        plant = self.controller.plant
        if plant is not None:  # the worker has no plant: where the simulated MPMs are now, from here
            summary = summary.model_copy(update={"simulated_corners": plant.corners()})
        return summary

    async def waveform(self, body: bytes, principal: str) -> Waveform:
        """Each coil's current over time, compiled in the validation lane."""
        outcome = await self.check("validate", "waveform", body, principal)
        self.raise_for(outcome, source="validate")
        assert outcome.answer_json is not None
        return Waveform.model_validate_json(outcome.answer_json)

    async def check_planned(self, sequence: dict[str, Any], principal: str) -> None:
        """A planned trajectory's sequence checked in the submission lane like any submitted one.

        Raises:
            SequenceError, InterlockTripped: it could never run as it is.
        """
        checked = await self.check("submit", "submit", json.dumps({"sequence": sequence}).encode(), principal)
        self.raise_for(checked, source="submit")
