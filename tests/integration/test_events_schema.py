"""The event stream matches its own documented schema (schemathesis reads and checks every event).

The server ends each stream after ``sse_max_stream_s`` (2 s here), so schemathesis gets a whole
response: one event of every kind is replayed to it with ``Last-Event-ID: 0``, and ``status_ms``
adds the status snapshots.
"""

from __future__ import annotations

import json
from typing import Any

import httpx
import schemathesis

from tests.integration.conftest import LiveServer, ServerFactory, step_sequence, wait_until
from tests.integration.test_fuzz import CHECKS


def _schema(srv: LiveServer) -> Any:
    return schemathesis.openapi.from_url(f"{srv.url}/openapi.json", headers=srv.headers("operator"), timeout=10)


def _one_event_of_each_kind(srv: LiveServer, h: httpx.Client) -> None:
    with srv.client() as c:
        job = c.submit(step_sequence(1))
        c.wait(job.id, timeout=60)
    over = {"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 500}]}  # over max_pulse_ms
    assert h.post("/api/v1/sequences/validate", json={"sequence": over}).status_code == 422
    assert h.post("/api/v1/estop", json={"reason": "schema test"}).status_code == 200
    assert h.post("/api/v1/estop/reset").status_code == 200


def _kinds(text: str) -> set[str]:
    return {line.removeprefix("event: ") for line in text.splitlines() if line.startswith("event: ")}


def test_every_event_matches_the_documented_item_schema(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=20.0, sse_max_stream_s="2")
    with srv.http() as h:
        _one_event_of_each_kind(srv, h)
        wait_until(lambda: h.get("/api/v1/status").json()["running_job"] is None, 20, "the job to end")
        operation = _schema(srv)["/api/v1/events"]["GET"]
        case = operation.Case(headers={"Last-Event-ID": "0"}, query={"status_ms": 100})
        response = case.call(base_url=srv.url, headers=srv.headers("viewer"), timeout=30)
        assert response.status_code == 200
        assert response.headers["content-type"][0].startswith("text/event-stream")
        case.validate_response(response, checks=CHECKS, headers=srv.headers("viewer"))
    kinds = _kinds(response.text)
    assert {"job", "estop", "estop_reset", "interlock", "status"} <= kinds, kinds
    for block in response.text.split("\n\n"):
        lines = dict(line.split(": ", 1) for line in block.splitlines() if not line.startswith(":") and ": " in line)
        if lines.get("event") in ("job", "estop", "estop_reset", "interlock"):
            assert lines["id"].isdigit() and isinstance(json.loads(lines["data"]), dict)


def test_a_405_names_every_allowed_method(server: LiveServer) -> None:
    with server.http() as h:
        for method, path, allowed in [
            ("DELETE", "/api/v1/jobs", "GET, POST"),
            ("PUT", "/api/v1/estop", "POST"),
            ("POST", "/api/v1/events", "GET"),
            ("POST", "/", "GET"),
            ("DELETE", "/ui/app.js", "GET"),
            ("POST", "/openapi.json", "GET"),
        ]:
            r = h.request(method, path)
            assert r.status_code == 405, (method, path, r.status_code)
            assert r.headers.get("Allow") == allowed, (method, path, r.headers.get("Allow"))
            assert r.json()["error"]["code"] == "http.405"


def test_a_replay_is_sent_whole_even_when_the_stream_window_is_shorter(start_server: ServerFactory) -> None:
    # A 1 ms window ends long before nine replayed events and their status snapshot are written:
    # the replay must still be whole, or a reconnecting client would get the same gap forever.
    srv = start_server(sim_speed=20.0, sse_max_stream_s="0.001")
    with srv.http() as h:
        _one_event_of_each_kind(srv, h)
        wait_until(lambda: h.get("/api/v1/status").json()["running_job"] is None, 20, "the job to end")
        r = h.get("/api/v1/events", headers={"Last-Event-ID": "0"}, params={"status_ms": 100}, timeout=30)
    assert r.status_code == 200
    blocks = [dict(line.split(": ", 1) for line in b.splitlines() if ": " in b) for b in r.text.split("\n\n")]
    replayed = [(int(b["id"]), b["event"]) for b in blocks if "id" in b]
    ids = [i for i, _ in replayed]
    assert ids == list(range(1, len(ids) + 1)), replayed  # none missing, in order
    assert replayed[-1][1] == "estop_reset", replayed  # the last thing that happened made it
    assert {"job", "estop", "interlock", "outputs"} <= {k for _, k in replayed}, replayed
    assert sum(1 for b in blocks if b.get("event") == "status") == 1, r.text  # one snapshot, after the replay
