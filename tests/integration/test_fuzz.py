"""Property-based fuzzing of the live API from its own OpenAPI schema (schemathesis on Hypothesis).

Two properties:

* no request, valid or not, gets a 5xx, and every answer conforms to the schema
  (status code, content type, body);
* no invalid input ever plays a sample. Checked twice: with the e-stop latched
  every operation but reset is fuzzed, valid and invalid, and nothing may play
  at all; with the e-stop clear, only invalid bodies are sent to the two
  operations that take a sequence, and none may be accepted or play.

The event stream (endless) is left to the other tests. The server's
``max_sequence_s`` is lowered so that the valid sequences Hypothesis invents
stay cheap to compile.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.core.parameters import ParameterLocation
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

from tests.integration.conftest import TOKENS, LiveServer, ServerFactory

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
PER_OPERATION = settings(
    max_examples=60, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck)
)
FUZZ = settings(
    max_examples=300, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck)
)


def _schema(srv: LiveServer) -> Any:
    return schemathesis.openapi.from_url(f"{srv.url}/openapi.json", headers=srv.headers("operator"), timeout=10)


def _snapshot(h: httpx.Client) -> tuple[int, int, bool]:
    st_ = h.get("/api/v1/status").json()
    total = h.get("/api/v1/jobs", params={"limit": 1}).json()["total"]
    return st_["pulses_played"], total, all(v == 0.0 for v in st_["outputs_v"].values())


@pytest.mark.timeout(240)
def test_fuzz_every_operation_with_the_estop_latched(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=20.0, max_sequence_s="20", max_segments="20000")
    with srv.http() as h:
        assert h.post("/api/v1/estop", json={"reason": "fuzzing"}).status_code == 200
        schema = _schema(srv).exclude(path_regex=r"/(events|estop/reset)$")
        role = st.sampled_from(["operator", "operator", "viewer"])
        seen: set[tuple[str, int]] = set()
        operations = [result.ok() for result in schema.get_all_operations()]
        assert len(operations) >= 8

        for operation in operations:  # each operation on its own, so none is left unsampled
            strategy = st.one_of(
                operation.as_strategy(generation_mode=GenerationMode.POSITIVE),
                operation.as_strategy(generation_mode=GenerationMode.NEGATIVE),
            )

            @PER_OPERATION
            @given(case=strategy, who=role)
            def fuzz(case: Any, who: str) -> None:
                _, jobs_before, _ = _snapshot(h)
                headers = {"Authorization": f"Bearer {TOKENS[who]}"}
                response = case.call(base_url=srv.url, headers=headers, timeout=30)
                case.validate_response(response, checks=CHECKS, headers=headers)
                seen.add((case.operation.label, response.status_code))
                played, jobs_after, zero = _snapshot(h)
                assert played == 0 and zero, f"{case.operation.label} played something"
                if response.status_code >= 400:
                    assert jobs_after == jobs_before, f"a rejected {case.operation.label} left a job"

            fuzz()
        assert h.get("/api/v1/status").json()["estop_latched"]
    labels = {label for label, _ in seen}
    assert {op.label for op in operations} == labels
    assert ("POST /api/v1/jobs", 202) in seen  # valid jobs were accepted (and held by the latch)


@pytest.mark.timeout(240)
def test_fuzz_invalid_sequences_never_play(start_server: ServerFactory) -> None:
    srv = start_server(sim_speed=20.0, max_sequence_s="20", max_segments="20000")
    schema = _schema(srv).include(path_regex=r"/(jobs|sequences/validate)$", method="POST")
    statuses: set[int] = set()
    sent: list[int] = []
    with srv.http() as h:

        @FUZZ
        @given(case=schema.as_strategy(generation_mode=GenerationMode.NEGATIVE))
        def fuzz(case: Any) -> None:
            # Only cases whose *body* breaks the schema (a mutated header or token is not the point here).
            assume(case.meta is not None and case.meta.is_negative_at(ParameterLocation.BODY))
            headers = srv.headers("operator")
            response = case.call(base_url=srv.url, headers=headers, timeout=30)
            case.validate_response(response, checks=[*CHECKS, negative_data_rejection], headers=headers)
            statuses.add(response.status_code)
            sent.append(response.status_code)
            played, jobs, zero = _snapshot(h)
            assert (played, jobs, zero) == (0, 0, True), f"invalid input reached the queue: {case.body!r}"

        fuzz()
    assert len(sent) >= 100, f"only {len(sent)} invalid bodies were sent"
    assert statuses and all(400 <= s < 500 for s in statuses)
