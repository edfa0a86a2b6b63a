"""One error root for daqctl, with a stable code and structured detail.

Every error a user can see derives from :class:`DaqctlError`, so the CLI and the
REST API translate errors in one place each, and no driver or transport
exception leaks past its boundary: errors are named from the domain and translated at the edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Problem:
    """One located problem: where it is (``loc``), what is wrong, and the limit broken."""

    loc: str
    message: str
    value: Any = None
    limit: Any = None
    #: What was judged (``"i2t"``, ``"duty"``, ``"width"``, ``"current"``, ``"range"``, ``"corners"``;
    #: ``None``: the item alone): which problems stay true when other items are left out (the
    #: controller's :meth:`~daqctl.control.controller.RigController.every_problem`). Not part of the answer.
    kind: str | None = field(default=None, compare=False)

    def __str__(self) -> str:
        return f"{self.loc}: {self.message}" if self.loc else self.message

    def as_dict(self) -> dict[str, Any]:
        """Return a JSON-ready mapping (used by the CLI's ``--json`` and the API)."""
        out: dict[str, Any] = {"loc": self.loc, "message": self.message}
        if self.value is not None:
            out["value"] = self.value
        if self.limit is not None:
            out["limit"] = self.limit
        return out


@dataclass
class DaqctlError(Exception):
    """Root of every daqctl error.

    Attributes:
        message: One line a lab user can act on.
        problems: Every located problem, when there are several (config, sequence,
            interlocks report all of them at once rather than the first).
        code: A stable machine-readable code, e.g. ``"interlock.i2t"``.
    """

    message: str
    problems: list[Problem] = field(default_factory=list)
    code: str = "daqctl"

    def __post_init__(self) -> None:
        super().__init__(self.message)

    def __str__(self) -> str:
        if not self.problems:
            return self.message
        return self.message + "\n" + "\n".join(f"  {p}" for p in self.problems)

    def lines(self) -> list[str]:
        """One line per problem (or the message alone): what the CLI prints."""
        return [str(p) for p in self.problems] or [self.message]


class ConfigError(DaqctlError):
    """The rig file (or service config) is invalid; problems carry the key path."""


class SequenceError(DaqctlError):
    """The sequence document is invalid or cannot be compiled on this rig."""


class JsonInputError(SequenceError):
    """JSON input that cannot be read one way only: malformed, a duplicate key, NaN/Infinity.

    A :class:`SequenceError` (the CLI exits 2 on it), kept apart so the service answers 400
    (the body cannot be read) rather than 422 (read, but invalid).
    """


class InterlockTripped(DaqctlError):
    """A safety limit would be (or was) exceeded; nothing was played past it."""


class EStopLatched(InterlockTripped):
    """The emergency stop is latched: every sequence is refused until reset."""


@dataclass
class DaqError(DaqctlError):
    """The DAQ backend failed. ``daqmx_code`` keeps NI-DAQmx's own error code, if any."""

    daqmx_code: int | None = None
    channel: str | None = None


class DeviceLost(DaqError):
    """The device (or the connection to it) disappeared."""


class DaqTimeout(DaqError):
    """A generation did not finish in the time its length allows."""


class ConverterFault(DaqError):
    """A V→A converter reported a fault (over-temperature, open load, …)."""


class OutputsUnknown(DaqError):
    """The outputs are not confirmed at 0 V (a zero failed or has not returned): the e-stop stays latched."""


class PlanningError(DaqctlError):
    """The trajectory planner could not find a path; detail keeps the geometry."""

    def within(self, prefix: str) -> PlanningError:
        """The same error with every problem located inside ``prefix`` (``trajectory.targets_um[1]``)."""
        problems = [
            Problem(f"{prefix}.{p.loc}" if p.loc else prefix, p.message, p.value, p.limit) for p in self.problems
        ]
        return type(self)(self.message, problems, code=self.code)
