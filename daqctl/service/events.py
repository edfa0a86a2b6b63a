"""Live events for ``GET /events``: a fan-out of numbered events to every subscriber, on the event loop.

Bounded: a subscriber ``max_pending`` events behind is dropped (it reconnects with
``Last-Event-ID``), and a reconnecting client is replayed the last ``history`` events. Ids are
reserved in durable blocks, so they never repeat across restarts. Why:
docs/internals/service.md (Live events).
"""

from __future__ import annotations

import asyncio
import json
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from daqctl.service.errors import BadHeader

#: An event id as ``Last-Event-ID`` carries it: ASCII digits only (``"¹"`` is a digit to
#: ``str.isdigit`` and not to ``int``), at most 19 of them (a 64-bit id).
_EVENT_ID = re.compile(r"[0-9]{1,19}")


def parse_last_event_id(value: str | None) -> int | None:
    """The event id a reconnecting client last saw (``None``: none given, or empty as the SSE spec allows).

    Raises:
        BadHeader: anything but the decimal id of an event (400).
    """
    if value is None or value == "":
        return None
    if _EVENT_ID.fullmatch(value) is None:
        raise BadHeader(
            f"Last-Event-ID must be the decimal id of an event this service sent, not {value[:40]!r}",
            code="request.last_event_id",
        )
    return int(value)


@dataclass(frozen=True)
class Event:
    """One announced fact: ``kind`` is ``job``, ``estop``, ``estop_reset`` or ``interlock``."""

    id: int
    kind: str
    data: dict[str, Any]

    def sse(self) -> str:
        """The Server-Sent Events frame."""
        return f"id: {self.id}\nevent: {self.kind}\ndata: {json.dumps(self.data, separators=(',', ':'))}\n\n"


@dataclass(eq=False)  # hashed by identity: kept in a set
class Subscription:
    """One listener's queue; ``None`` in it means the stream ends (shutdown or overflow)."""

    queue: asyncio.Queue[Event | None]
    dropped: bool = False
    _bus: EventBus | None = field(default=None, repr=False)

    def close(self) -> None:
        """Stop listening."""
        if self._bus is not None:
            self._bus.unsubscribe(self)
            self._bus = None


class EventBus:
    """Numbered events to every subscriber; call :meth:`publish` from the event loop only.

    Args:
        history: Events kept for replay to a reconnecting client.
        max_pending: Events a subscriber may fall behind before it is dropped.
        first_id: The id of the first event (after the ids a previous run reserved).
        reserve: Makes "ids up to N are taken" durable; called before an id beyond the
            reserved block is used (``None``: ids restart with the process).
        block: How many ids one call of ``reserve`` covers.
    """

    def __init__(
        self,
        *,
        history: int = 1000,
        max_pending: int = 1000,
        first_id: int = 1,
        reserve: Callable[[int], None] | None = None,
        block: int = 10_000,
    ) -> None:
        self._next_id = first_id
        self._reserved = first_id - 1 if reserve is not None else None
        self._reserve = reserve
        self._block = block
        self._history: deque[Event] = deque(maxlen=history)
        self._subs: set[Subscription] = set()
        self._max_pending = max_pending
        self.closed = False

    def publish(self, kind: str, data: dict[str, Any]) -> Event:
        """Announce ``data`` to every subscriber (after the fact was committed)."""
        ev = Event(self._take_id(), kind, data)
        self._history.append(ev)
        for sub in list(self._subs):
            if sub.queue.qsize() >= self._max_pending:
                sub.dropped = True
                self._subs.discard(sub)
                sub.queue.put_nowait(None)
            else:
                sub.queue.put_nowait(ev)
        return ev

    def _take_id(self) -> int:
        event_id = self._next_id
        if self._reserve is not None and self._reserved is not None and event_id > self._reserved:
            self._reserve(event_id + self._block - 1)  # durable before the id is used
            self._reserved = event_id + self._block - 1
        self._next_id += 1
        return event_id

    def subscribe(self, last_event_id: int | None = None) -> Subscription:
        """A new subscription, primed with the events after ``last_event_id`` still in the history."""
        sub = Subscription(asyncio.Queue(), _bus=self)
        if self.closed:
            sub.queue.put_nowait(None)
            return sub
        if last_event_id is not None:
            for ev in self._history:
                if ev.id > last_event_id:
                    sub.queue.put_nowait(ev)
        self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Forget a subscription."""
        self._subs.discard(sub)

    def close(self) -> None:
        """End every stream (shutdown): uvicorn can only stop once they have ended."""
        self.closed = True
        for sub in list(self._subs):
            sub.queue.put_nowait(None)
        self._subs.clear()

    @property
    def last_id(self) -> int:
        """The id of the last event published (one less than the first if none yet)."""
        return self._next_id - 1

    @property
    def subscribers(self) -> int:
        """How many streams are open."""
        return len(self._subs)
