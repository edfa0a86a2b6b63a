"""Faults a test asks of the simulated device server, kept out of the protobuf adapter.

The servicer and the generation thread ask this object at fixed points (before
every RPC, when a generation starts, before an on-demand write, before touching
the device); the tests arm it. Nothing here zeros anything: a fault stops what
it stops and the card holds whatever it was generating, as the PCI-6733 does.
A fault can make a zero fail too: :meth:`FaultInjector.fail_zero_writes`, or a
device lost for good (:meth:`FaultInjector.lose_device`).
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass

from nidaqmx.error_codes import DAQmxErrors

from daqctl.sim_backend.grpc_server.errors import NiError
from daqctl.sim_backend.simdaq import Fault

#: The faults a generation can meet, and the DAQmx codes clients see for them.
FAULT_CODES: dict[Fault, int] = {
    Fault.WRITE_ERROR: DAQmxErrors.DAC_UNDERFLOW.value,  # -200018: the card ran out of data mid-pulse
    Fault.TIMEOUT: DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE.value,  # -200560: the sample clock stalls
    Fault.DEVICE_LOST: DAQmxErrors.DEV_CANNOT_BE_ACCESSED.value,  # -201003
}


@dataclass(frozen=True)
class GenerationFault:
    """A fault armed for the next generation, fired when its sample clock reaches ``at_sample``."""

    kind: Fault
    at_sample: int
    #: DEVICE_LOST only: the device stays lost (every device RPC fails, zeros included) until restored.
    persist: bool = False

    @property
    def code(self) -> int:
        """The DAQmx code the generation's error carries."""
        return FAULT_CODES[self.kind]


class FaultInjector:
    """What the tests arm; what the server asks before it acts."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._rpc_errors: dict[str, collections.deque[NiError]] = collections.defaultdict(collections.deque)
        self._generation: GenerationFault | None = None
        self._zero_failures: collections.deque[NiError] = collections.deque()
        self._device_lost = False
        #: RPC name → (calls to let through first, set when the held call arrives, what releases it).
        self._holds: dict[str, tuple[int, threading.Event, threading.Event]] = {}

    # ---- what tests arm ----------------------------------------------------------------

    def hold_rpc(self, rpc_name: str, release: threading.Event, *, after: int = 0) -> threading.Event:
        """Hold the call of ``rpc_name`` after the next ``after`` ones until ``release`` is set (10 s at most).

        Returns the event set when the held call has arrived (a client is then inside it): what a
        test needs to make something happen between two of a client's calls.
        """
        entered = threading.Event()
        with self._lock:
            self._holds[rpc_name] = (after, entered, release)
        return entered

    def inject_error(self, rpc_name: str, code: int, message: str = "") -> None:
        """Make the next call of ``rpc_name`` (e.g. ``"WriteAnalogF64"``) fail with DAQmx ``code``."""
        with self._lock:
            self._rpc_errors[rpc_name].append(NiError(code, message or f"injected DAQmx error {code}"))

    def arm(self, kind: Fault, *, at_sample: int = 0, persist: bool = False) -> int:
        """Arm a fault for the next generation; return the DAQmx code clients will see.

        Raises:
            ValueError: the fault has no DAQmx equivalent (a converter fault is not DAQmx's to report).
        """
        if kind not in FAULT_CODES:
            raise ValueError(f"{kind.value} has no NI-DAQmx error code; inject it on the SimDaq directly")
        with self._lock:
            self._generation = GenerationFault(kind, at_sample, persist=persist and kind is Fault.DEVICE_LOST)
        return FAULT_CODES[kind]

    def fail_zero_writes(self, count: int = 1, code: int = DAQmxErrors.DEV_CANNOT_BE_ACCESSED.value) -> None:
        """Make the next ``count`` on-demand writes fail with ``code``: the outputs keep what they had."""
        with self._lock:
            self._zero_failures.extend(NiError(code, "injected: the on-demand write failed") for _ in range(count))

    def lose_device(self) -> None:
        """The device stops answering: every RPC that touches it fails -201003 until :meth:`restore_device`."""
        with self._lock:
            self._device_lost = True

    def restore_device(self) -> None:
        """The device answers again (replugged, driver restarted)."""
        with self._lock:
            self._device_lost = False

    def clear(self) -> None:
        """Disarm everything (a test starting afresh)."""
        with self._lock:
            self._rpc_errors.clear()
            self._holds.clear()
            self._generation = None
            self._zero_failures.clear()
            self._device_lost = False

    # ---- what the server asks ----------------------------------------------------------

    @property
    def device_lost(self) -> bool:
        """Whether the device is gone for good (until restored)."""
        return self._device_lost

    def before_rpc(self, rpc_name: str) -> None:
        """Raise the error injected for this RPC, if any (one-shot)."""
        held: threading.Event | None = None
        with self._lock:
            queue = self._rpc_errors.get(rpc_name)
            err = queue.popleft() if queue else None
            hold = self._holds.get(rpc_name)
            if hold is not None:
                after, entered, release = hold
                if after > 0:
                    self._holds[rpc_name] = (after - 1, entered, release)
                else:
                    del self._holds[rpc_name]
                    entered.set()
                    held = release
        if held is not None:
            held.wait(10.0)
        if err is not None:
            raise err

    def check_device(self) -> None:
        """Raise -201003 while the device is lost."""
        if self._device_lost:
            raise NiError(DAQmxErrors.DEV_CANNOT_BE_ACCESSED.value, "Device cannot be accessed (simulated loss).")

    def before_on_demand_write(self) -> None:
        """Raise an injected zero-write failure, if any; the device check comes first."""
        self.check_device()
        with self._lock:
            err = self._zero_failures.popleft() if self._zero_failures else None
        if err is not None:
            raise err

    def take_generation_fault(self) -> GenerationFault | None:
        """The fault armed for the generation starting now (one-shot)."""
        with self._lock:
            fault, self._generation = self._generation, None
        return fault

    def fired(self, fault: GenerationFault) -> None:
        """A generation met ``fault``: a persistent device loss begins."""
        if fault.persist:
            self.lose_device()
