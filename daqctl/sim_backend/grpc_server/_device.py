"""The devices the simulated server has, as NI-DAQmx describes them: name, product type, attributes.

One server answers for every card of the rig, as NI's device server answers for every device of
its PC; each device is a card of its own (:class:`SimDevices`).

What ``daqctl doctor`` and the driver's open read (driver version, device names, product
type, AO channels, maximum rate); an attribute the simulator does not answer is an error,
never a made-up value.
"""

from __future__ import annotations

from collections.abc import Iterator

from nidaqmx.error_codes import DAQmxErrors

from daqctl.sim_backend.grpc_server.card import SimCard
from daqctl.sim_backend.grpc_server.errors import NiError
from daqctl.sim_backend.grpc_server.faults import FaultInjector

# DAQmx attribute ids (nidaqmx/system, nidaqmx/system/device).
ATTR_SYS_MAJOR = 0x1272
ATTR_SYS_MINOR = 0x1923
ATTR_SYS_UPDATE = 0x2F22
ATTR_SYS_DEV_NAMES = 0x193B
ATTR_DEV_PRODUCT_TYPE = 0x0631
ATTR_DEV_SERIAL = 0x0632
ATTR_DEV_IS_SIMULATED = 0x22CA
ATTR_DEV_AO_MAX_RATE = 0x2997
ATTR_DEV_AO_PHYS_CHANS = 0x231E

#: Simulated driver version reported to clients (what ``System.driver_version`` reads).
SIM_DRIVER_VERSION = (25, 5, 0)


def unsimulated(kind: str, attr: int) -> NiError:
    """The error for a ``kind`` attribute (``system``, ``task``, ...) the simulator does not answer."""
    return NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"{kind} attribute 0x{attr:x} not simulated")


class SimDevice:
    """The simulated device and the NI-DAQmx system around it.

    Args:
        card: The simulated card (channels, capabilities).
        faults: Asked before the device is touched (a lost device fails every device call).
        name: The DAQmx device name (the rig's ``[daq].device``).
        product_type: What the device reports itself as (the rig's ``[daq].model``).
    """

    def __init__(self, card: SimCard, faults: FaultInjector, *, name: str, product_type: str) -> None:
        self.card = card
        self.faults = faults
        self.name = name
        self.product_type = product_type

    def check(self, name: str) -> None:
        """-200220 for a device this server does not have; the fault injector's lost device."""
        if name != self.name:
            raise NiError(DAQmxErrors.INVALID_DEVICE_ID.value, f"Device identifier is invalid: {name!r}")
        self.faults.check_device()

    def physical(self, channels: list[str] | tuple[str, ...]) -> str:
        """``Dev1/ao0, Dev1/ao1``: ``channels`` as DAQmx names them."""
        return ", ".join(f"{self.name}/{c}" for c in channels)

    def system_uint32(self, attr: int) -> int:
        """Driver version parts."""
        values = dict(zip((ATTR_SYS_MAJOR, ATTR_SYS_MINOR, ATTR_SYS_UPDATE), SIM_DRIVER_VERSION, strict=True))
        if attr not in values:
            raise unsimulated("system", attr)
        return values[attr]

    def system_string(self, attr: int) -> str:
        """Device names (this one alone; :class:`SimDevices` answers for the server)."""
        if attr != ATTR_SYS_DEV_NAMES:
            raise unsimulated("system", attr)
        return self.name

    def string(self, name: str, attr: int) -> str:
        """Product type and AO physical channels."""
        self.check(name)
        if attr == ATTR_DEV_PRODUCT_TYPE:
            return self.product_type
        if attr == ATTR_DEV_AO_PHYS_CHANS:
            return self.physical(self.card.channels)
        raise unsimulated("device", attr)

    def boolean(self, name: str, attr: int) -> bool:
        """Whether the device is simulated (it is)."""
        self.check(name)
        if attr != ATTR_DEV_IS_SIMULATED:
            raise unsimulated("device", attr)
        return True

    def uint32(self, name: str, attr: int) -> int:
        """Serial number (0 on the simulator)."""
        self.check(name)
        if attr != ATTR_DEV_SERIAL:
            raise unsimulated("device", attr)
        return 0

    def double(self, name: str, attr: int) -> float:
        """AO maximum update rate."""
        self.check(name)
        if attr != ATTR_DEV_AO_MAX_RATE:
            raise unsimulated("device", attr)
        return self.card.capabilities.max_rate_hz


class SimDevices:
    """Every device of the server, by name (the first is the rig's master card).

    Args:
        devices: The devices, master first.
    """

    def __init__(self, devices: list[SimDevice]) -> None:
        if not devices:
            raise ValueError("a server has at least one device")
        self._by_name = {d.name: d for d in devices}
        self.first = devices[0]

    @property
    def names(self) -> tuple[str, ...]:
        """The device names, master first."""
        return tuple(self._by_name)

    def __iter__(self) -> Iterator[SimDevice]:
        return iter(self._by_name.values())

    def get(self, name: str) -> SimDevice:
        """The device ``name``: -200220 when the server has none of that name (and the fault injector's lost device)."""
        device = self._by_name.get(name)
        if device is None:
            raise NiError(DAQmxErrors.INVALID_DEVICE_ID.value, f"Device identifier is invalid: {name!r}")
        device.faults.check_device()
        return device

    def system_uint32(self, attr: int) -> int:
        """Driver version parts."""
        return self.first.system_uint32(attr)

    def system_string(self, attr: int) -> str:
        """Device names, as DAQmx lists them: ``Dev1, Dev2``."""
        if attr != ATTR_SYS_DEV_NAMES:
            raise unsimulated("system", attr)
        return ", ".join(self._by_name)
