"""Event ids that survive restarts, a Last-Event-ID that must be one, tokens long enough, keys per principal."""

from __future__ import annotations

import json
import time

import httpx
import pytest

from daqctl.client import Event, _parse_sse
from tests.integration.conftest import TOKENS, LiveServer, ServerFactory, step_sequence


def events_after(srv: LiveServer, last_id: int | None) -> list[Event]:
    """The events the service replays after ``last_id`` (read until a keep-alive after them; at most 10 s)."""
    out: list[Event] = []
    headers = {**srv.headers("viewer"), **({"Last-Event-ID": str(last_id)} if last_id is not None else {})}
    deadline = time.monotonic() + 10.0
    with httpx.Client(base_url=srv.url, timeout=10) as h, h.stream("GET", "/api/v1/events", headers=headers) as r:
        assert r.status_code == 200
        for ev in _parse_sse(r.iter_lines()):
            if (ev.kind == "" and (out or last_id is None)) or time.monotonic() > deadline:
                break
            if ev.kind:
                out.append(ev)
    return out


@pytest.mark.timeout(120)
def test_event_ids_go_on_across_a_restart_and_a_kill_9(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=10.0)
    with srv.client() as c:
        c.estop("before the restart")
        c.reset()
    before = events_after(srv, 0)
    assert before and all(e.id is not None for e in before)
    last = max(e.id for e in before if e.id is not None)

    srv.restart()  # SIGTERM, then start on the same state directory
    with srv.client() as c:
        c.estop("after the restart")
    # A client that saw `last` before the restart is given what happened since, nothing skipped.
    after = events_after(srv, last)
    assert [e.data.get("reason") for e in after if e.kind == "estop"] == ["after the restart"]
    assert all(e.id is not None and e.id > last for e in after)
    last = max(e.id for e in after if e.id is not None)

    srv.kill9()
    srv.start()
    with srv.client() as c:
        c.reset()
    again = events_after(srv, last)
    assert "estop_reset" in [e.kind for e in again]  # (after the warm-up's outputs events)
    assert all(e.id is not None and e.id > last for e in again)


@pytest.mark.parametrize("value", ["¹", "١٢", "abc", "-1", "+7", "1.5", "9" * 20, "0x10"])
def test_a_last_event_id_that_is_not_an_event_id_is_a_400(server: LiveServer, value: str) -> None:
    # as bytes: "¹" (a digit to str.isdigit, not to int) goes on the wire as its Latin-1 byte
    raw = value.encode("latin-1") if value.isascii() or value == "¹" else value.encode("utf-8")
    headers = {**server.headers("viewer"), "Last-Event-ID": raw}
    with httpx.Client(base_url=server.url, timeout=10) as h, h.stream("GET", "/api/v1/events", headers=headers) as r:
        assert r.status_code == 400  # before any stream starts
        r.read()
        assert r.json()["error"]["code"] == "request.last_event_id"


def test_a_last_event_id_that_is_one_replays(server: LiveServer) -> None:
    with server.client() as c:
        c.estop("replayed")
        c.reset()
    events = events_after(server, 0)
    estop = next(e for e in events if e.kind == "estop" and e.data.get("reason") == "replayed")
    assert estop.id is not None
    assert [e.kind for e in events_after(server, estop.id - 1)][:2] == ["estop", "estop_reset"]


@pytest.mark.parametrize("token", ["short", "fifteen-chars-x"])
def test_a_short_api_token_is_refused_at_start(start_server: ServerFactory, token: str) -> None:
    with pytest.raises(RuntimeError, match="server exited with 2") as e:
        start_server(api_token=token, tokens="[]")
    assert "at least 16 characters" in str(e.value)


def test_a_16_character_api_token_serves(start_server: ServerFactory) -> None:
    srv = start_server(api_token="sixteen-chars-ok", tokens="[]")
    with httpx.Client(base_url=srv.url, timeout=10) as h:
        assert h.get("/api/v1/status", headers={"Authorization": "Bearer sixteen-chars-ok"}).status_code == 200


def test_idempotency_keys_are_per_principal(start_server: ServerFactory) -> None:
    tokens = [
        {"name": "alice", "role": "operator", "token": "alice-token-0123456789"},
        {"name": "bob", "role": "operator", "token": "bob-token-0123456789ab"},
        {"name": "viewer", "role": "viewer", "token": TOKENS["viewer"]},
    ]
    srv = start_server(sim_speed=20.0, tokens=json.dumps(tokens))

    def submit(token: str, doc: dict[str, object]) -> httpx.Response:
        with httpx.Client(base_url=srv.url, timeout=30) as h:
            return h.post(
                "/api/v1/jobs",
                json={"sequence": doc},
                headers={"Authorization": f"Bearer {token}", "Idempotency-Key": "run-1"},
            )

    a1 = submit(tokens[0]["token"], step_sequence(1))
    b1 = submit(tokens[1]["token"], step_sequence(2))  # the same key, another principal, another body
    assert a1.status_code == b1.status_code == 202, (a1.text, b1.text)
    assert a1.json()["id"] != b1.json()["id"]
    a2 = submit(tokens[0]["token"], step_sequence(1))
    assert a2.status_code == 202 and a2.json()["id"] == a1.json()["id"]
    assert a2.headers["Idempotent-Replayed"] == "true"
    a3 = submit(tokens[0]["token"], step_sequence(3))
    assert a3.status_code == 409 and a3.json()["error"]["code"] == "idempotency.conflict"
    with httpx.Client(base_url=srv.url, timeout=30, headers=srv.headers("viewer")) as h:
        jobs = h.get("/api/v1/jobs").json()["jobs"]
    assert sorted((j["submitted_by"], j["idempotency_key"]) for j in jobs) == [("alice", "run-1"), ("bob", "run-1")]
