"""The NI PCI-6733 driver on the official ``nidaqmx`` package (local C library or NI gRPC Device Server).

One finite, hardware-timed AO task over the rig's channels (regeneration off; long sequences
streamed in chunks), a second task over every AO channel that writes 0 V on every exit path,
and the card's own count of samples generated as the only proof that a generation finished.
Who may touch the card is :mod:`daqctl.drivers.nidaqmx.ownership`'s; how the card is reached
(local library or device server) is the link's, chosen once. Why each of these, and the card's
quirks (even sample totals, gRPC's 4 MiB messages, coerced rates): docs/ni-driver.md, "How a
sequence is played"; how the driver is made: docs/internals/drivers.md.
"""

from __future__ import annotations

import contextlib
import logging
import time
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from daqctl.drivers.base import AnalogOutputBase, Capabilities, GenerationState, Timing, Volts
from daqctl.drivers.card_state import card_key
from daqctl.drivers.cards import CardRole, card_roles
from daqctl.drivers.nidaqmx._exit import register, unregister, zero_all_drivers
from daqctl.drivers.nidaqmx._links import DaqmxLink, choose_link, max_samples_per_write
from daqctl.drivers.nidaqmx._timed import WRITE_MARGIN_S, TimedTask, buffer_samples
from daqctl.drivers.nidaqmx._zero import ZeroOutput
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.drivers.nidaqmx.ownership import NidaqmxOwnership, record_session, reservation_id, session_names
from daqctl.drivers.ownership import CardLocks, DeviceLock, Owner, OwnerJournal
from daqctl.drivers.pci6733 import pci6733_capabilities, require_one_card
from daqctl.errors import DaqError
from daqctl.rig import DaqConfig

log = logging.getLogger(__name__)


def nidaqmx_capabilities(daq: DaqConfig, role: CardRole | None = None) -> Capabilities:
    """Capabilities of the PCI-6733 that plays ``role`` (default: the rig's one card).

    Raises:
        ConfigError: the card is asked for channels one PCI-6733 does not have, or the rig has
            several cards and no role says which this is (this driver drives one card).
    """
    device = role.device if role is not None else daq.device
    require_one_card(daq, where=f"the NI-DAQmx driver ({device})", role=role)
    return pci6733_capabilities(daq)


def padded_channels(channels: tuple[str, ...], card_channels: tuple[str, ...]) -> tuple[str, ...]:
    """``channels`` plus, when their count is odd, the first card channel not among them (held at 0 V)."""
    if len(channels) % 2 == 0:
        return channels
    spare = next((c for c in card_channels if c not in channels), None)
    if spare is None:  # an odd card: nothing to pad with (never the case on the 8-channel PCI-6733)
        return channels
    return (*channels, spare)


class NidaqmxDriver(AnalogOutputBase):
    """The PCI-6733 through ``nidaqmx``: local NI-DAQmx, or an NI gRPC Device Server.

    The link is chosen once, here (:func:`~daqctl.drivers.nidaqmx._links.choose_link`); who
    may touch the card is :class:`~daqctl.drivers.nidaqmx.ownership.NidaqmxOwnership`'s.

    In a rig of several cards each card has its own driver, given its ``role``: a slave's task
    takes its sample clock and start trigger from the master's terminals (or the RTSI lines the
    master exports them to) and waits, armed, for the master's start; the master exports its
    clock and trigger where the rig names lines. Who starts whom first is the card set's
    (:func:`nidaqmx_cards` builds the drivers, master first; docs/ni-driver.md, "Several cards").

    Args:
        daq: The rig's ``[daq]`` table (device name, model, channels, range).
        role: This card's part in the rig (:func:`~daqctl.drivers.cards.card_roles`); default the
            rig's one card (a rig of several cards without a role is refused).
        grpc_address: ``"host:port"`` of an NI gRPC Device Server (a plain link); ``None`` for the
            local C library, unless ``link`` is given.
        link: The gRPC link in full (TLS, deadlines); overrides ``grpc_address``.
        program: Who opens the card, for the owner record (``daqctl run``, ``daqctl serve``).
        rig_name: The rig's name, for the owner record.
        take_over: Reclaim the card from an owner that cannot be proven gone (logged).
        owner_journal: Where a long-lived owner (the service) keeps its owner id across crashes.
        lock_directory: The per-card lock files (default :func:`daqctl.drivers.ownership.lock_dir`).
        connect_timeout_s: How long to wait for the gRPC server when opening (with ``grpc_address``).
        exit_handlers: Zero the outputs at interpreter exit and on SIGTERM/SIGINT.
        card_locks: In a rig of several cards, every card's locks, taken together on the first open
            (all or none; :func:`nidaqmx_cards` gives the set one).
    """

    def __init__(
        self,
        daq: DaqConfig,
        *,
        role: CardRole | None = None,
        grpc_address: str | None = None,
        link: GrpcLink | None = None,
        program: str = "daqctl",
        rig_name: str = "rig",
        take_over: bool = False,
        owner_journal: OwnerJournal | None = None,
        lock_directory: Path | None = None,
        connect_timeout_s: float = 5.0,
        exit_handlers: bool = True,
        card_locks: CardLocks | None = None,
    ) -> None:
        super().__init__(nidaqmx_capabilities(daq, role))
        self.daq = daq
        #: This card's part: its device, its channels, where its clock and start trigger come from.
        self.role: CardRole = role if role is not None else card_roles(daq)[0]
        #: The card's DAQmx device name.
        self.device: str = self.role.device
        if link is None and grpc_address is not None:
            link = GrpcLink(grpc_address, connect_timeout_s=connect_timeout_s)
        self.link = link
        self.grpc_address = link.address if link is not None else None
        self._daqmx_link: DaqmxLink = choose_link(self.device, link)
        self.program = program
        self.rig_name = rig_name
        self.take_over = take_over
        self.owner_journal = owner_journal
        self.lock_directory = lock_directory
        self.exit_handlers = exit_handlers
        #: Who this driver is on the card while it is open.
        self.owner: Owner | None = None
        self._ownership = NidaqmxOwnership(
            self.device,
            self.device_key,
            self._caps,
            program=program,
            rig_name=rig_name,
            take_over=take_over,
            owner_journal=owner_journal,
            lock_directory=lock_directory,
            card_locks=card_locks,
        )
        self._card_locks = card_locks
        self._device_lock: DeviceLock | None = None
        self._nidaqmx: Any = None
        self._timed = TimedTask(self._daqmx_link, self._new_main_task, self.role)
        self._zero: ZeroOutput | None = None
        self._clock_origin = time.monotonic()
        self._clock_offset_s = 0.0
        self._start_clock_s = 0.0

    # ---- helpers -------------------------------------------------------------------------

    @property
    def task_channels(self) -> tuple[str, ...]:
        """Channels of the AO task in buffer order, padding channel included."""
        return self._timed.channels

    @property
    def write_calls(self) -> int:
        """Number of ``WriteAnalogF64`` calls of the timed task (tests check the 4 MiB split)."""
        return self._timed.write_calls

    @property
    def _task(self) -> Any:
        """The timed AO task (``None`` when not open)."""
        return self._timed.task

    @property
    def device_key(self) -> str:
        """Names this card whatever the link (lock file, journal, state file): ``<host>/Dev1``.

        The local library and a device server on this machine reach one card: one key
        (:func:`~daqctl.drivers.card_state.card_key`).
        """
        return card_key(self.device, self.grpc_address)

    @property
    def max_samples_per_write(self) -> int:
        """Samples per channel per ``WriteAnalogF64`` (gRPC limit; unlimited on the local library)."""
        return self._daqmx_link.max_samples_per_write(len(self._timed.channels) or len(self._caps.channels))

    @property
    def _grpc_channel(self) -> Any:
        """The open gRPC channel to the device server (``None`` locally, or when not open)."""
        return self._daqmx_link.channel

    def _daqmx(self, what: str) -> AbstractContextManager[None]:
        """Translate anything ``nidaqmx``/``grpc`` raises into the project's errors (the link's deadlines apply)."""
        return self._daqmx_link.calls(what, self._aborting)

    def _aborting(self) -> bool:
        return self._timed.abort_requested

    def _where(self) -> str:
        return self._daqmx_link.where()

    def _new_task(self, name: str, channels: tuple[str, ...]) -> Any:
        """A new AO task over ``channels`` in a new session ``name`` (never someone else's)."""
        task = self._daqmx_link.new_session(name)
        try:
            physical = ", ".join(f"{self.device}/{c}" for c in channels)
            task.ao_channels.add_ao_voltage_chan(physical, min_val=self._caps.min_v, max_val=self._caps.max_v)
        except Exception:
            with contextlib.suppress(Exception):
                task.close()
            raise
        return task

    def _new_main_task(self, channels: tuple[str, ...]) -> Any:
        assert self.owner is not None
        return self._new_task(session_names(self.device, self.owner.id)[0], channels)

    def owns_card(self) -> bool:
        """Whether the server still grants this driver the card's reservation (``True`` locally)."""
        return self._daqmx_link.owns_card(self._ownership, self.owner)

    # ---- hooks -------------------------------------------------------------------------

    def clock_s(self) -> float:
        """Host monotonic time, never behind the card's sample clock (each generation advances it by its length)."""
        return time.monotonic() - self._clock_origin + self._clock_offset_s

    def _samples_generated(self) -> int:
        return self._timed.samples_generated(self._where())

    def _incomplete_reason(self) -> str:
        try:
            if not self.owns_card():
                holder = self._daqmx_link.holder(self._ownership)
                who = holder.describe() if holder is not None else "another client"
                return f"the card was taken over by {who}"
        except Exception:  # the reason is a courtesy; the short count is the fact
            log.debug("could not tell why the generation stopped short", exc_info=True)
        return "the generation stopped before its end (aborted by another client, or the server)"

    def self_test(self) -> bool:
        """Write 0 V to every channel on demand and read the zero task's state back: ``True`` when done."""
        self.write_zeros()
        assert self._zero is not None
        with self._daqmx("reading the task state"):
            return self._zero.is_done()

    def _open(self) -> None:
        self._nidaqmx = self._daqmx_link.load()
        owner, lock = self._ownership.take_lock()
        self._device_lock = lock
        self.owner = owner
        try:
            self._open_owned(owner, lock)
        except BaseException:
            self._release(forget=not self._ownership.reserved)
            raise
        if self.exit_handlers:
            register(self)

    def _open_owned(self, owner: Owner, lock: DeviceLock) -> None:
        link = self._daqmx_link
        link.connect()
        with self._daqmx("reading the product type"):
            product = self._nidaqmx.system.Device(self.device, grpc_options=link.options("")).product_type
        if product != self.daq.model:
            raise DaqError(
                f"{self.device} is a {product}, but the rig declares a {self.daq.model}; nothing was written",
                code="daq.device_mismatch",
            )
        link.claim(self._ownership, owner, lock, self._open_zero_task)
        with self._daqmx("creating the AO task"):
            self._timed.create(padded_channels(self.role.channels, self._caps.channels))

    def _open_zero_task(self) -> ZeroOutput:
        assert self.owner is not None
        task = self._new_task(session_names(self.device, self.owner.id)[1], self._caps.channels)
        self._zero = ZeroOutput(task, self._nidaqmx, len(self._caps.channels))
        return self._zero

    def _close(self) -> None:
        unregister(self)
        # Each clean-up RPC is short: a dead link must not hold the close for long, and what it
        # leaves on the server (sessions, reservation) the next owner reclaims.
        with self._daqmx_link.short_calls():
            self._release(forget=True)

    def _release(self, *, forget: bool) -> None:
        """Give back everything this driver holds: tasks, owner record, reservation, channel, lock.

        ``forget``: drop the lock file's owner record too. It is kept when something could not be
        given back on the server, so the next owner on this machine knows whom to reclaim from.
        Once the link fails, the rest is not tried: each call would only wait out its deadline.
        """
        zero_task = self._zero.task if self._zero is not None else None
        tasks = [t for t in (self._timed.close(), zero_task) if t is not None]
        self._zero = None
        link_ok, left_behind = True, False
        for task in tasks:
            if not link_ok:
                left_behind = True
                continue
            try:
                task.close()  # ClearTask
            except Exception as e:
                left_behind = True
                link_ok = not self._daqmx_link.is_lost(e)
        if not self._daqmx_link.give_back(self._ownership, self.owner, link_ok):
            left_behind = True
        if left_behind:
            log.warning("left sessions of %s on %s: the next owner reclaims them", self.device, self.grpc_address)
        self._daqmx_link.close()
        if self._device_lock is not None:
            self._device_lock.release(forget=forget and not left_behind)
            self._device_lock = None
            if self._card_locks is not None:
                self._card_locks.given_back(self.device)
        self.owner = None

    def _configure(self, timing: Timing) -> float:
        chans = padded_channels(timing.channels, self._caps.channels)
        return self._timed.configure(timing, chans, buffer_samples(timing, self.daq.chunk_samples))

    def _write(self, block: Volts) -> None:
        timing = self._timing
        assert timing is not None
        self._timed.write(block, timing.sample_rate_hz, self.max_samples_per_write)

    def _start(self) -> None:
        self._timed.start()
        self._start_clock_s = self.clock_s()

    def _wait(self, timeout_s: float) -> None:
        timing = self._timing
        assert timing is not None
        self._timed.wait(timeout_s)
        # The card's clock cannot be behind its sample count (a simulated server may be faster).
        behind = self._start_clock_s + timing.duration_s - self.clock_s()
        if behind > 0:
            self._clock_offset_s += behind

    def _abort(self) -> None:
        self._timed.abort(running=self._state is GenerationState.RUNNING)

    def _write_zeros(self) -> None:
        if self._nidaqmx is None or self.owner is None:
            raise DaqError(f"{self.device} is not open: nothing was written", code="daq.state")
        with self._daqmx("writing 0 V"), self._daqmx_link.short_calls():
            # Reopened, if need be, through the same link: a closed one refuses.
            zero = self._zero if self._zero is not None else self._open_zero_task()
            zero.write_over(self._timed.task, WRITE_MARGIN_S)  # releases the main task's channels if it holds them


def nidaqmx_cards(
    daq: DaqConfig,
    *,
    grpc_address: str | None = None,
    link: GrpcLink | None = None,
    connect_timeout_s: float = 5.0,
    **options: Any,
) -> dict[str, NidaqmxDriver]:
    """One driver per card of the rig, each playing its part, master first (by device name).

    Every card is judged before any driver is made, so a card naming a channel it lacks refuses
    the whole set before any link is opened or lock taken; the first card opened takes every
    card's lock, all or none (:class:`~daqctl.drivers.ownership.CardLocks`). The drivers share one gRPC link
    description (each opens its own channel to the server, as NI's server has every device).

    Args:
        daq: The rig's ``[daq]`` table (one card, or ``[[daq.cards]]``).
        grpc_address: ``host:port`` of the NI gRPC Device Server of every card; ``None``: the local library.
        link: The gRPC link in full (TLS, deadlines); overrides ``grpc_address``.
        connect_timeout_s: How long to wait for the server when opening (with ``grpc_address``).
        **options: The other :class:`NidaqmxDriver` arguments (``program``, ``rig_name``, ``take_over``, ...).

    Raises:
        ConfigError: a card is asked for channels one PCI-6733 does not have.
    """
    roles = card_roles(daq)
    for role in roles:
        require_one_card(daq, where=f"the NI-DAQmx driver ({role.device})", role=role)
    if link is None and grpc_address is not None:
        link = GrpcLink(grpc_address, connect_timeout_s=connect_timeout_s)
    address = link.address if link is not None else None
    locks = None
    if len(roles) > 1:
        keys = [(role.device, card_key(role.device, address)) for role in roles]
        locks = CardLocks(keys, options.get("lock_directory"))
    return {role.device: NidaqmxDriver(daq, role=role, link=link, card_locks=locks, **options) for role in roles}


__all__ = [
    "NidaqmxDriver",
    "max_samples_per_write",
    "nidaqmx_capabilities",
    "nidaqmx_cards",
    "padded_channels",
    "record_session",
    "reservation_id",
    "session_names",
    "zero_all_drivers",
]
