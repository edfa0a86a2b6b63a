"""What ``daqctl doctor`` asks NI-DAQmx, read-only: the driver's version, the devices, a device's product type.

Kept out of :class:`~daqctl.drivers.nidaqmx.driver.NidaqmxDriver` (which owns and drives a
card): a probe owns nothing and writes nothing, so it may run while another owner holds the
card. It reaches NI-DAQmx through the same link as the driver would (local C library, or a
gRPC device server), chosen the same way, with the same error translation.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from typing import Any

from daqctl.drivers.nidaqmx._links import choose_link, import_nidaqmx
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.errors import DaqError
from daqctl.rig import DaqConfig


@dataclass(frozen=True)
class SystemProbe:
    """What the NI-DAQmx system (local or behind a gRPC server) reports."""

    driver_version: str
    devices: tuple[str, ...]


@dataclass(frozen=True)
class DeviceProbe:
    """What one device reports about itself."""

    name: str
    product_type: str
    is_simulated: bool | None


def nidaqmx_version() -> str:
    """Version of the installed ``nidaqmx`` package.

    Raises:
        DaqError: ``nidaqmx`` is not installed (``daq.no_nidaqmx``).
    """
    import_nidaqmx()
    return importlib.metadata.version("nidaqmx")


class Probe:
    """Read-only questions to NI-DAQmx (driver version, devices, product type), errors translated.

    Args:
        grpc_address: ``"host:port"`` of an NI gRPC Device Server, or ``None`` for the local C library.
        link: The gRPC link in full (TLS); overrides ``grpc_address``.
        connect_timeout_s: How long to wait for the gRPC server.
    """

    def __init__(
        self, grpc_address: str | None = None, *, link: GrpcLink | None = None, connect_timeout_s: float = 5.0
    ) -> None:
        if link is None and grpc_address is not None:
            link = GrpcLink(grpc_address, connect_timeout_s=connect_timeout_s)
        # Messages name the default device, as the driver's would before a rig names one.
        self._link = choose_link(DaqConfig().device, link)
        self._link.load()
        self.grpc_address = self._link.address
        self._system: Any = None

    def connect(self) -> SystemProbe:
        """Reach the C library or the gRPC server and list the devices."""
        link = self._link
        nidaqmx = link.nidaqmx
        if link.grpc is not None and link.channel is None:
            link.connect()
        with link.calls("asking NI-DAQmx for its version"):
            self._system = nidaqmx.system.System(grpc_options=link.options(""))
            v = self._system.driver_version
            version = f"{v.major_version}.{v.minor_version}.{v.update_version}"
        with link.calls("listing the devices"):
            devices = tuple(self._system.devices.device_names)
        return SystemProbe(version, devices)

    def device(self, name: str) -> DeviceProbe:
        """Product type (and whether it is simulated) of device ``name``."""
        link = self._link
        with link.calls(f"reading the product type of {name}"):
            dev = link.nidaqmx.system.Device(name, grpc_options=link.options(""))
            product = str(dev.product_type)
        simulated: bool | None
        try:
            with link.calls(f"asking whether {name} is simulated"):
                simulated = bool(dev.is_simulated)
        except DaqError:
            simulated = None
        return DeviceProbe(name, product, simulated)

    def close(self) -> None:
        """Close the gRPC channel, if any."""
        self._link.close()
