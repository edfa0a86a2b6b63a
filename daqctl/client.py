"""Python client of the daqctl control service, for lab scripts (on httpx).

Usage (why its results, errors and e-stop are what they are: docs/rest.md, "Python client"; docs/internals/client.md)::

    from daqctl.client import Client
    with Client("http://127.0.0.1:8000", token) as c:
        c.validate(doc)                      # SequenceSummary, or raises SequenceError / InterlockTripped
        print(c.wait(c.submit(doc).id, timeout=60).state)"""

from __future__ import annotations

import contextlib
import json
import os
import time
import uuid
from collections.abc import Generator, Iterator, Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import httpx

from daqctl.errors import (
    DaqctlError,
    DaqError,
    EStopLatched,
    InterlockTripped,
    OutputsUnknown,
    PlanningError,
    Problem,
    SequenceError,
)
from daqctl.models import SequenceSummary
from daqctl.planner.models import Plan
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.trajectory import MultiTrajectory, Trajectory
from daqctl.sequences import Sequence
from daqctl.service.models import (
    TERMINAL_STATES,
    EStopResult,
    Health,
    Job,
    JobAccepted,
    JobList,
    JobState,
    ServiceStatus,
)

__all__ = [
    "ApiError",
    "AuthError",
    "Client",
    "ConflictError",
    "EStopRefused",
    "Event",
    "InterlockRefused",
    "JobTimeout",
    "NotFoundError",
    "ResetRefused",
    "SequenceRejected",
    "ServiceUnreachable",
    "TrajectoryRejected",
]

API = "/api/v1"
#: How long :meth:`Client.estop` waits for the e-stop listener before the main port, s (connect, read).
ESTOP_LISTENER_TIMEOUT = httpx.Timeout(3.0, connect=1.0)


@dataclass
class ApiError(DaqctlError):
    """The service answered with an error; ``status_code`` is the HTTP status (0: no answer)."""

    status_code: int = 0


class AuthError(ApiError):
    """401 (no or wrong token) or 403 (the token's role may not do this)."""


class NotFoundError(ApiError):
    """404: no such job."""


class ConflictError(ApiError):
    """409: Idempotency-Key reused with another body, or the job already finished."""


class SequenceRejected(ApiError, SequenceError):
    """422: the sequence document is invalid, too large, or does not compile on this rig."""


class TrajectoryRejected(ApiError, PlanningError):
    """422: the trajectory cannot be planned (an unreachable target, named with what blocks it; no step table)."""


class InterlockRefused(ApiError, InterlockTripped):
    """422: an interlock (current, pulse width, I²t, duty) refuses the sequence."""


class EStopRefused(ApiError, EStopLatched):
    """409: the emergency stop is latched; reset it first."""


class ResetRefused(ApiError, OutputsUnknown):
    """409: the e-stop reset was refused: the outputs are not confirmed at 0 V (a zero failed)."""


class ServiceUnavailable(ApiError, DaqError):
    """503: the service is starting or stopping, or the DAQ failed."""


class ServiceUnreachable(ApiError):
    """No answer: connection refused, reset or timed out."""


class JobTimeout(ApiError):
    """:meth:`Client.wait` ran out of time before the job finished (the job goes on)."""


@dataclass(frozen=True)
class Event:
    """One Server-Sent Event: ``id``, ``kind`` (job, estop, estop_reset, interlock) and its JSON ``data``."""

    id: int | None
    kind: str
    data: dict[str, Any]


def _error_from(response: httpx.Response) -> ApiError:
    """The typed error of a non-2xx answer, with the server's message, code and problems."""
    status = response.status_code
    code, message, problems = f"http.{status}", f"HTTP {status}", []
    try:
        err = response.json()["error"]
        code, message = str(err["code"]), str(err["message"])
        problems = [
            Problem(
                loc=str(p.get("loc", "")), message=str(p.get("message", "")), value=p.get("value"), limit=p.get("limit")
            )
            for p in err.get("problems", [])
        ]
    except (ValueError, KeyError, TypeError):
        message = f"HTTP {status}: {response.text[:200]}"
    cls: type[ApiError] = ApiError
    if status in (401, 403):
        cls = AuthError
    elif status == 404:
        cls = NotFoundError
    elif status == 409 and code == "interlock.estop":
        cls = EStopRefused
    elif status == 409 and code == "estop.outputs_unknown":
        cls = ResetRefused
    elif status == 409:
        cls = ConflictError
    elif status == 422 and code.startswith("interlock."):
        cls = InterlockRefused
    elif status == 422 and code.startswith(("trajectory.", "step_table.")):
        cls = TrajectoryRejected
    elif status in (400, 413, 422):
        cls = SequenceRejected
    elif status == 503:
        cls = ServiceUnavailable
    return cls(message, problems, code=code, status_code=status)


def _trajectory(trajectory: Trajectory | MultiTrajectory | Mapping[str, Any] | None) -> dict[str, Any]:
    if isinstance(trajectory, Trajectory | MultiTrajectory):
        return trajectory.model_dump(mode="json", exclude_none=True)
    return dict(trajectory or {})


def _document(sequence: Sequence | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(sequence, Sequence):
        return sequence.model_dump(mode="json", exclude_none=True)
    return dict(sequence)


class Client:
    """A connection to one daqctl service.

    Args:
        url: The service, e.g. ``http://127.0.0.1:8000``.
        token: A bearer token (default: ``$DAQCTL_API_TOKEN``).
        timeout_s: Per-request timeout (connect, read).
        transport: An httpx transport (tests).
    """

    def __init__(
        self,
        url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        transport: httpx.BaseTransport | None = None,
        estop_url: str | None = None,
    ) -> None:
        token = token if token is not None else os.environ.get("DAQCTL_API_TOKEN")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.url = url.rstrip("/")
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s, transport=transport)
        #: Where :meth:`estop` goes first (``None``: not learnt yet; see :meth:`health`).
        self.estop_url = estop_url
        self._estop_http = httpx.Client(headers=headers, timeout=timeout_s, transport=transport)

    def close(self) -> None:
        """Close the connection pools."""
        self._http.close()
        self._estop_http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ---- transport ----------------------------------------------------------------------

    def _request(
        self,
        method: str,
        path: str,
        *,
        json_body: Any = None,
        headers: dict[str, str] | None = None,
        params: dict[str, Any] | None = None,
        retries: int = 0,
    ) -> httpx.Response:
        last: httpx.TransportError | None = None
        for _ in range(retries + 1):
            try:
                response = self._http.request(method, path, json=json_body, headers=headers, params=params)
            except httpx.TransportError as e:
                last = e
                continue
            if response.is_success:
                return response
            raise _error_from(response)
        assert last is not None
        raise ServiceUnreachable(f"{self.url}: {type(last).__name__}: {last}", code="client.unreachable") from None

    # ---- API ----------------------------------------------------------------------------

    def health(self) -> Health:
        """Liveness (no token needed); also learns the e-stop listener's URL for :meth:`estop`."""
        h = Health.model_validate(self._request("GET", f"{API}/health").json())
        if h.estop_url is not None:
            self.estop_url = h.estop_url
        return h

    def status(self) -> ServiceStatus:
        """Backend, rig, e-stop, running job, queue, I²t headroom, corners (and the plate in simulation)."""
        return ServiceStatus.model_validate(self._request("GET", f"{API}/status").json())

    def validate(self, sequence: Sequence | Mapping[str, Any]) -> SequenceSummary:
        """Compile + interlocks on the service, nothing played.

        Raises:
            SequenceRejected, InterlockRefused: with every problem located.
        """
        r = self._request("POST", f"{API}/sequences/validate", json_body={"sequence": _document(sequence)})
        return SequenceSummary.model_validate(r.json())

    def plan(self, trajectory: Trajectory | MultiTrajectory | Mapping[str, Any]) -> Plan | MultiPlan:
        """Plan a trajectory on the service (steps, currents, predicted positions, the sequence); nothing played.

        A document of several objects (``objects``) gives a :class:`MultiPlan`.

        Raises:
            TrajectoryRejected: an unreachable target (the problem names it and what blocks it), a bad document.
            InterlockRefused: the planned sequence would trip an interlock now.
        """
        r = self._request("POST", f"{API}/trajectories/plan", json_body={"trajectory": _trajectory(trajectory)})
        body = r.json()
        if isinstance(body, dict) and body.get("kind") == "multi":
            return MultiPlan.model_validate(body)
        return Plan.model_validate(body)

    def submit(
        self,
        sequence: Sequence | Mapping[str, Any] | None = None,
        *,
        trajectory: Trajectory | MultiTrajectory | Mapping[str, Any] | None = None,
        idempotency_key: str | None = None,
    ) -> JobAccepted:
        """Queue a sequence or a trajectory; the job is in the service's journal when this returns.

        Args:
            sequence: A :class:`Sequence` or its JSON document.
            trajectory: Instead of a sequence, a :class:`Trajectory` or its document: planned now
                and again when it runs; its summary carries ``trajectory`` (positions step by step).
            idempotency_key: Submitting again with the same key and body returns the same job;
                by default a fresh key is made, which also makes the one retry after a dropped
                connection safe.
        """
        if (sequence is None) == (trajectory is None):
            raise ValueError("give exactly one of sequence or trajectory")
        body = {"sequence": _document(sequence)} if sequence is not None else {"trajectory": _trajectory(trajectory)}
        key = idempotency_key or uuid.uuid4().hex
        r = self._request(
            "POST",
            f"{API}/jobs",
            json_body=body,
            headers={"Idempotency-Key": key},
            retries=1,
        )
        return JobAccepted.model_validate(r.json())

    def get_job(self, job_id: str) -> Job:
        """One job: state, timestamps, summary (with the plate motion in simulation), error."""
        return Job.model_validate(self._request("GET", f"{API}/jobs/{job_id}").json())

    def list_jobs(self, *, state: JobState | None = None, limit: int = 100, offset: int = 0) -> JobList:
        """Jobs, newest first."""
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if state is not None:
            params["state"] = state
        return JobList.model_validate(self._request("GET", f"{API}/jobs", params=params).json())

    def cancel(self, job_id: str) -> Job:
        """Drop a queued job or abort the running one; returns the job as it ended."""
        return Job.model_validate(self._request("POST", f"{API}/jobs/{job_id}/cancel").json())

    def estop(self, reason: str | None = None) -> EStopResult:
        """Latch the emergency stop: the running job is aborted, outputs zeroed, the queue failed.

        Sent to the e-stop listener (learnt from ``/health`` if not yet known); if it does not
        answer with a latched e-stop (no answer within :data:`ESTOP_LISTENER_TIMEOUT`, an error
        status, an unreadable body), sent again to the main port, whose answer or error is the
        one returned. Check ``outputs`` in the answer: ``"unknown"`` means the service could not
        confirm 0 V (the e-stop stays latched; use the hardware stop).
        """
        body = {"reason": reason} if reason else None
        if self.estop_url is None:
            with contextlib.suppress(ApiError):  # no listener advertised or no answer: the main port below
                self.health()
        if self.estop_url is not None:
            result = self._estop_at_listener(self.estop_url, body)
            if result is not None:
                return result
        return EStopResult.model_validate(self._request("POST", f"{API}/estop", json_body=body).json())

    def _estop_at_listener(self, url: str, body: dict[str, str] | None) -> EStopResult | None:
        """The listener's answer if it latched the e-stop; ``None`` (the main port then) otherwise."""
        try:
            r = self._estop_http.post(url, json=body, timeout=ESTOP_LISTENER_TIMEOUT)
        except httpx.TransportError:
            return None  # no answer: the main port
        if not r.is_success:
            return None  # refused there (503 overloaded, 502 proxy, 401 …): the main port answers for itself
        try:
            return EStopResult.model_validate(r.json())
        except ValueError:  # not an e-stop's answer (pydantic's ValidationError is a ValueError)
            return None

    def reset(self) -> ServiceStatus:
        """Clear the emergency stop (operator token); the service tries a zero first.

        Raises:
            ResetRefused: the outputs could not be confirmed at 0 V; the e-stop stays latched.
        """
        return ServiceStatus.model_validate(self._request("POST", f"{API}/estop/reset").json())

    def run(self, sequence: Sequence | Mapping[str, Any], *, timeout: float = 600.0) -> Job:
        """Submit and wait: the finished job."""
        return self.wait(self.submit(sequence).id, timeout=timeout)

    # ---- events -------------------------------------------------------------------------

    def events(
        self, *, last_event_id: int | None = None, read_timeout_s: float | None = 60.0
    ) -> Generator[Event, None, None]:
        """Follow the event stream (blocking) until the server ends it or a read times out.

        Raises:
            ServiceUnreachable: the stream could not be opened or broke.
        """
        headers = {"Accept": "text/event-stream"}
        if last_event_id is not None:
            headers["Last-Event-ID"] = str(last_event_id)
        timeout = httpx.Timeout(self._http.timeout.connect, read=read_timeout_s)
        try:
            with self._http.stream("GET", f"{API}/events", headers=headers, timeout=timeout) as r:
                if not r.is_success:
                    r.read()
                    raise _error_from(r)
                yield from _parse_sse(r.iter_lines())
        except httpx.TransportError as e:
            raise ServiceUnreachable(
                f"{self.url}: event stream: {type(e).__name__}: {e}", code="client.unreachable"
            ) from None

    def wait(self, job_id: str, timeout: float = 600.0) -> Job:
        """Block until the job is finished (succeeded, failed, cancelled or interrupted).

        Follows ``/events``; the job is re-read after each (re)connect, so an event missed
        while disconnected cannot make this wait forever. Bounded by ``timeout``.

        Raises:
            JobTimeout: not finished within ``timeout`` s (the job goes on).
            NotFoundError: no such job.
        """
        deadline = time.monotonic() + timeout
        last_id: int | None = None
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                for ev in self._events_then_check(job_id, last_id, read_timeout_s=min(remaining, 30.0)):
                    if isinstance(ev, Job):
                        return ev
                    last_id = ev.id if ev.id is not None else last_id
                    if ev.kind == "job" and ev.data.get("id") == job_id and ev.data.get("state") in TERMINAL_STATES:
                        return self.get_job(job_id)
                    if time.monotonic() >= deadline:
                        break
                time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))  # the server ended the stream
            except ServiceUnreachable:
                time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))
        job = self.get_job(job_id)
        if job.state in TERMINAL_STATES:
            return job
        raise JobTimeout(f"job {job_id} still {job.state} after {timeout:g} s", code="client.timeout")

    def _events_then_check(self, job_id: str, last_id: int | None, *, read_timeout_s: float) -> Iterator[Event | Job]:
        """Open the stream, then read the job (so nothing between the two is missed), then stream."""
        stream = self.events(last_event_id=last_id, read_timeout_s=read_timeout_s)
        try:
            first = next(stream, None)  # the connection is open once the server's first event arrives
            job = self.get_job(job_id)
            if job.state in TERMINAL_STATES:
                yield job
                return
            if first is not None:
                yield first
            yield from stream
        finally:
            stream.close()


def _parse_sse(lines: Iterator[str]) -> Iterator[Event]:
    """Events from ``text/event-stream`` lines (comments yield a keep-alive ``Event(kind="")``)."""
    ev_id: int | None = None
    kind = "message"
    data: list[str] = []
    for line in lines:
        if line == "":
            if data:
                try:
                    payload = json.loads("\n".join(data))
                except ValueError:
                    payload = {"raw": "\n".join(data)}
                yield Event(ev_id, kind, payload if isinstance(payload, dict) else {"value": payload})
            ev_id, kind, data = None, "message", []
            continue
        if line.startswith(":"):
            yield Event(None, "", {})  # comment: connected or keep-alive
            continue
        field, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if field == "id":
            ev_id = int(value) if value.isdigit() else None
        elif field == "event":
            kind = value
        elif field == "data":
            data.append(value)
