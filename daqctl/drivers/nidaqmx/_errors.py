"""What ``nidaqmx`` and ``grpc`` raise, as the project's errors (one table for both links).

A DAQmx code means the same whichever link carried it; a gRPC status only comes from a
device server. Kept apart from the links so that "what a lost card or link looks like"
is read in one place.
"""

from __future__ import annotations

from typing import Any

from daqctl.drivers.base import GenerationAborted
from daqctl.errors import DaqError, DaqTimeout, DeviceLost

# DAQmx codes the driver reacts to (nidaqmx.error_codes.DAQmxErrors).
TIMEOUT_CODES = frozenset({-200560, -200221, -200292, -200284})
LOST_CODES = frozenset({-201003, -200045, -88705, -50405})
ABORTED_CODES = frozenset({-201452, -88709, -88710})
UNDERFLOW_CODES = frozenset({-200290, -200018, -200016})
INVALID_TASK = -200088
RESOURCE_RESERVED = -50103
WAIT_NOT_DONE = -200560
LINK_DOWN_RPC = frozenset({"UNAVAILABLE", "CANCELLED", "DEADLINE_EXCEEDED"})


def translate(e: Exception, what: str, where: str, *, nidaqmx: Any, grpc: Any, aborting: bool) -> DaqError:
    """The project's error for ``e``, raised while doing ``what`` on ``where``.

    Args:
        nidaqmx: The imported ``nidaqmx`` package (``None`` before it is imported).
        grpc: The ``grpc`` package on a device server link, ``None`` on the local library.
        aborting: This driver asked for an abort: a DAQmx error then means the abort landed.
    """
    errors = getattr(nidaqmx, "errors", None)
    if errors is not None and isinstance(e, errors.DaqError):
        return daqmx_error(int(e.error_code), " ".join(str(e).split()), f"{what} on {where}", aborting=aborting)
    if errors is not None and isinstance(e, errors.RpcError):
        return rpc_error(str(getattr(e.rpc_code, "name", e.rpc_code)), str(e.description), what, where)
    if grpc is not None and isinstance(e, grpc.RpcError) and isinstance(e, grpc.Call):
        return rpc_error(e.code().name, str(e.details()), what, where)
    if errors is not None and isinstance(e, errors.Error):  # DaqNotFoundError, DaqNotSupportedError, ...
        return DaqError(f"{what} on {where}: {e}", code="daq.no_driver")
    if isinstance(e, ValueError) and "closed channel" in str(e):  # grpc: the channel was closed under us
        return DeviceLost(f"{what} on {where}: the gRPC channel is closed", code="daq.device_lost")
    return DaqError(f"{what} on {where}: {type(e).__name__}: {e}", code="daq.internal")


def daqmx_error(code: int, text: str, doing: str, *, aborting: bool) -> DaqError:
    """A DAQmx error ``code`` (its text ``text``) met while ``doing`` (``"<what> on <where>"``)."""
    msg = f"{doing}: DAQmx error {code}: {text}"
    if aborting and code not in LOST_CODES and code != INVALID_TASK:
        return GenerationAborted(msg, code="daq.aborted", daqmx_code=code)
    if code in TIMEOUT_CODES:
        return DaqTimeout(msg, code="daq.timeout", daqmx_code=code)
    if code in LOST_CODES:
        return DeviceLost(msg, code="daq.device_lost", daqmx_code=code)
    if code in ABORTED_CODES:
        # Not this driver's abort: another client (a take-over) or the server stopped it.
        return DaqError(
            f"{doing}: the generation was aborted by another client or the server (DAQmx error {code})",
            code="daq.aborted_elsewhere",
            daqmx_code=code,
        )
    if code == INVALID_TASK:
        return DaqError(
            f"{doing}: this client's session no longer exists on the server (cleared by another client "
            f"taking the card over, or a server reset) (DAQmx error {code})",
            code="daq.session_lost",
            daqmx_code=code,
        )
    if code in UNDERFLOW_CODES:
        return DaqError(
            f"{doing}: the card ran out of samples (underflow) (DAQmx error {code}: {text})",
            code="daq.underflow",
            daqmx_code=code,
        )
    return DaqError(msg, code="daq.daqmx", daqmx_code=code)


def rpc_error(rpc: str, description: str, what: str, where: str) -> DaqError:
    """A gRPC status ``rpc`` from the device server: the link's failure, or an RPC it lacks."""
    msg = f"{what} on {where}: gRPC {rpc}: {description}"
    if rpc == "UNIMPLEMENTED":
        return DaqError(msg, code="daq.unsupported")
    if rpc == "DEADLINE_EXCEEDED":
        return DeviceLost(
            f"{what} on {where}: no answer before the deadline: the server or the link is down "
            "(gRPC DEADLINE_EXCEEDED)",
            code="daq.device_lost",
        )
    if rpc in LINK_DOWN_RPC:
        return DeviceLost(msg, code="daq.device_lost")
    return DaqError(msg, code="daq.rpc")
