"""Live events for ``GET /events``: a fan-out of numbered events to every subscriber, on the event loop.

Why bounded queues and a replay ring: a browser tab left open on a slow link
must not make the service grow without bound (a subscriber that falls
``max_pending`` events behind is dropped and reconnects with ``Last-Event-ID``),
and a client that reconnects gets what it missed from the last ``history``
events instead of a gap.
"""

from __future__ import annotations

import asyncio
import itertools
import json
from collections import deque
from dataclasses import dataclass, field
from typing import Any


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
    """

    def __init__(self, *, history: int = 1000, max_pending: int = 1000) -> None:
        self._ids = itertools.count(1)
        self._history: deque[Event] = deque(maxlen=history)
        self._subs: set[Subscription] = set()
        self._max_pending = max_pending
        self.closed = False

    def publish(self, kind: str, data: dict[str, Any]) -> Event:
        """Announce ``data`` to every subscriber (after the fact was committed)."""
        ev = Event(next(self._ids), kind, data)
        self._history.append(ev)
        for sub in list(self._subs):
            if sub.queue.qsize() >= self._max_pending:
                sub.dropped = True
                self._subs.discard(sub)
                sub.queue.put_nowait(None)
            else:
                sub.queue.put_nowait(ev)
        return ev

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
    def subscribers(self) -> int:
        """How many streams are open."""
        return len(self._subs)
