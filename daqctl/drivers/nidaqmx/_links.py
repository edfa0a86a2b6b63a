"""How the driver reaches NI-DAQmx, chosen once: the local C library, or an NI gRPC Device Server.

``nidaqmx`` itself picks one interpreter per object (``nidaqmx.utils._select_interpreter``:
the gRPC stub interpreter when given session options, else the library interpreter); the
driver likewise picks one link when it is built (:func:`choose_link`) and asks it, never
``if grpc``, how a session is made, what a call may wait, what a lost link looks like and how
the card is claimed. Why each link behaves as it does: docs/internals/drivers.md.
"""

from __future__ import annotations

import contextlib
import importlib
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from typing import Any, Protocol

from daqctl.drivers.nidaqmx._errors import translate
from daqctl.drivers.nidaqmx._zero import ZeroOutput
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.drivers.nidaqmx.ownership import NidaqmxOwnership
from daqctl.drivers.ownership import DeviceLock, Owner
from daqctl.errors import DaqctlError, DaqError, DeviceLost

#: gRPC's default maximum message size (the NI gRPC Device Server keeps it).
GRPC_MAX_MESSAGE_BYTES = 4 * 1024 * 1024
#: Room left for the request's other fields and protobuf framing.
_GRPC_HEADROOM_BYTES = 64 * 1024
#: After the link failed (no answer before a deadline, or unavailable), the abort and zero path
#: gives each call this long until a call succeeds again: a healthy server answers in
#: milliseconds, and a dead one must not hold an e-stop for a full deadline per call.
SUSPECT_LINK_TIMEOUT_S = 0.5


def import_nidaqmx() -> Any:
    """The ``nidaqmx`` package with the submodules the driver uses.

    Raises:
        DaqError: it is not installed (``daq.no_nidaqmx``).
    """
    try:
        nidaqmx = importlib.import_module("nidaqmx")
        for sub in ("constants", "errors", "stream_writers", "system"):
            importlib.import_module(f"nidaqmx.{sub}")
        return nidaqmx
    except ImportError as e:
        raise DaqError(
            f"the nidaqmx package is not installed ({e}); install nidaqmx[grpc]", code="daq.no_nidaqmx"
        ) from None


def max_samples_per_write(n_channels: int, message_bytes: int = GRPC_MAX_MESSAGE_BYTES) -> int:
    """Samples per channel that fit one ``WriteAnalogF64`` message (even, ≥ 2).

    A packed ``repeated double`` costs 8 bytes per value; the rest of the request
    (task session, flags, tags) fits in the headroom.
    """
    per_sample = 8 * max(1, n_channels)
    n = (message_bytes - _GRPC_HEADROOM_BYTES) // per_sample
    return max(2, n - n % 2)


#: Opens the driver's zero task (in its session) and returns it.
OpenZero = Callable[[], ZeroOutput]


def _never() -> bool:
    return False


class DaqmxLink(Protocol):
    """What the driver asks of the way it reaches NI-DAQmx (one of the two links below)."""

    #: The gRPC link in full, or ``None`` for the local library.
    grpc: GrpcLink | None
    #: ``host:port`` of the device server, or ``None`` for the local library.
    address: str | None
    #: The imported ``nidaqmx`` package, once :meth:`load` ran.
    nidaqmx: Any
    #: The open gRPC channel (``None`` locally, and before connect or after close).
    channel: Any

    def load(self) -> Any:
        """Import ``nidaqmx`` (kept as :attr:`nidaqmx`) and return it."""
        ...

    def connect(self) -> None:
        """Reach NI-DAQmx (a device server: open the channel and wait until it is ready)."""
        ...

    def close(self) -> None:
        """Let go of the connection, if any; never raises."""
        ...

    def where(self) -> str:
        """The card and how it is reached, for messages: ``Dev1 (127.0.0.1:31763)``."""
        ...

    def max_samples_per_write(self, n_channels: int) -> int:
        """Samples per channel one ``WriteAnalogF64`` may carry."""
        ...

    def options(self, name: str, behavior: str = "AUTO") -> Any:
        """``grpc_options`` for ``nidaqmx`` objects of session ``name`` (``None``: the local library)."""
        ...

    def new_session(self, name: str) -> Any:
        """A new, empty ``nidaqmx.Task`` named ``name`` (on a server: never someone else's session)."""
        ...

    def calls(self, what: str, aborting: Callable[[], bool] = _never) -> AbstractContextManager[None]:
        """Translate what ``nidaqmx``/``grpc`` raise inside the block (``aborting``: this driver asked for an abort)."""
        ...

    def short_calls(self) -> AbstractContextManager[None]:
        """The abort and zero path: every call of this thread inside the block gets a short deadline."""
        ...

    def is_lost(self, e: Exception) -> bool:
        """Whether ``e`` says the card or the link is gone (further calls would only wait)."""
        ...

    def claim(
        self, ownership: NidaqmxOwnership, owner: Owner, lock: DeviceLock, open_zero: Callable[[], ZeroOutput]
    ) -> None:
        """Claim the card for ``owner`` and open its zero task, in the order this link needs."""
        ...

    def owns_card(self, ownership: NidaqmxOwnership, owner: Owner | None) -> bool:
        """Whether the card is still ``owner``'s."""
        ...

    def holder(self, ownership: NidaqmxOwnership) -> Owner | None:
        """Who the card's owner record names (``None``: no record, or none kept on this link)."""
        ...

    def give_back(self, ownership: NidaqmxOwnership, owner: Owner | None, link_ok: bool) -> bool:
        """Give back the claim of :meth:`claim`; ``True`` when nothing was left behind."""
        ...


class LibraryLink:
    """The local NI-DAQmx C library: no deadlines, and no sessions or reservations another process sees.

    The claim is NI-DAQmx's own reservation of the channels, checked through the zero task.
    """

    grpc: GrpcLink | None = None
    address: str | None = None
    channel: Any = None

    def __init__(self, device: str) -> None:
        self.device = device
        self.nidaqmx: Any = None

    def load(self) -> Any:
        self.nidaqmx = import_nidaqmx()
        return self.nidaqmx

    def connect(self) -> None:
        return None  # the library is in this process

    def close(self) -> None:
        return None

    def where(self) -> str:
        return f"{self.device} (local NI-DAQmx)"

    def max_samples_per_write(self, n_channels: int) -> int:
        return 1 << 30  # no message limit in process

    def options(self, name: str, behavior: str = "AUTO") -> Any:
        return None

    def new_session(self, name: str) -> Any:
        return self.nidaqmx.Task(name)

    @contextlib.contextmanager
    def calls(self, what: str, aborting: Callable[[], bool] = _never) -> Iterator[None]:
        try:
            yield
        except DaqctlError:
            raise
        except Exception as e:
            raise self._translate(e, what, aborting()) from e

    def short_calls(self) -> AbstractContextManager[None]:
        return contextlib.nullcontext()

    def is_lost(self, e: Exception) -> bool:
        return isinstance(self._translate(e, "clearing a session", False), DeviceLost)

    def claim(
        self, ownership: NidaqmxOwnership, owner: Owner, lock: DeviceLock, open_zero: Callable[[], ZeroOutput]
    ) -> None:
        with self.calls("opening the zero task"):
            zero = open_zero()
        with self.calls("reserving the card's channels"):
            ownership.check_local_reservation(zero, self.nidaqmx)

    def owns_card(self, ownership: NidaqmxOwnership, owner: Owner | None) -> bool:
        return True  # the lock on this machine is the only claim, held while open

    def holder(self, ownership: NidaqmxOwnership) -> Owner | None:
        return None

    def give_back(self, ownership: NidaqmxOwnership, owner: Owner | None, link_ok: bool) -> bool:
        return True  # nothing reserved beyond the lock

    def _translate(self, e: Exception, what: str, aborting: bool) -> DaqError:
        return translate(e, what, self.where(), nidaqmx=self.nidaqmx, grpc=None, aborting=aborting)


class DeviceServerLink:
    """An NI gRPC Device Server through :class:`GrpcLink`: named sessions, NI's reservation, deadlines.

    Once a call has failed on the link (no answer, unavailable), every call gets
    :data:`SUSPECT_LINK_TIMEOUT_S` until one succeeds again.
    """

    def __init__(self, device: str, grpc: GrpcLink) -> None:
        self.device = device
        self.grpc: GrpcLink | None = grpc
        self._grpc = grpc
        self.address: str | None = grpc.address
        self.nidaqmx: Any = None
        self.channel: Any = None
        self._failed_at: float | None = None

    def load(self) -> Any:
        self.nidaqmx = import_nidaqmx()
        return self.nidaqmx

    def connect(self) -> None:
        self.channel, _ = self._grpc.connect()

    def close(self) -> None:
        channel, self.channel = self.channel, None
        if channel is not None:
            with contextlib.suppress(Exception):
                channel.close()

    def where(self) -> str:
        return f"{self.device} ({self.address})"

    def max_samples_per_write(self, n_channels: int) -> int:
        return max_samples_per_write(n_channels)

    def options(self, name: str, behavior: str = "AUTO") -> Any:
        """Session options over the open channel.

        Raises:
            DeviceLost: the channel is not (or no longer) open. Returning ``None`` then would make
                nidaqmx load the *local* library, another card.
        """
        if self.channel is None:
            raise DeviceLost(
                f"no open link to the NI gRPC Device Server at {self.address}: nothing is sent to "
                f"{self.device}, and nothing through any other link",
                code="daq.device_lost",
            )
        sib = self.nidaqmx.grpc_session_options.SessionInitializationBehavior
        return self.nidaqmx.GrpcSessionOptions(self.channel, name, initialization_behavior=sib[behavior])

    def new_session(self, name: str) -> Any:
        return self.nidaqmx.Task(name, grpc_options=self.options(name, "INITIALIZE_SERVER_SESSION"))

    def attach(self, name: str) -> Any:
        """The existing session ``name``, or ``None`` when the server has none of that name."""
        try:
            return self.nidaqmx.Task(name, grpc_options=self.options(name, "ATTACH_TO_SERVER_SESSION"))
        except self.nidaqmx.errors.RpcError as e:
            if getattr(e.rpc_code, "name", "") == "FAILED_PRECONDITION":
                return None
            raise

    def session_utilities(self) -> Any:
        """NI's ``SessionUtilities`` stub (reservations) on the open channel."""
        return importlib.import_module("session_pb2_grpc").SessionUtilitiesStub(self.channel)

    @contextlib.contextmanager
    def calls(self, what: str, aborting: Callable[[], bool] = _never) -> Iterator[None]:
        with contextlib.ExitStack() as stack:
            if self._failed_at is not None:
                stack.enter_context(self._grpc.deadline(SUSPECT_LINK_TIMEOUT_S))
            try:
                yield
            except DaqctlError:
                raise
            except Exception as e:
                err = self._translate(e, what, aborting())
                if isinstance(err, DeviceLost) and err.daqmx_code is None:
                    self._failed_at = time.monotonic()  # the link, not the card: calls get short
                raise err from e
        self._failed_at = None

    def short_calls(self) -> AbstractContextManager[None]:
        """The link's abort deadline; :data:`SUSPECT_LINK_TIMEOUT_S` once it failed and nothing succeeded since."""
        seconds = self._grpc.abort_timeout_s if self._failed_at is None else SUSPECT_LINK_TIMEOUT_S
        return self._grpc.deadline(seconds)

    def is_lost(self, e: Exception) -> bool:
        return isinstance(self._translate(e, "clearing a session", False), DeviceLost)

    def claim(
        self, ownership: NidaqmxOwnership, owner: Owner, lock: DeviceLock, open_zero: Callable[[], ZeroOutput]
    ) -> None:
        ownership.claim_on_server(self, owner, lock)  # before any task of ours touches the channels
        with self.calls("opening the zero task"):
            open_zero()

    def owns_card(self, ownership: NidaqmxOwnership, owner: Owner | None) -> bool:
        return ownership.owns_card(self, owner)

    def holder(self, ownership: NidaqmxOwnership) -> Owner | None:
        return ownership.read_record(self)[1]

    def give_back(self, ownership: NidaqmxOwnership, owner: Owner | None, link_ok: bool) -> bool:
        return ownership.give_back(self, owner, link_ok)

    def _translate(self, e: Exception, what: str, aborting: bool) -> DaqError:
        return translate(
            e, what, self.where(), nidaqmx=self.nidaqmx, grpc=importlib.import_module("grpc"), aborting=aborting
        )


def choose_link(device: str, grpc: GrpcLink | None) -> DaqmxLink:
    """The link to NI-DAQmx for ``device``: through ``grpc`` when given, else the local library."""
    if grpc is None:
        return LibraryLink(device)
    return DeviceServerLink(device, grpc)
