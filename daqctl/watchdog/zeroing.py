"""Abort a dead owner's generation and write 0 V through the link it used, from another process.

Through an NI gRPC Device Server, the owner's own sessions (attached when armed); with the local library, a zero
task of its own under the card's lock. Every RPC has a short deadline. How: docs/internals/watchdog.md."""

from __future__ import annotations

import contextlib
import importlib
import logging
import time
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from daqctl.drivers.nidaqmx import GrpcLink, GrpcTls, session_names
from daqctl.drivers.ownership import DeviceLock
from daqctl.errors import DaqError
from daqctl.watchdog.protocol import Arm

log = logging.getLogger(__name__)

#: Deadline of each RPC of the abort and the zero, s (a healthy server answers in milliseconds).
ZERO_RPC_S = 2.0
#: Local library: how long to wait for the dead process's OS lock, and for its task to free the channels, s.
LOCAL_WAIT_S = 5.0
#: DAQmx: the channels are reserved by another task.
RESOURCE_RESERVED = -50103
#: DAQmx: the task (session) does not exist.
INVALID_TASK = -200088

#: ``zeroed``: 0 V written on every channel; ``gone``: the owner's sessions (or the card's lock)
#: are someone else's already (the next owner reclaims and zeros them on its open).
Outcome = Literal["zeroed", "gone"]


class Target(Protocol):
    """A card to zero on behalf of an owner that died."""

    def prepare(self) -> None:
        """Everything that can be done before a death (import, connect, attach)."""
        ...

    def zero(self) -> Outcome:
        """Abort and write 0 V; raises when it could not."""
        ...

    def close(self) -> None:
        """Let go of the link (never of the owner's sessions)."""
        ...


def target_for(arm: Arm) -> Target:
    """The target of an ``arm`` command: over gRPC, or through the local library."""
    return GrpcTarget(arm) if arm.grpc else LocalTarget(arm)


def _nidaqmx() -> Any:
    nidaqmx = importlib.import_module("nidaqmx")
    for sub in ("constants", "errors", "stream_writers"):
        importlib.import_module(f"nidaqmx.{sub}")
    return nidaqmx


def _daqmx_code(e: BaseException) -> int | None:
    code = getattr(e, "error_code", None)
    try:
        return None if code is None else int(code)
    except (TypeError, ValueError):
        return None


class GrpcTarget:
    """The owner's sessions on the NI gRPC Device Server, attached ahead of its death."""

    def __init__(self, arm: Arm) -> None:
        assert arm.grpc is not None
        self.arm = arm
        tls = None
        if arm.tls is not None:
            t = arm.tls
            tls = GrpcTls(Path(t.ca), Path(t.cert) if t.cert else None, Path(t.key) if t.key else None)
        self.link = GrpcLink(arm.grpc, tls=tls, rpc_timeout_s=ZERO_RPC_S, abort_timeout_s=ZERO_RPC_S)
        self._nidaqmx: Any = None
        self._channel: Any = None
        self._ao: Any = None
        self._zero: Any = None
        self._writer: Any = None
        self._n = len(arm.channels)

    def _attach(self, name: str) -> Any:
        """The session ``name``, or ``None`` when the server has none of that name."""
        nidaqmx = self._nidaqmx
        sib = nidaqmx.grpc_session_options.SessionInitializationBehavior
        options = nidaqmx.GrpcSessionOptions(self._channel, name, initialization_behavior=sib.ATTACH_TO_SERVER_SESSION)
        try:
            return nidaqmx.Task(name, grpc_options=options)
        except nidaqmx.errors.RpcError as e:
            if getattr(e.rpc_code, "name", "") == "FAILED_PRECONDITION":
                return None
            raise

    def prepare(self) -> None:
        """Import nidaqmx, connect, attach both sessions: a death then costs two RPCs."""
        self._nidaqmx = _nidaqmx()
        self._channel, _ = self.link.connect()
        with self.link.deadline(ZERO_RPC_S):
            self._attach_both()

    def _attach_both(self) -> None:
        ao_name, zero_name = session_names(self.arm.device, self.arm.owner)
        self._ao = self._attach(ao_name)
        self._zero = self._attach(zero_name)
        if self._zero is None:
            raise DaqError(
                f"no session {zero_name!r} on {self.arm.grpc}: the owner has not opened the card", code="watchdog.arm"
            )
        self._writer = self._nidaqmx.stream_writers.AnalogMultiChannelWriter(self._zero.out_stream, auto_start=True)
        self._writer.verify_array_shape = False

    def zero(self) -> Outcome:
        """Abort the owner's generation, then 0 V on every channel through its zero session."""
        with self.link.deadline(ZERO_RPC_S):
            try:
                return self._abort_and_zero()
            except Exception as e:
                if _daqmx_code(e) != INVALID_TASK:
                    raise
            # A session of that name was replaced (the owner re-created its task): attach again, once.
            self._attach_both()
            return self._abort_and_zero()

    def _abort_and_zero(self) -> Outcome:
        constants = self._nidaqmx.constants
        if self._ao is not None:
            try:
                self._ao.control(constants.TaskMode.TASK_ABORT)
            except Exception as e:
                if _daqmx_code(e) != INVALID_TASK:
                    raise
                if self._attach(session_names(self.arm.device, self.arm.owner)[0]) is None:
                    self._ao = None  # cleared: by the next owner's reclaim, or the owner's own close
                else:
                    raise
        zeros = np.zeros(self._n)
        try:
            self._writer.write_one_sample(zeros, timeout=ZERO_RPC_S)
        except Exception as e:
            code = _daqmx_code(e)
            if code == INVALID_TASK and self._attach(session_names(self.arm.device, self.arm.owner)[1]) is None:
                return "gone"
            if code != RESOURCE_RESERVED or self._ao is None:
                raise
            # The aborted task still holds the channels: release them, then zero.
            self._ao.control(constants.TaskMode.TASK_UNRESERVE)
            self._writer.write_one_sample(zeros, timeout=ZERO_RPC_S)
        return "zeroed"

    def close(self) -> None:
        """Drop the attached handles (never ``ClearTask``) and the channel."""
        self._ao = self._zero = self._writer = None
        channel, self._channel = self._channel, None
        if channel is not None:
            with contextlib.suppress(Exception):
                channel.close()


class LocalTarget:
    """The card through the local NI-DAQmx library, once the dead process's task is gone."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self._nidaqmx: Any = None
        self.lock_path = DeviceLock(arm.lock_key, Path(arm.lock_dir)).path

    def prepare(self) -> None:
        """Load the library now, not after a death."""
        self._nidaqmx = _nidaqmx()

    def zero(self) -> Outcome:
        """Take the card's OS lock, write 0 V through a zero task of its own, retrying while the channels are held."""
        from filelock import FileLock, Timeout

        lock = FileLock(str(self.lock_path), timeout=LOCAL_WAIT_S)
        try:
            lock.acquire(timeout=LOCAL_WAIT_S)
        except Timeout:
            return "gone"  # a live process holds the card: its open zeroed it
        try:
            deadline = time.monotonic() + LOCAL_WAIT_S
            while True:
                try:
                    self._write_zeros()
                    return "zeroed"
                except Exception as e:
                    if _daqmx_code(e) != RESOURCE_RESERVED or time.monotonic() > deadline:
                        raise
                time.sleep(0.05)
        finally:
            lock.release(force=True)

    def _write_zeros(self) -> None:
        nidaqmx = self._nidaqmx
        physical = ", ".join(f"{self.arm.device}/{c}" for c in self.arm.channels)
        with nidaqmx.Task() as task:
            task.ao_channels.add_ao_voltage_chan(physical, min_val=self.arm.min_v, max_val=self.arm.max_v)
            writer = nidaqmx.stream_writers.AnalogMultiChannelWriter(task.out_stream, auto_start=True)
            writer.write_one_sample(np.zeros(len(self.arm.channels)), timeout=ZERO_RPC_S)

    def close(self) -> None:
        """Nothing held between deaths."""
