"""The event bus's documented bounds: the replay history (1000 events) and a subscriber's backlog (1000)."""

from __future__ import annotations

from daqctl.service.events import EventBus


async def test_the_replay_history_keeps_the_last_1000_events_however_many_were_published() -> None:
    bus = EventBus()
    for i in range(25_000):  # a job every few seconds for a day: three events each
        bus.publish("job", {"id": f"j{i}", "state": "succeeded"})
    sub = bus.subscribe(last_event_id=0)
    replay = [sub.queue.get_nowait() for _ in range(sub.queue.qsize())]
    assert [e.id for e in replay] == list(range(24_001, 25_001))
    sub.close()
    assert bus.subscribers == 0


async def test_a_subscriber_that_stops_reading_is_dropped_at_its_backlog_bound() -> None:
    bus = EventBus(max_pending=1000)
    stalled = bus.subscribe()
    reading = bus.subscribe()
    for i in range(5000):
        bus.publish("job", {"id": f"j{i}"})
        while reading.queue.qsize():
            reading.queue.get_nowait()
    assert stalled.dropped and stalled.queue.qsize() == 1001  # 1000 events, then the end of its stream
    assert not reading.dropped and bus.subscribers == 1
