"""One owner of a PCI-6733 through ``nidaqmx``: the lock, NI's reservation, the owner record.

Who may touch the card is decided here, before a single sample is written: the OS lock
of the card on this machine, then through a device server NI's reservation and the owner
record (reclaiming provably gone owners), or with the local library NI-DAQmx's own
reservation of the channels. The steps and why: docs/internals/drivers.md, "Ownership".
"""

from __future__ import annotations

import contextlib
import importlib
import logging
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, Protocol

from daqctl.drivers.base import Capabilities
from daqctl.drivers.nidaqmx._errors import RESOURCE_RESERVED
from daqctl.drivers.nidaqmx._zero import ZERO_WRITE_TIMEOUT_S, ZeroOutput
from daqctl.drivers.ownership import CardInUse, CardLocks, DeviceLock, Owner, OwnerJournal

log = logging.getLogger("daqctl.drivers.nidaqmx.driver")  # the driver's records, whoever writes them

#: How long ``Reserve`` may wait for a reservation someone else holds before the card counts as in use, s.
RESERVE_WAIT_S = 1.0


def session_names(device: str, owner_id: str) -> tuple[str, str]:
    """The names of an owner's main (``ao``) and zero sessions on the device server."""
    return f"daqctl {device} {owner_id} ao", f"daqctl {device} {owner_id} zero"


def record_session(device: str) -> str:
    """The well-known session whose channel description says who owns ``device``."""
    return f"daqctl {device} owner"


def reservation_id(device: str) -> str:
    """NI's reservation that daqctl clients take before they touch ``device``."""
    return f"daqctl {device}"


class ServerSessions(Protocol):
    """What claiming a card on a device server asks of the link to it."""

    #: The imported ``nidaqmx`` package.
    nidaqmx: Any
    #: ``host:port`` of the device server.
    address: str | None

    def calls(self, what: str) -> AbstractContextManager[None]:
        """Translate what ``nidaqmx``/``grpc`` raise inside the block."""
        ...

    def attach(self, name: str) -> Any:
        """The existing session ``name``, or ``None``."""
        ...

    def new_session(self, name: str) -> Any:
        """A new, empty session ``name``."""
        ...

    def session_utilities(self) -> Any:
        """NI's ``SessionUtilities`` stub (reservations)."""
        ...

    def is_lost(self, e: Exception) -> bool:
        """Whether ``e`` says the link is gone."""
        ...


class NidaqmxOwnership:
    """The ownership of one card by one driver: its lock here, and on a device server its claim there.

    Args:
        device: The DAQmx device name (``Dev1``).
        device_key: The card's key whatever the link (:func:`~daqctl.drivers.card_state.card_key`).
        capabilities: The card's channels and range (the owner record takes its first channel).
        program: Who opens the card, for the owner record.
        rig_name: The rig's name, for the owner record.
        take_over: Reclaim the card from an owner that cannot be proven gone (logged).
        owner_journal: Where a long-lived owner keeps its owner id across crashes.
        lock_directory: The per-card lock files (default :func:`daqctl.drivers.ownership.lock_dir`).
        card_locks: In a rig of several cards, every card's locks, taken together (all or none).
    """

    def __init__(
        self,
        device: str,
        device_key: str,
        capabilities: Capabilities,
        *,
        program: str,
        rig_name: str,
        take_over: bool,
        owner_journal: OwnerJournal | None,
        lock_directory: Path | None,
        card_locks: CardLocks | None = None,
    ) -> None:
        self.device = device
        self.device_key = device_key
        self._caps = capabilities
        self.program = program
        self.rig_name = rig_name
        self.take_over = take_over
        self.owner_journal = owner_journal
        self.lock_directory = lock_directory
        self.card_locks = card_locks
        #: NI's reservation is held on the server for the current owner.
        self.reserved = False
        self._record_task: Any = None

    # ---- this machine ----------------------------------------------------------------------

    def take_lock(self) -> tuple[Owner, DeviceLock]:
        """A new owner for this process, holding the card's lock on this machine.

        Raises:
            CardInUse: another live process on this machine holds the card, by whatever link.
            DaqError: the lock directory cannot be used (``daq.lock``).
        """
        if self.card_locks is not None:
            return self.card_locks.take(self.device, lambda: Owner.new(program=self.program, rig=self.rig_name))
        owner = Owner.new(program=self.program, rig=self.rig_name)
        lock = DeviceLock(self.device_key, self.lock_directory)
        try:
            lock.acquire(owner)
        except CardInUse as e:
            raise CardInUse(f"card {self.device} is {e.message}", code=e.code) from None
        return owner, lock

    def check_local_reservation(self, zero: ZeroOutput, nidaqmx: Any) -> None:
        """Local library: refuse the card when another program's NI-DAQmx task holds its channels.

        Reserving the zero task (every AO channel of the card), then writing 0 V through it,
        is what NI-DAQmx answers for the channels of the whole PC: either fails with -50103
        while another task holds one of them, and writes nothing. The reservation is given
        back at once, so daqctl's own tasks can use the channels.

        Raises:
            CardInUse: DAQmx -50103, the channels are reserved by another task; nothing was written.
        """
        try:
            zero.task.control(nidaqmx.constants.TaskMode.TASK_RESERVE)
            zero.write(ZERO_WRITE_TIMEOUT_S)
        except nidaqmx.errors.DaqError as e:
            if int(e.error_code) != RESOURCE_RESERVED:
                raise
            raise CardInUse(
                f"card {self.device} is in use by another NI-DAQmx task on this PC (another program, or a "
                f"test panel in NI MAX) holding its channels (DAQmx error {RESOURCE_RESERVED}); stop it first. "
                "Nothing was written",
                code="daq.in_use",
                daqmx_code=RESOURCE_RESERVED,
            ) from None
        zero.task.control(nidaqmx.constants.TaskMode.TASK_UNRESERVE)

    # ---- the device server ------------------------------------------------------------------

    def read_record(self, link: ServerSessions) -> tuple[Any, Owner | None]:
        """The owner record session (attached, not ours) and the owner it names."""
        task = link.attach(record_session(self.device))
        if task is None:
            return None, None
        names = task.ao_channels.channel_names
        text = task.ao_channels[names[0]].description if names else ""
        return task, Owner.from_json(text)

    def claim_on_server(self, link: ServerSessions, owner: Owner, lock: DeviceLock) -> None:
        """Reserve the card on the device server for ``owner`` and write its record.

        Provably gone owners, whose sessions are reclaimed first: the one the lock file named
        when it was taken (its process is dead: the OS dropped the lock), and the one the
        service's journal names for this card.

        Raises:
            CardInUse: a live (or not provably gone) owner holds it and ``take_over`` is off.
        """
        gone = [o.id for o in (lock.previous,) if o is not None]
        journal = self.owner_journal
        # Under the card's key; and under the key of this link that daqctl used before keys were
        # per card (``grpc HOST:PORT Dev1``), so a service upgraded after a crash still knows its own.
        legacy = f"grpc {link.address} {self.device}"
        if journal is not None:
            for key in (self.device_key, legacy):
                known = journal.nidaqmx_owner(key)
                if known is not None:
                    gone.append(known)
        with link.calls("claiming the card"):
            self._claim_card(link, owner, gone)
        if journal is not None:
            journal.set_nidaqmx_owner(self.device_key, owner.id)
            if journal.nidaqmx_owner(legacy) is not None:
                journal.set_nidaqmx_owner(legacy, None)  # reclaimed: the card's key speaks for it now
        with link.calls("writing the owner record"):
            self._write_record(link, owner)

    def _claim_card(self, link: ServerSessions, owner: Owner, gone: list[str]) -> None:
        for old in dict.fromkeys(gone):
            if old != owner.id:
                self._reclaim(link, old, why="its owner is gone")
        record_task, holder = self.read_record(link)
        if holder is not None and holder.id != owner.id:
            if not self.take_over:
                raise CardInUse(
                    f"card {self.device} is in use by {holder.describe()} (owner {holder.id!r} on "
                    f"{link.address}); stop it, or pass --take-over if it is gone",
                    code="daq.in_use",
                )
            log.warning(
                "taking over card %s on %s from %s (--take-over): its generation is aborted and its sessions cleared",
                self.device,
                link.address,
                holder.describe(),
                extra={"event": "daq.take_over", "previous_owner": holder.id},
            )
            self._reclaim(link, holder.id, why="--take-over")
        elif record_task is not None and holder is None:
            log.warning("clearing an unreadable owner record of %s", self.device)
            with contextlib.suppress(Exception):
                record_task.close()
        self.reserved = self._reserve(link, owner)

    def _reserve(self, link: ServerSessions, owner: Owner) -> bool:
        """NI's reservation for ``owner``: ``True`` when held, ``False`` on a server that has none."""
        pb = importlib.import_module("session_pb2")
        rid = reservation_id(self.device)
        try:
            link.session_utilities().Reserve(
                pb.ReserveRequest(reservation_id=rid, client_id=owner.id),
                timeout=RESERVE_WAIT_S,
            )
        except Exception as e:
            grpc = importlib.import_module("grpc")
            code = e.code() if isinstance(e, grpc.Call) else None
            if code == grpc.StatusCode.UNIMPLEMENTED:
                log.warning(
                    "%s has no SessionUtilities reservations: ownership rests on the session names alone",
                    link.address,
                )
                return False
            if code == grpc.StatusCode.DEADLINE_EXCEEDED:
                raise CardInUse(
                    f"card {self.device} is in use by another client: it holds NI reservation {rid!r} on "
                    f"{link.address} and left no daqctl owner record",
                    code="daq.in_use",
                ) from None
            raise
        return True

    def _reclaim(self, link: ServerSessions, old: str, *, why: str) -> None:
        """Clear ``old``'s sessions (its task first, then 0 V through its zero session) and its reservation."""
        pb = importlib.import_module("session_pb2")
        ao_name, zero_name = session_names(self.device, old)
        ao = link.attach(ao_name)
        zero = link.attach(zero_name)
        found = ao is not None or zero is not None
        if found:
            log.warning(
                "reclaiming card %s from %s (%s): clearing its task, writing 0 V through its zero session",
                self.device,
                old,
                why,
                extra={"event": "daq.reclaim", "previous_owner": old},
            )
        if ao is not None:
            ao.close()  # ClearTask: aborts it and releases the channels; the card holds its last value
        if zero is not None:
            ZeroOutput(zero, link.nidaqmx, len(zero.ao_channels.channel_names)).write(ZERO_WRITE_TIMEOUT_S)
            zero.close()
        record_task, holder = self.read_record(link)
        if record_task is not None and holder is not None and holder.id == old:
            record_task.close()
        released = link.session_utilities().Unreserve(
            pb.UnreserveRequest(reservation_id=reservation_id(self.device), client_id=old)
        )
        if found or released.is_unreserved:
            log.info("card %s reclaimed from %s", self.device, old)

    def _write_record(self, link: ServerSessions, owner: Owner) -> None:
        """The well-known session that tells other clients who owns the card."""
        task = link.new_session(record_session(self.device))
        self._record_task = task
        chan = task.ao_channels.add_ao_voltage_chan(
            f"{self.device}/{self._caps.channels[0]}", min_val=self._caps.min_v, max_val=self._caps.max_v
        )
        chan.description = owner.to_json()

    def owns_card(self, link: ServerSessions, owner: Owner | None) -> bool:
        """Whether the server still grants ``owner`` the card's reservation."""
        if not self.reserved or owner is None:
            return owner is not None
        pb = importlib.import_module("session_pb2")
        with link.calls("asking whether the card is still reserved"):
            answer = link.session_utilities().IsReservedByClient(
                pb.IsReservedByClientRequest(reservation_id=reservation_id(self.device), client_id=owner.id)
            )
        return bool(answer.is_reserved)

    def give_back(self, link: ServerSessions, owner: Owner | None, link_ok: bool) -> bool:
        """Clear the owner record and give back NI's reservation; ``True`` when nothing was left behind.

        ``link_ok``: the link still answered the driver's last clean-up call (when it did not,
        nothing is tried: each call would only wait out its deadline).
        """
        record, self._record_task = self._record_task, None
        left_behind = False
        if record is not None:
            if not link_ok:
                left_behind = True
            else:
                try:
                    record.close()  # ClearTask
                except Exception as e:
                    left_behind = True
                    link_ok = not link.is_lost(e)
        return self._unreserve(link, owner, link_ok) and not left_behind

    def _unreserve(self, link: ServerSessions, owner: Owner | None, link_ok: bool) -> bool:
        """Give back NI's reservation, and forget the journal's owner id; ``True`` when nothing was left behind."""
        if not self.reserved or owner is None:
            return True
        self.reserved = False
        try:
            if not link_ok:
                raise ConnectionError("the link is down")
            pb = importlib.import_module("session_pb2")
            link.session_utilities().Unreserve(
                pb.UnreserveRequest(reservation_id=reservation_id(self.device), client_id=owner.id)
            )
            if self.owner_journal is not None:
                self.owner_journal.set_nidaqmx_owner(self.device_key, None)
        except Exception:
            log.debug("could not release the reservation", exc_info=True)
            return False
        return True
