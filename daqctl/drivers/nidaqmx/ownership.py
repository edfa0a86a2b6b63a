"""One owner of a PCI-6733 through ``nidaqmx``, whatever the link: the lock, NI's reservation, the owner record.

Kept out of :class:`~daqctl.drivers.nidaqmx.driver.NidaqmxDriver` (which generates) so that
who may touch the card is decided in one place (:mod:`daqctl.drivers.ownership` for the
protocol-free parts). The steps, in order, before a single sample is written:

1. **The OS lock of the card on this machine** (:class:`~daqctl.drivers.ownership.DeviceLock`),
   named by :func:`~daqctl.drivers.card_state.card_key`: the machine the card is in and its
   device, so ``local Dev1`` and ``grpc 127.0.0.1:31763 Dev1`` are one lock, one owner.
2. **Through a gRPC device server**: NI's reservation (``SessionUtilities.Reserve("daqctl
   <device>", <owner id>)``), the sessions named after the owner, and an owner record (the
   :class:`~daqctl.drivers.ownership.Owner` as JSON, in the channel description of the
   well-known session ``daqctl <device> owner``). Sessions of an owner that is provably gone
   (the lock was free and named it, or the service's journal does) are reclaimed: its task is
   cleared, 0 V written through its zero session, its record and reservation dropped.
3. **With the local library**: NI-DAQmx's own reservation of the channels. A task of another
   program on this PC (a MAX test panel, a LabVIEW VI) that holds them makes the reserve of
   daqctl's zero task fail (DAQmx -50103); the card is then in use, and nothing is written.
   (The local library has no reservation by client name, nor sessions another process can
   see: the lock file's owner record is the only record of who holds it.)
"""

from __future__ import annotations

import contextlib
import importlib
import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from daqctl.drivers.ownership import CardInUse, DeviceLock, Owner

if TYPE_CHECKING:
    from daqctl.drivers.nidaqmx.driver import NidaqmxDriver

log = logging.getLogger("daqctl.drivers.nidaqmx.driver")

#: How long ``Reserve`` may wait for a reservation someone else holds before the card counts as in use, s.
RESERVE_WAIT_S = 1.0
#: Extra time allowed for the reclaim's 0 V write, s.
ZERO_WRITE_TIMEOUT_S = 3.0
_RESOURCE_RESERVED = -50103


def session_names(device: str, owner_id: str) -> tuple[str, str]:
    """The names of an owner's main (``ao``) and zero sessions on the device server."""
    return f"daqctl {device} {owner_id} ao", f"daqctl {device} {owner_id} zero"


def record_session(device: str) -> str:
    """The well-known session whose channel description says who owns ``device``."""
    return f"daqctl {device} owner"


def reservation_id(device: str) -> str:
    """NI's reservation that daqctl clients take before they touch ``device``."""
    return f"daqctl {device}"


class NidaqmxOwnership:
    """The ownership steps of one :class:`NidaqmxDriver` (its ``owner``, lock and reservation stay on it).

    Args:
        driver: The driver whose link, sessions and error translation these steps use.
    """

    def __init__(self, driver: NidaqmxDriver) -> None:
        self._d = driver

    # ---- this machine ----------------------------------------------------------------------

    def take_lock(self) -> tuple[Owner, DeviceLock]:
        """A new owner for this process, holding the card's lock on this machine.

        Raises:
            CardInUse: another live process on this machine holds the card, by whatever link.
            DaqError: the lock directory cannot be used (``daq.lock``).
        """
        d = self._d
        owner = Owner.new(program=d.program, rig=d.rig_name)
        lock = DeviceLock(d.device_key, d.lock_directory)
        try:
            lock.acquire(owner)
        except CardInUse as e:
            raise CardInUse(f"card {d.daq.device} is {e.message}", code=e.code) from None
        return owner, lock

    def check_local_reservation(self) -> None:
        """Local library: refuse the card when another program's NI-DAQmx task holds its channels.

        Reserving the zero task (every AO channel of the card), then writing 0 V through it,
        is what NI-DAQmx answers for the channels of the whole PC: either fails with -50103
        while another task holds one of them, and writes nothing. The reservation is given
        back at once, so daqctl's own tasks can use the channels.

        Raises:
            CardInUse: DAQmx -50103, the channels are reserved by another task; nothing was written.
        """
        d = self._d
        task = d._zero_task
        nidaqmx = d._nidaqmx
        try:
            task.control(nidaqmx.constants.TaskMode.TASK_RESERVE)
            d._zero_writer.write_one_sample(np.zeros(len(d._caps.channels)), timeout=ZERO_WRITE_TIMEOUT_S)
        except nidaqmx.errors.DaqError as e:
            if int(e.error_code) != _RESOURCE_RESERVED:
                raise
            raise CardInUse(
                f"card {d.daq.device} is in use by another NI-DAQmx task on this PC (another program, or a "
                f"test panel in NI MAX) holding its channels (DAQmx error {_RESOURCE_RESERVED}); stop it first. "
                "Nothing was written",
                code="daq.in_use",
                daqmx_code=_RESOURCE_RESERVED,
            ) from None
        task.control(nidaqmx.constants.TaskMode.TASK_UNRESERVE)

    # ---- the device server ------------------------------------------------------------------

    def _session_utilities(self) -> Any:
        stubs = importlib.import_module("session_pb2_grpc")
        return stubs.SessionUtilitiesStub(self._d._grpc_channel)

    def read_record(self) -> tuple[Any, Owner | None]:
        """The owner record session (attached, not ours) and the owner it names."""
        d = self._d
        task = d._attach(record_session(d.daq.device))
        if task is None:
            return None, None
        names = task.ao_channels.channel_names
        text = task.ao_channels[names[0]].description if names else ""
        return task, Owner.from_json(text)

    def claim_on_server(self, owner: Owner, lock: DeviceLock) -> None:
        """Reserve the card on the device server for ``owner`` and write its record.

        Provably gone owners, whose sessions are reclaimed first: the one the lock file named
        when it was taken (its process is dead: the OS dropped the lock), and the one the
        service's journal names for this card.

        Raises:
            CardInUse: a live (or not provably gone) owner holds it and ``take_over`` is off.
        """
        d = self._d
        gone = [o.id for o in (lock.previous,) if o is not None]
        if d.owner_journal is not None:
            # Under the card's key; and under the key of this link that daqctl used before keys were
            # per card (``grpc HOST:PORT Dev1``), so a service upgraded after a crash still knows its own.
            legacy = f"grpc {d.grpc_address} {d.daq.device}"
            for key in (d.device_key, legacy):
                journal = d.owner_journal.nidaqmx_owner(key)
                if journal is not None:
                    gone.append(journal)
        with d._daqmx("claiming the card"):
            self._claim_card(owner, gone)
        if d.owner_journal is not None:
            d.owner_journal.set_nidaqmx_owner(d.device_key, owner.id)
            if d.owner_journal.nidaqmx_owner(legacy) is not None:
                d.owner_journal.set_nidaqmx_owner(legacy, None)  # reclaimed: the card's key speaks for it now
        with d._daqmx("writing the owner record"):
            self._write_record(owner)

    def _claim_card(self, owner: Owner, gone: list[str]) -> None:
        d = self._d
        pb = importlib.import_module("session_pb2")
        utilities = self._session_utilities()
        rid = reservation_id(d.daq.device)
        for old in dict.fromkeys(gone):
            if old != owner.id:
                self._reclaim(old, why="its owner is gone")
        record_task, holder = self.read_record()
        if holder is not None and holder.id != owner.id:
            if not d.take_over:
                raise CardInUse(
                    f"card {d.daq.device} is in use by {holder.describe()} (owner {holder.id!r} on "
                    f"{d.grpc_address}); stop it, or pass --take-over if it is gone",
                    code="daq.in_use",
                )
            log.warning(
                "taking over card %s on %s from %s (--take-over): its generation is aborted and its sessions cleared",
                d.daq.device,
                d.grpc_address,
                holder.describe(),
                extra={"event": "daq.take_over", "previous_owner": holder.id},
            )
            self._reclaim(holder.id, why="--take-over")
        elif record_task is not None and holder is None:
            log.warning("clearing an unreadable owner record of %s", d.daq.device)
            with contextlib.suppress(Exception):
                record_task.close()
        try:
            utilities.Reserve(
                pb.ReserveRequest(reservation_id=rid, client_id=owner.id),
                timeout=RESERVE_WAIT_S,
            )
        except Exception as e:
            grpc = importlib.import_module("grpc")
            code = e.code() if isinstance(e, grpc.Call) else None
            if code == grpc.StatusCode.UNIMPLEMENTED:
                log.warning(
                    "%s has no SessionUtilities reservations: ownership rests on the session names alone",
                    d.grpc_address,
                )
                return
            if code == grpc.StatusCode.DEADLINE_EXCEEDED:
                raise CardInUse(
                    f"card {d.daq.device} is in use by another client: it holds NI reservation {rid!r} on "
                    f"{d.grpc_address} and left no daqctl owner record",
                    code="daq.in_use",
                ) from None
            raise
        d._reserved = True

    def _reclaim(self, old: str, *, why: str) -> None:
        """Clear ``old``'s sessions (its task first, then 0 V through its zero session) and its reservation."""
        d = self._d
        pb = importlib.import_module("session_pb2")
        ao_name, zero_name = session_names(d.daq.device, old)
        ao = d._attach(ao_name)
        zero = d._attach(zero_name)
        if ao is None and zero is None:
            found = False
        else:
            found = True
            log.warning(
                "reclaiming card %s from %s (%s): clearing its task, writing 0 V through its zero session",
                d.daq.device,
                old,
                why,
                extra={"event": "daq.reclaim", "previous_owner": old},
            )
        if ao is not None:
            ao.close()  # ClearTask: aborts it and releases the channels; the card holds its last value
        if zero is not None:
            writer = d._nidaqmx.stream_writers.AnalogMultiChannelWriter(zero.out_stream, auto_start=True)
            writer.verify_array_shape = False
            n = len(zero.ao_channels.channel_names)
            writer.write_one_sample(np.zeros(n), timeout=ZERO_WRITE_TIMEOUT_S)
            zero.close()
        record_task, holder = self.read_record()
        if record_task is not None and holder is not None and holder.id == old:
            record_task.close()
        released = self._session_utilities().Unreserve(
            pb.UnreserveRequest(reservation_id=reservation_id(d.daq.device), client_id=old)
        )
        if found or released.is_unreserved:
            log.info("card %s reclaimed from %s", d.daq.device, old)

    def _write_record(self, owner: Owner) -> None:
        """The well-known session that tells other clients who owns the card."""
        d = self._d
        name = record_session(d.daq.device)
        task = d._nidaqmx.Task(name, grpc_options=d._grpc_options(name, "INITIALIZE_SERVER_SESSION"))
        d._record_task = task
        chan = task.ao_channels.add_ao_voltage_chan(
            f"{d.daq.device}/{d._caps.channels[0]}", min_val=d._caps.min_v, max_val=d._caps.max_v
        )
        chan.description = owner.to_json()

    def owns_card(self) -> bool:
        """Whether the server still grants the driver the card's reservation (``True`` locally)."""
        d = self._d
        if d.link is None or not d._reserved or d.owner is None:
            return d.link is None or d.owner is not None
        pb = importlib.import_module("session_pb2")
        with d._daqmx("asking whether the card is still reserved"):
            answer = self._session_utilities().IsReservedByClient(
                pb.IsReservedByClientRequest(reservation_id=reservation_id(d.daq.device), client_id=d.owner.id)
            )
        return bool(answer.is_reserved)

    def unreserve(self, link_ok: bool) -> bool:
        """Give back NI's reservation, and forget the journal's owner id; ``True`` when nothing was left behind."""
        d = self._d
        if not d._reserved or d.owner is None:
            return True
        d._reserved = False
        try:
            if not link_ok:
                raise ConnectionError("the link is down")
            pb = importlib.import_module("session_pb2")
            self._session_utilities().Unreserve(
                pb.UnreserveRequest(reservation_id=reservation_id(d.daq.device), client_id=d.owner.id)
            )
            if d.owner_journal is not None:
                d.owner_journal.set_nidaqmx_owner(d.device_key, None)
        except Exception:
            log.debug("could not release the reservation", exc_info=True)
            return False
        return True
