"""How the simulated server fails: as NI's does.

Two kinds, as in ni/grpc-device: a DAQmx error (``StatusCode.UNKNOWN``, the
message as details, trailing metadata ``ni-error=<code>``; the nidaqmx client
raises ``nidaqmx.errors.DaqError`` with that code), and a server error of its
own, a plain gRPC status without ``ni-error`` (``NonDriverException`` in NI's
sources: ``ALREADY_EXISTS`` for a second session of the same name with
``INITIALIZE_NEW``, ``FAILED_PRECONDITION`` to attach to none, ...), which the
client raises as ``nidaqmx.errors.RpcError``.
"""

from __future__ import annotations

import grpc

_NAMED_CODES: dict[int, str] = {
    -200018: "DAC conversion attempted before data to be converted was available.",
    -200077: "Requested value is not a supported value for this property.",
    -200088: "Task specified is invalid or does not exist.",
    -200170: "Physical channel specified does not exist on this device.",
    -200220: "Device identifier is invalid.",
    -200290: "The generation has stopped to prevent the regeneration of old samples.",
    -200292: "Some or all of the samples to write could not be written to the buffer yet.",
    -200462: "Generation cannot be started because the output buffer is empty.",
    -200479: "Specified operation cannot be performed while the task is running.",
    -200524: "Write cannot be performed, because the number of channels in the data does not match the task.",
    -200560: "Wait Until Done did not indicate that the task was done within the specified timeout.",
    -200692: "Total number of samples to write must be even for this device.",
    -201003: "Device cannot be accessed.",
    -201452: "The operation was aborted.",
    -50103: "The specified resource is reserved.",
}


def error_text(code: int) -> str:
    """DAQmx's text for ``code`` (the simulated subset), or empty."""
    return _NAMED_CODES.get(code, "")


class NiError(Exception):
    """A DAQmx error: ``StatusCode.UNKNOWN`` with trailing metadata ``ni-error=<code>``."""

    def __init__(self, code: int, message: str = "") -> None:
        self.code = int(code)
        self.message = message or _NAMED_CODES.get(self.code, f"DAQmx error {self.code}")
        super().__init__(f"{self.code}: {self.message}")


class ServerError(Exception):
    """An error of the server itself (no DAQmx code): a plain gRPC status."""

    def __init__(self, status: grpc.StatusCode, message: str) -> None:
        self.status = status
        self.message = message
        super().__init__(f"{status.name}: {message}")
