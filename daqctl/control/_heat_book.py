"""The coils' heat that outlives the process: restored from its store at attach, written back off the DAQ thread.

:func:`restore_heat` puts a stored document back into the interlocks, cooled by the time since
it was saved; :class:`HeatWriter` stores the heat on a thread of its own, so the DAQ thread
never waits on the disk. See docs/internals/control.md.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from daqctl.drivers.card_state import CardState
from daqctl.errors import DaqctlError
from daqctl.rig import Rig
from daqctl.safety import HeatState, Interlocks
from daqctl.safety.heat import HeatStore, at_budget, decode, device_shift, encode, stored_rig

log = logging.getLogger(__name__)

#: How long the save before a play (and the close) waits for the heat writer's earlier saves, s.
HEAT_DRAIN_S = 15.0


@dataclass(frozen=True)
class Clocks:
    """The three clocks the stored heat is placed on, read at one instant.

    Attributes:
        device_s: The card's clock (the interlocks' time).
        wall_s: The wall clock (the stored document's time).
        mono_s: The machine's monotonic clock, one for every process of this boot.
    """

    device_s: float
    wall_s: float
    mono_s: float


def restore_heat(
    interlocks: Interlocks, document: dict[str, Any], now: Clocks, *, card: CardState | None, outputs_held: bool
) -> None:
    """Put the heat of a stored ``document`` into ``interlocks``, cooled by the time since it was saved.

    A document that cannot be read is taken as every coil at its full budget. ``outputs_held``:
    the card held its last sample after a crash, until the 0 V that ``card`` recorded last (a
    watchdog's) or until now (see :meth:`~daqctl.safety.interlocks.Interlocks.restore`).
    """
    rig = interlocks.rig
    held_until: float | None = None
    try:
        heat = decode(document, rig)
        shift = device_shift(document, now.device_s, wall_s=now.wall_s, mono_s=now.mono_s)
        heat = heat.shifted(shift)
        stored = stored_rig(document)
        if stored != rig.name:
            log.warning(
                "stored heat is rig %s's, not %s's: every coil taken at the hottest coil it names",
                stored,
                rig.name,
                extra={"event": "heat.other_rig", "stored_rig": stored},
            )
        if outputs_held and heat.playing is not None:
            held_until = _zeroed_at(card, heat.playing.start_s, now.device_s, now.device_s - now.wall_s, shift)
    except ValueError as e:
        log.error(
            "stored heat unreadable (%s): every coil taken at its full I²t budget",
            e,
            extra={"event": "heat.unreadable"},
        )
        heat = at_budget(rig, now.device_s)
    interlocks.restore(heat, now.device_s, held_until_s=held_until)
    log.info(
        "coils' heat restored",
        extra={"event": "heat.restored", "i2t_headroom": interlocks.headroom(now.device_s)},
    )


def _zeroed_at(
    card: CardState | None, start_s: float, now_s: float, wall_to_device: float, saved_to_device: float
) -> float:
    """When (device time) the outputs were last recorded at 0 V after ``start_s``; ``now_s`` if not since.

    The record is on the wall clock: it is put on the device clock both as the clock runs
    now and as it ran at the save, and the later of the two is taken (the longer hold).
    """
    zero = card.last_zeroed() if card is not None else None
    if zero is None:
        return now_s
    at = max(zero[0] + wall_to_device, zero[0] + saved_to_device)
    return min(at, now_s) if at >= start_s else now_s


class HeatWriter:
    """Stores the coils' heat in its store on a thread of its own: the DAQ thread never waits on the disk.

    Why: the save right after ``start()`` (the crash bound of the sequence now playing) used to
    run on the DAQ thread with only the prefilled chunks (about 1.3 s of samples) on the card;
    the journal's fsync or its busy timeout (another writer holding it for seconds) then
    starved the stream and the card underflowed, holding a pulse's current. Saves submitted
    here are applied one by one in the order given (a couple per sequence: the queue stays short,
    as the save before each play drains it); :meth:`drain` waits, bounded, until every submitted
    save is done, so a later synchronous save cannot be overwritten by an older one.
    """

    def __init__(self, rig: Rig) -> None:
        self._rig = rig
        #: Where the heat is stored (``None``: nowhere, until :meth:`attach`).
        self.store: HeatStore | None = None
        self._cond = threading.Condition()
        self._pending: collections.deque[Callable[[], None]] = collections.deque()
        self._busy = False
        self._thread: threading.Thread | None = None

    def attach(self, store: HeatStore) -> None:
        """Store the heat in ``store`` from now on."""
        self.store = store

    def save(self, heat: HeatState, now: Clocks, *, required: bool) -> None:
        """Store ``heat`` (device time) on the wall clock.

        ``required`` (before a play): here and now, after the writer's earlier saves, and a
        failure refuses the play. Otherwise the document is made now and stored on the
        writer's thread: whoever calls this (the DAQ thread, mid-stream) never waits on the disk.

        Raises:
            DaqctlError: a required save failed (``heat.store``); nothing was played.
        """
        store = self.store
        if store is None:
            return
        document = encode(heat.shifted(now.wall_s - now.device_s), self._rig, now.wall_s, monotonic_s=now.mono_s)
        if not required:
            self.submit(lambda: store.save(document))
            return
        try:
            if not self.drain(HEAT_DRAIN_S):
                raise TimeoutError(f"an earlier save still waits on the disk after {HEAT_DRAIN_S:g} s")
            store.save(document)
        except Exception as e:
            raise DaqctlError(
                f"cannot store the coils' heat before playing ({e}); nothing was played", code="heat.store"
            ) from e

    def submit(self, save: Callable[[], None]) -> None:
        """Run ``save`` on the writer's thread, after those submitted before it; returns at once."""
        with self._cond:
            self._pending.append(save)
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="daqctl-heat-writer", daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._pending:
                    self._cond.wait()
                save = self._pending.popleft()
                self._busy = True
            try:
                save()
            except Exception:
                log.exception("could not store the coils' heat", extra={"event": "heat.store_failed"})
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        """Wait until every submitted save is done; ``False`` if one is still running after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._pending or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True
