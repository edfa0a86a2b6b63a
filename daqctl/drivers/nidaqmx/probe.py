"""What ``daqctl doctor`` asks NI-DAQmx, read-only: the driver's version, the devices, a device's product type.

Kept out of :class:`~daqctl.drivers.nidaqmx.driver.NidaqmxDriver` (which owns and drives a
card): a probe owns nothing and writes nothing, so it may run while another owner holds the
card. It reaches NI-DAQmx through the same link as the driver would (local C library, or a
gRPC device server), with the driver's error translation: a never-opened driver is its helper.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from typing import Any

from daqctl.drivers.nidaqmx.driver import NidaqmxDriver, _import_nidaqmx
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.errors import DaqError
from daqctl.rig.config import DaqConfig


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
    _import_nidaqmx()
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
        self._helper = NidaqmxDriver(
            DaqConfig(), grpc_address=grpc_address, link=link, exit_handlers=False, connect_timeout_s=connect_timeout_s
        )
        self._helper._nidaqmx = _import_nidaqmx()
        self.grpc_address = self._helper.grpc_address
        self._system: Any = None

    def connect(self) -> SystemProbe:
        """Reach the C library or the gRPC server and list the devices."""
        h = self._helper
        nidaqmx = h._nidaqmx
        if h.link is not None and h._grpc_channel is None:
            h._grpc_channel, _ = h.link.connect()
        with h._daqmx("asking NI-DAQmx for its version"):
            self._system = nidaqmx.system.System(grpc_options=h._grpc_options(""))
            v = self._system.driver_version
            version = f"{v.major_version}.{v.minor_version}.{v.update_version}"
        with h._daqmx("listing the devices"):
            devices = tuple(self._system.devices.device_names)
        return SystemProbe(version, devices)

    def device(self, name: str) -> DeviceProbe:
        """Product type (and whether it is simulated) of device ``name``."""
        h = self._helper
        with h._daqmx(f"reading the product type of {name}"):
            dev = h._nidaqmx.system.Device(name, grpc_options=h._grpc_options(""))
            product = str(dev.product_type)
        simulated: bool | None
        try:
            with h._daqmx(f"asking whether {name} is simulated"):
                simulated = bool(dev.is_simulated)
        except DaqError:
            simulated = None
        return DeviceProbe(name, product, simulated)

    def close(self) -> None:
        """Close the gRPC channel, if any."""
        channel, self._helper._grpc_channel = self._helper._grpc_channel, None
        if channel is not None:
            channel.close()
