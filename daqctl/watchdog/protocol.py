"""The watchdog's line protocol: one JSON object per line each way, read strictly.

The driving process sends exactly one command a line (``arm``, ``arm_cards``, ``disarm`` or
``ping``; ``arm_cards`` arms it for every card of a rig of several at once); the
watchdog answers each in order, and says ``ready`` once when it can take commands. A line
it cannot read one way only (duplicate keys, an unknown field, two commands at once) is
answered with ``error`` and changes nothing.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from daqctl.errors import DaqctlError
from daqctl.jsonio import loads_strict


class TlsFiles(BaseModel):
    """PEM files of the gRPC link (as ``--grpc-ca``/``--grpc-cert``/``--grpc-key``)."""

    model_config = ConfigDict(extra="forbid")

    ca: str
    cert: str | None = None
    key: str | None = None


class Arm(BaseModel):
    """Who drives which card through which link: what the watchdog needs to zero it alone.

    Attributes:
        device: The card's device name (``Dev1``).
        owner: The owner id its sessions are named after (``daqctl Dev1 <owner> ao`` / ``zero``).
        grpc: ``host:port`` of the NI gRPC Device Server; ``None``: the local NI-DAQmx library.
        tls: The link's TLS files.
        channels: Every AO channel of the card (the zero covers them all).
        min_v: The AO range's low end (a local zero task needs it).
        max_v: The AO range's high end.
        lock_dir: The per-card lock directory (the card's state file lives there too).
        lock_key: The driver's lock key (``grpc HOST:PORT Dev1`` or ``local Dev1``).
        pid: The driving process (for the log).
        program: Who drives it (``daqctl serve``, ``daqctl run``), for the log.
    """

    model_config = ConfigDict(extra="forbid")

    device: str = Field(min_length=1)
    owner: str = Field(min_length=1)
    grpc: str | None = None
    tls: TlsFiles | None = None
    channels: list[str] = Field(min_length=1)
    min_v: float = -10.0
    max_v: float = 10.0
    lock_dir: str
    lock_key: str
    pid: int
    program: str = "daqctl"


class Command(BaseModel):
    """One line from the driving process: exactly one of ``arm``, ``arm_cards``, ``disarm``, ``ping``."""

    model_config = ConfigDict(extra="forbid")

    arm: Arm | None = None
    #: Every card of a rig of several, one arm each (one process drives them all: one death zeros them all).
    arm_cards: list[Arm] | None = Field(default=None, min_length=1)
    disarm: bool | None = None
    ping: int | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Command:
        given = [k for k in ("arm", "arm_cards", "disarm", "ping") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"a command line carries exactly one of arm, arm_cards, disarm, ping (got {given or 'none'})"
            )
        if self.arm_cards is not None:
            devices = [a.device for a in self.arm_cards]
            if len(set(devices)) != len(devices):
                raise ValueError(f"arm_cards names a card twice ({', '.join(devices)})")
        return self

    def arms(self) -> list[Arm]:
        """The cards an ``arm`` or ``arm_cards`` command arms for (empty for the others)."""
        if self.arm_cards is not None:
            return list(self.arm_cards)
        return [self.arm] if self.arm is not None else []


def read_command(line: bytes) -> Command:
    """The command on ``line``.

    Raises:
        DaqctlError: not one JSON object that is a command (``watchdog.protocol``), saying what and where.
    """
    try:
        return Command.model_validate(loads_strict(line, "watchdog command"))
    except ValidationError as e:
        where = "; ".join(f"{'.'.join(str(p) for p in err['loc']) or 'command'}: {err['msg']}" for err in e.errors())
        raise DaqctlError(f"watchdog command: {where}", code="watchdog.protocol") from None
    except DaqctlError as e:
        raise DaqctlError(f"{e}", code="watchdog.protocol") from None


def encode(message: dict[str, Any]) -> bytes:
    """One line of JSON."""
    return json.dumps(message, sort_keys=True, allow_nan=False).encode() + b"\n"


def read_reply(line: bytes) -> dict[str, Any]:
    """A line from the watchdog, as a dict (strictly read: it is input like any other).

    Raises:
        DaqctlError: not a JSON object (``watchdog.protocol``).
    """
    value = loads_strict(line, "watchdog reply")
    if not isinstance(value, dict):
        raise DaqctlError("watchdog reply: not a JSON object", code="watchdog.protocol")
    return value
