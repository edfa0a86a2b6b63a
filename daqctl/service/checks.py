"""Reading and checking request bodies off the event loop: worker processes in lanes, a limit per principal.

A worker process holds the interpreter lock for a large body's read and check, never the
service's (the e-stop listener and the event loop keep answering); validations and submissions
have a lane each, with at most ``per_principal`` checks in flight per caller. A check runs on a
:class:`Snapshot` of the live controller. Why: docs/internals/service.md (The check lanes).
"""

from __future__ import annotations

import asyncio
import copyreg
import hashlib
import io
import json
import logging
import multiprocessing
import os
import pickle
import threading
import time
from collections import Counter
from collections.abc import Mapping
from collections.abc import Sequence as Seq
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ValidationError

from daqctl.control import RigController
from daqctl.errors import (
    DaqctlError,
    EStopLatched,
    InterlockTripped,
    JsonInputError,
    Problem,
    SequenceError,
)
from daqctl.jsonio import loads_strict
from daqctl.planner.trajectory import MultiTrajectory, Trajectory
from daqctl.rig import Rig, format_loc
from daqctl.sequences import Sequence, readable_items
from daqctl.service.budget import check_budget
from daqctl.service.errors import NotReady, RequestInvalid, SequenceTooLarge, TooManyChecks
from daqctl.service.models import JobRequest, SubmitRequest

log = logging.getLogger("daqctl.service")

Lane = Literal["validate", "submit"]
Kind = Literal["validate", "submit", "waveform", "parse"]
LANES: tuple[Lane, ...] = ("validate", "submit")

#: The controller's attributes a check must not see (hardware, threads, callbacks, the journal's
#: heat store: a check stores nothing); the worker's stand-in controller keeps its own fresh ones.
_NOT_STATE = frozenset(
    {
        "driver",
        "plant",
        "plate_reporter",
        "_stage",
        "_outputs",
        "_estop",
        "_heat_writer",
        "_dead_man",
        "_ownership",
    }
)

#: Keys of a pydantic error context that give the limit that was broken.
_LIMIT_KEYS = ("le", "ge", "lt", "gt", "max_length", "min_length", "pattern", "expected")


# ---- what a check reads of the live controller -----------------------------------------------


@dataclass(frozen=True)
class Snapshot:
    """The controller's data state (pickled, without hardware) and the device clock, at one instant."""

    state: bytes
    clock_s: float


class _SnapshotPickler(pickle.Pickler):
    """Pickles the controller's data; the rig by reference (the worker has it); locks as fresh locks."""

    dispatch_table = copyreg.dispatch_table.copy()
    dispatch_table[type(threading.Lock())] = lambda _lock: (threading.Lock, ())
    dispatch_table[type(threading.RLock())] = lambda _lock: (threading.RLock, ())

    def __init__(self, file: io.BytesIO, rig: Rig) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._rig = rig

    def persistent_id(self, obj: object) -> str | None:
        return "rig" if obj is self._rig else None


class _SnapshotUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, rig: Rig) -> None:
        super().__init__(file)
        self._rig = rig

    def persistent_load(self, pid: object) -> object:
        if pid != "rig":
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")
        return self._rig


def snapshot(controller: RigController) -> Snapshot:
    """What a check of ``controller`` reads, now (cheap: the rig is not copied).

    Raises:
        TypeError: the controller holds state that cannot be pickled (a new attribute that is
            neither data nor listed in ``_NOT_STATE``): loud in the tests, never silent.
    """
    state = {k: v for k, v in vars(controller).items() if k not in _NOT_STATE}
    buf = io.BytesIO()
    _SnapshotPickler(buf, controller.rig).dump(state)
    return Snapshot(buf.getvalue(), controller.driver.clock_s())


class _FrozenClock:
    """The stand-in driver of a controller restored from a snapshot: a device clock that stays put."""

    def __init__(self, clock_s: float) -> None:
        self._clock_s = clock_s

    def clock_s(self) -> float:
        return self._clock_s


def restore(rig: Rig, snap: Snapshot) -> RigController:
    """A controller with the snapshot's data state, on no hardware (worker side)."""
    c = RigController(rig, _FrozenClock(snap.clock_s))  # type: ignore[arg-type]  # a check reads only clock_s()
    c.__dict__.update(_SnapshotUnpickler(io.BytesIO(snap.state), rig).load())
    return c


# ---- reading a body ---------------------------------------------------------------------------


def request_problems(errors: Seq[Mapping[str, Any]], *, prefix: tuple[str, ...] = ()) -> list[Problem]:
    """Located problems of a rejected request, like ``sequence.items[2].step.driving_a`` (value and limit kept)."""
    problems = []
    for e in errors:
        ctx = e.get("ctx") or {}
        limit = next((ctx[k] for k in _LIMIT_KEYS if k in ctx), None)
        loc = tuple(p for p in (*prefix, *e.get("loc", ())) if not (isinstance(p, str) and p.startswith("function-")))
        problems.append(
            Problem(
                loc=format_loc(loc),
                message=str(e.get("msg", "invalid")).removeprefix("Value error, "),
                value=_scalar(e.get("input")),
                limit=_scalar(limit),
            )
        )
    return problems


def _scalar(value: object) -> Any:
    return value if isinstance(value, (int, float, str, bool)) else None


_M = TypeVar("_M", bound=BaseModel)


def read_body(body: bytes, model: type[_M]) -> _M:
    """``body`` read one way only, then validated strictly as ``model``.

    Raises:
        JsonInputError: the body is not JSON that reads one way only (a duplicate key, NaN,
            malformed text); the problem names the key path (400).
        RequestInvalid: it reads, but breaks the schema (422), every problem located.
    """
    loads_strict(body, "request body")  # refuses what does not read one way only, located
    try:
        # strict: what the schema says and nothing looser ("3" is not 3 A, 4.0 is not 4 repeats);
        # on the JSON text (strict Python validation would refuse [x, y] for a pair)
        return model.model_validate_json(body, strict=True)
    except ValidationError as e:
        problems = request_problems(e.errors())
        raise RequestInvalid(
            f"invalid request ({len(problems)} problem(s))", problems, code="request.invalid"
        ) from None


def read_job_body(body: bytes) -> Sequence:
    """The sequence of a ``{"sequence": {...}}`` body (validate, waveform); see :func:`read_body`."""
    return read_body(body, JobRequest).sequence


def read_submit_body(body: bytes) -> Sequence | Trajectory | MultiTrajectory:
    """The sequence or the trajectory of a ``POST /jobs`` body; see :func:`read_body`."""
    req = read_body(body, SubmitRequest)
    document = req.sequence if req.sequence is not None else req.trajectory
    assert document is not None  # SubmitRequest holds exactly one
    return document


def canonical(document: Sequence | Trajectory | MultiTrajectory) -> tuple[str, str]:
    """The document as the journal keeps it, and its digest (Idempotency-Key compares bodies by it).

    A trajectory is kept as ``{"trajectory": ...}``, a key no sequence document has.
    """
    doc = document.model_dump(mode="json", exclude_none=True)
    if isinstance(document, Trajectory | MultiTrajectory):
        doc = {"trajectory": doc}
    digest = hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return json.dumps(doc, sort_keys=True), digest


# ---- the work, in a worker process ---------------------------------------------------------------


@dataclass(frozen=True)
class Limits:
    """The service's bounds on a document, checked before compiling."""

    max_sequence_s: float
    max_segments: int


@dataclass(frozen=True)
class ErrorData:
    """A daqctl error as data (a dataclass exception does not survive pickling with its fields)."""

    cls: str
    message: str
    code: str
    problems: list[Problem] = field(default_factory=list)

    @classmethod
    def of(cls, err: DaqctlError) -> ErrorData:
        name = type(err).__name__ if type(err) in _ERRORS.values() else "DaqctlError"
        return cls(name, err.message, err.code, list(err.problems))

    def error(self) -> DaqctlError:
        return _ERRORS.get(self.cls, DaqctlError)(self.message, list(self.problems), code=self.code)


_ERRORS: dict[str, type[DaqctlError]] = {
    c.__name__: c
    for c in (
        DaqctlError,
        JsonInputError,
        RequestInvalid,
        SequenceError,
        SequenceTooLarge,
        InterlockTripped,
        EStopLatched,
    )
}


@dataclass(frozen=True)
class Outcome:
    """What a worker found: the answer's JSON, the canonical document or the error; whether an interlock tripped."""

    answer_json: str | None = None
    doc_text: str | None = None
    digest: str | None = None
    name: str | None = None
    error: ErrorData | None = None
    tripped: bool = False
    #: A trajectory document (``submit``): read, not checked; it is planned where the object's
    #: position is known, then its sequence checked.
    trajectory: bool = False


_RIG: Rig | None = None


#: How much lower each lane's worker priority is than the service's (POSIX ``nice``). The
#: validations sit lowest: while a viewer's 3500 s validation computes, an operator's submission
#: check takes the core before it (both below the service's process and its e-stop listener).
WORKER_NICENESS: dict[Lane, int] = {"validate": 19, "submit": 10}

#: The same order on Windows, as priority classes (``SetPriorityClass``): idle, below normal.
_WINDOWS_PRIORITY_CLASS: dict[Lane, int] = {"validate": 0x0040, "submit": 0x4000}


def _lower_priority(lane: Lane) -> None:
    """Lower this worker's scheduling priority to its lane's (``nice`` on POSIX, a priority class on Windows)."""
    if hasattr(os, "nice"):
        os.nice(WORKER_NICENESS[lane])
        return
    try:  # Windows: no os.nice
        import ctypes

        kernel32 = ctypes.windll.kernel32  # type: ignore[attr-defined,unused-ignore]
        kernel32.SetPriorityClass(kernel32.GetCurrentProcess(), _WINDOWS_PRIORITY_CLASS[lane])
    except (AttributeError, OSError) as e:  # no kernel32: keep the normal priority, say so
        log.warning("the %s check worker keeps the normal priority: %s", lane, e)


def _worker_context() -> multiprocessing.context.BaseContext:
    """How a check worker is started: forked from a server that has the checks imported, else spawned.

    Why: a worker spawned afresh imports the package (numba, pydantic, numpy: seconds of CPU),
    and a service has two, paid again at every start. ``forkserver`` starts one clean process
    (no threads of the service's are copied into it, unlike a plain fork) that imports this
    module once; each worker is a fork of it. Windows has no fork: there, spawned.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([__name__])
    return ctx


def _init_worker(rig_bytes: bytes, lane: Lane) -> None:
    """Worker start: a lower priority, the rig, and the imports a check needs, before the first request.

    The lower priority: a worker computes flat out, and on a machine with few cores it would
    take the one the e-stop listener's thread needs the moment an e-stop arrives.
    """
    _leave_with_the_service()
    _lower_priority(lane)
    load_rig(rig_bytes)


def load_rig(rig_bytes: bytes) -> None:
    """Give this process the rig a check reads, and warm the imports and kernels it uses."""
    global _RIG
    rig: Rig = pickle.loads(rig_bytes)
    _RIG = rig
    _warm_up(rig)


def _leave_with_the_service() -> None:
    """End this worker as soon as the service's process is gone, however it died.

    Why: a pool's workers are told to stop only by a service that lives to tell them; after a
    ``kill -9`` (or a crash) they would idle for good, each holding a few hundred MB and, with
    their resource tracker, a share of a small lab PC. The parent's sentinel (a pipe the OS closes
    when the parent dies, on Windows a process handle) wakes a daemon thread that exits at once.
    """
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()  # returns when the sentinel closes: the service has died
        os._exit(0)

    threading.Thread(target=watch, name="check-worker-watch", daemon=True).start()


def _warm_up(rig: Rig) -> None:
    """Check a one-pulse sequence once, so the first request does not pay for imports and JIT caches."""
    coil = next((c.name for c in rig.coils if c.channel is not None), None)
    if coil is None:
        return
    doc = {"sequence": {"items": [{"type": "pulse", "coils": [coil], "current_a": 0.5, "width_ms": 1}]}}
    snap = snapshot(RigController(rig, _FrozenClock(0.0)))  # type: ignore[arg-type]  # a check reads clock_s()
    limits = Limits(max_sequence_s=1.0, max_segments=1000)
    for kind in ("validate", "submit", "waveform"):
        outcome = work(kind, json.dumps(doc).encode(), snap, limits)
        if outcome.error is not None:  # a rig whose limits refuse even this: the first request warms up
            log.info("check worker warm-up: %s", outcome.error.message)
            return


def _ping() -> bool:
    return _RIG is not None


def work(kind: Kind, body: bytes, snap: Snapshot | None, limits: Limits) -> Outcome:
    """Read ``body`` and, by ``kind``, validate, check for submission, or build the waveform (worker side)."""
    rig = _RIG
    assert rig is not None, "the worker was not initialised"
    doc_text = digest = name = None
    trips = 0
    c: RigController | None = None
    try:
        try:
            document = read_submit_body(body) if kind == "submit" else read_job_body(body)
        except RequestInvalid as e:
            if kind == "parse" or snap is None:
                raise
            raise _every_problem(rig, e, body, snap, limits) from None
        doc_text, digest = canonical(document)
        name = document.name
        if kind == "parse":
            return Outcome(doc_text=doc_text, digest=digest, name=name)
        if isinstance(document, Trajectory | MultiTrajectory):
            return Outcome(doc_text=doc_text, digest=digest, name=name, trajectory=True)
        sequence = document
        check_budget(sequence, rig, max_duration_s=limits.max_sequence_s, max_segments=limits.max_segments)
        assert snap is not None
        c = restore(rig, snap)
        trips = c.interlocks.trips
        if kind == "validate":
            return Outcome(answer_json=c.validate(sequence).model_dump_json(), doc_text=None, digest=digest, name=name)
        if kind == "waveform":
            from daqctl.sequences.waveform import waveform

            return Outcome(answer_json=waveform(c.compile(sequence)).model_dump_json(), digest=digest, name=name)
        # Every limit is checked even while the e-stop is latched (the job is then held until reset).
        c.check(sequence, validation_only=True)
        return Outcome(doc_text=doc_text, digest=digest, name=name)
    except DaqctlError as e:
        tripped = c is not None and c.interlocks.trips != trips
        return Outcome(doc_text=doc_text, digest=digest, name=name, error=ErrorData.of(e), tripped=tripped)


def _every_problem(rig: Rig, error: RequestInvalid, body: bytes, snap: Snapshot, limits: Limits) -> DaqctlError:
    """A sequence body refused by the schema, with what the rig's checks find in its other items.

    The refusal stands (nothing is played); it lists every problem at once instead of one stage
    at a time (see :meth:`RigController.every_problem`).
    """
    data = loads_strict(body, "request body")
    doc = data.get("sequence") if isinstance(data, dict) else None
    part = readable_items(doc, strict=True)
    if part is None:
        return error
    top, items = part
    readable = top.model_copy(update={"items": [it for it in items if it is not None]})
    try:
        check_budget(readable, rig, max_duration_s=limits.max_sequence_s, max_segments=limits.max_segments)
    except DaqctlError:
        return error  # too large to judge further: the schema's problems alone
    return restore(rig, snap).every_problem(error, top, items)


# ---- the lanes, in the service's process --------------------------------------------------------


class CheckLanes:
    """One worker process per lane, and at most ``per_principal`` requests in flight per principal.

    Args:
        rig: The rig every worker checks against.
        per_principal: Requests one principal may have queued or running, over every lane.
    """

    def __init__(self, rig: Rig, *, per_principal: int = 4) -> None:
        self.rig = rig
        self.per_principal = per_principal
        self._rig_bytes = pickle.dumps(rig, protocol=pickle.HIGHEST_PROTOCOL)
        self._pools: dict[Lane, ProcessPoolExecutor] = {}
        self._in_flight: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._closed = False

    def _pool(self, lane: Lane) -> ProcessPoolExecutor:
        pool = self._pools.get(lane)
        if pool is None:
            pool = ProcessPoolExecutor(
                max_workers=1,
                mp_context=_worker_context(),
                initializer=_init_worker,
                initargs=(self._rig_bytes, lane),
            )
            self._pools[lane] = pool
        return pool

    async def start(self) -> None:
        """Start every lane's worker and wait until each has loaded the rig (seconds, once)."""
        t0 = time.monotonic()
        futures = [asyncio.wrap_future(self._pool(lane).submit(_ping)) for lane in LANES]
        await asyncio.gather(*futures)
        log.info(
            "check workers ready in %.2f s",
            time.monotonic() - t0,
            extra={"event": "service.check_workers", "lanes": list(LANES)},
        )

    def in_flight(self, principal: str) -> int:
        """Requests ``principal`` has queued or running."""
        with self._lock:
            return self._in_flight[principal]

    async def run(
        self, lane: Lane, principal: str, kind: Kind, body: bytes, snap: Snapshot | None, limits: Limits
    ) -> Outcome:
        """Do ``kind`` on ``body`` in ``lane``'s worker.

        Raises:
            TooManyChecks: ``principal`` already has ``per_principal`` requests in flight.
            NotReady: the lanes are closed, or the worker died (it is restarted for the next).
        """
        if self._closed:
            raise NotReady("the service is stopping", code="service.not_ready")
        with self._lock:
            if self._in_flight[principal] >= self.per_principal:
                raise TooManyChecks(
                    f"{principal} already has {self._in_flight[principal]} validations or submissions in flight "
                    f"(at most {self.per_principal}); wait for their answers",
                    code="request.too_many_in_flight",
                )
            self._in_flight[principal] += 1
        try:
            fut: Future[Outcome] = self._pool(lane).submit(work, kind, body, snap, limits)
        except BrokenProcessPool:
            self._release(principal)
            self._restart(lane)
            raise NotReady(
                f"the {lane} worker had stopped; it was restarted, try again", code="service.not_ready"
            ) from None
        # Released when the work ends, not when the caller stops waiting: a caller that
        # disconnects does not free its place while its work still occupies the lane.
        fut.add_done_callback(lambda _f: self._release(principal))
        try:
            return await asyncio.wrap_future(fut)
        except BrokenProcessPool:
            self._restart(lane)
            raise NotReady(
                f"the {lane} worker stopped during the check; it was restarted, try again", code="service.not_ready"
            ) from None

    def _release(self, principal: str) -> None:
        with self._lock:
            self._in_flight[principal] -= 1
            if self._in_flight[principal] <= 0:
                del self._in_flight[principal]

    def _restart(self, lane: Lane) -> None:
        pool = self._pools.pop(lane, None)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        log.error("the %s check worker died; restarted", lane, extra={"event": "service.check_worker_died"})

    def close(self) -> None:
        """Stop the workers now (work in progress is dropped: nothing it does reaches the hardware)."""
        self._closed = True
        for pool in self._pools.values():
            # ProcessPoolExecutor has no public way to end a worker busy with a long check
            # (terminate_workers comes in 3.14); its process table is stable since 3.2.
            processes = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in processes:
                proc.terminate()
            for proc in processes:
                proc.join(5)
        self._pools.clear()


def outcome_error(outcome: Outcome) -> DaqctlError | None:
    """The outcome's error as the exception it was in the worker."""
    return outcome.error.error() if outcome.error is not None else None
