"""Prometheus keeps every label set it has seen for ever: the request metric's labels take bounded values."""

from __future__ import annotations

from api.metrics import Metrics


def _series(m: Metrics) -> set[tuple[str, str, str]]:
    out = set()
    for family in m.registry.collect():
        if family.name == "daqctl_http_request_duration_seconds":
            for s in family.samples:
                if s.name.endswith("_count"):
                    out.add((s.labels["method"], s.labels["route"], s.labels["status"]))
    return out


def test_a_client_inventing_methods_and_statuses_adds_no_series() -> None:
    m = Metrics()
    for i in range(500):  # any token is a method on the wire; uvicorn hands it over as it came
        m.observe_request(f"M{i}", "unmatched", 405, 0.001)
        m.observe_request("GET", "/api/v1/jobs/{job_id}", 600 + i, 0.001)
    m.observe_request("GET", "/api/v1/jobs/{job_id}", 200, 0.001)
    assert _series(m) == {
        ("OTHER", "unmatched", "405"),
        ("GET", "/api/v1/jobs/{job_id}", "other"),
        ("GET", "/api/v1/jobs/{job_id}", "200"),
    }
