"""The event bus: numbered events to every subscriber, the replay a reconnecting client gets, ids across restarts.

Its two size bounds (history, backlog) are in ``test_event_bounds.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from daqctl.service.errors import BadHeader
from daqctl.service.events import Event, EventBus, Subscription, parse_last_event_id
from daqctl.service.journal import JOURNAL_FILE, Journal


def received(sub: Subscription) -> list[Event | None]:
    out: list[Event | None] = []
    while sub.queue.qsize():
        out.append(sub.queue.get_nowait())
    return out


async def test_every_subscriber_gets_every_event_in_order_with_increasing_ids() -> None:
    bus = EventBus(first_id=41)
    a, b = bus.subscribe(), bus.subscribe()
    sent = [bus.publish("job", {"id": f"j{k}", "state": "queued"}) for k in range(5)]
    assert [e.id for e in sent] == [41, 42, 43, 44, 45] and bus.last_id == 45
    assert received(a) == sent and received(b) == sent
    assert bus.subscribers == 2


async def test_a_reconnecting_client_is_replayed_only_what_it_missed() -> None:
    bus = EventBus(history=10)
    sent = [bus.publish("job", {"n": k}) for k in range(30)]
    assert received(bus.subscribe(last_event_id=25)) == sent[25:]  # ids 26..30
    assert received(bus.subscribe(last_event_id=30)) == []  # it saw the last one
    # Older than the history holds: what is left of it, from its start, with no gap inside.
    assert [e.id if e else None for e in received(bus.subscribe(last_event_id=3))] == list(range(21, 31))
    assert received(bus.subscribe()) == []  # a new client: live events only


async def test_a_dropped_subscriber_gets_the_end_of_its_stream_and_nothing_after() -> None:
    bus = EventBus(max_pending=3)
    slow = bus.subscribe()
    for k in range(4):
        bus.publish("job", {"n": k})
    assert slow.dropped and bus.subscribers == 0
    bus.publish("job", {"n": "later"})
    got = received(slow)
    assert [e.id if e else None for e in got] == [1, 2, 3, None]


async def test_close_ends_every_stream_and_a_later_subscriber_at_once() -> None:
    bus = EventBus()
    subs = [bus.subscribe() for _ in range(3)]
    bus.publish("estop", {"latched": True})
    bus.close()
    assert bus.closed and bus.subscribers == 0
    for sub in subs:
        assert [e.kind if e else None for e in received(sub)] == ["estop", None]
    assert received(bus.subscribe(last_event_id=0)) == [None]  # no replay after shutdown


async def test_a_subscription_closed_hears_no_more() -> None:
    bus = EventBus()
    sub = bus.subscribe()
    sub.close()
    sub.close()  # twice is harmless
    bus.publish("job", {"n": 1})
    assert received(sub) == [] and bus.subscribers == 0


def test_the_sse_frame_carries_id_kind_and_compact_json() -> None:
    ev = Event(7, "job", {"id": "j1", "state": "running", "note": "µ"})
    assert ev.sse() == 'id: 7\nevent: job\ndata: {"id":"j1","state":"running","note":"\\u00b5"}\n\n'


async def test_ids_are_reserved_in_blocks_and_never_repeat_across_restarts(tmp_path: Path) -> None:
    journal = Journal(tmp_path / JOURNAL_FILE)
    try:
        reserved: list[int] = []

        def reserve(up_to: int) -> None:
            journal.reserve_event_ids(up_to)
            reserved.append(up_to)

        bus = EventBus(first_id=journal.event_ids_reserved() + 1, reserve=reserve, block=10)
        ids = [bus.publish("job", {"n": k}).id for k in range(25)]
        assert ids == list(range(1, 26))
        assert reserved == [10, 20, 30]  # each block durable before its first id was used
        # A restart (clean or not) starts after everything the last run reserved.
        again = EventBus(first_id=journal.event_ids_reserved() + 1, reserve=journal.reserve_event_ids, block=10)
        assert again.publish("job", {"n": "after"}).id == 31
        assert journal.event_ids_reserved() == 40
    finally:
        journal.close()


async def test_a_reserve_that_fails_uses_no_id() -> None:
    def full_disk(up_to: int) -> None:
        raise OSError("disk full")

    bus = EventBus(reserve=full_disk, block=10)
    sub = bus.subscribe()
    with pytest.raises(OSError, match="disk full"):
        bus.publish("job", {"n": 1})
    assert bus.last_id == 0 and received(sub) == []


@pytest.mark.parametrize(
    ("header", "expected"), [(None, None), ("", None), ("0", 0), ("42", 42), ("9" * 19, int("9" * 19))]
)
def test_last_event_id_is_a_decimal_id_or_nothing(header: str | None, expected: int | None) -> None:
    assert parse_last_event_id(header) == expected


@pytest.mark.parametrize("header", ["-1", "+1", " 1", "1 ", "1e3", "0x10", "¹", "١", "9" * 20, "abc"])
def test_anything_else_as_last_event_id_is_a_bad_header(header: str) -> None:
    with pytest.raises(BadHeader) as e:
        parse_last_event_id(header)
    assert e.value.code == "request.last_event_id"
