"""The NI-DAQmx driver of the PCI-6733: the local library or NI's gRPC device server, chosen once.

With NI's reservation of a card (one owner over any link) and what ``daqctl doctor`` asks. How:
docs/internals/drivers.md.

The names load on first use (PEP 562): importing the package costs nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.drivers.nidaqmx.driver import NidaqmxDriver, max_samples_per_write, padded_channels, session_names
    from daqctl.drivers.nidaqmx.grpc_link import GrpcLink, GrpcTls
else:
    import importlib
    from typing import Any

    _WHERE = {
        "NidaqmxDriver": "driver",
        "max_samples_per_write": "driver",
        "padded_channels": "driver",
        "session_names": "driver",
        "GrpcLink": "grpc_link",
        "GrpcTls": "grpc_link",
    }

    def __getattr__(name: str) -> Any:
        module = _WHERE.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{__name__}.{module}"), name)


__all__ = [
    "GrpcLink",
    "GrpcTls",
    "NidaqmxDriver",
    "max_samples_per_write",
    "padded_channels",
    "session_names",
]
