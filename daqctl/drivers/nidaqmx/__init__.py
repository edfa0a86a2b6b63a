"""The NI-DAQmx driver of the PCI-6733: the local library or NI's gRPC device server, chosen once.

With NI's reservation of a card (one owner over any link) and what ``daqctl doctor`` asks. How:
docs/internals/drivers.md.

The names load on first use (:func:`daqctl.names_on_first_use`): importing the package costs
nothing until one is read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from daqctl.drivers.nidaqmx.driver import (
        NidaqmxDriver,
        max_samples_per_write,
        nidaqmx_cards,
        padded_channels,
        session_names,
    )
    from daqctl.drivers.nidaqmx.grpc_link import GrpcLink, GrpcTls
else:
    from daqctl import names_on_first_use

    __getattr__ = names_on_first_use(
        __name__,
        {
            "NidaqmxDriver": "driver",
            "max_samples_per_write": "driver",
            "nidaqmx_cards": "driver",
            "padded_channels": "driver",
            "session_names": "driver",
            "GrpcLink": "grpc_link",
            "GrpcTls": "grpc_link",
        },
    )

__all__ = [
    "GrpcLink",
    "GrpcTls",
    "NidaqmxDriver",
    "max_samples_per_write",
    "nidaqmx_cards",
    "padded_channels",
    "session_names",
]
