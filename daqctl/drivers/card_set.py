"""Several PCI-6733 played as one card: the card set.

A rig of several cards (``[[daq.cards]]``) plays one compiled buffer whose rows are every card's
channels (``daq.channels``, named ``Dev2/ao3``). :class:`CardSet` is the one
:class:`~daqctl.drivers.base.AnalogOutput` the controller drives: it splits each block by card, gives
each card its own :class:`~daqctl.drivers.base.Timing` (its own channel names, the same rate and
length), starts every slave first (each armed, waiting for the master's start trigger) and the
master last, and stops and zeroes every card whatever another card did. Which backend each card is
(a simulated card, an NI card) is the factory's business (:mod:`daqctl.backends`). How:
docs/internals/drivers.md, "The card set".
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from daqctl.drivers.base import (
    AnalogOutput,
    AnalogOutputBase,
    GenerationAborted,
    GenerationState,
    Timing,
    Volts,
)
from daqctl.drivers.cards import CardRole, card_roles
from daqctl.errors import DaqctlError, DaqError
from daqctl.rig import DaqConfig

__all__ = ["CardFactory", "CardOutputs", "CardSet", "SetCard", "StartReporting"]

log = logging.getLogger(__name__)

#: What one card's outputs are known to be (as the controller's ``Outputs``).
CardOutputs = Literal["zero", "unknown", "driven"]

#: Builds the driver of one card from its part in the set (the backend's choice).
CardFactory = Callable[[CardRole], AnalogOutput]


@runtime_checkable
class StartReporting(Protocol):
    """A card that can tell at which sample of the master's clock its generation started (the simulated card)."""

    def start_sample(self) -> int | None:
        """Sample index on the master's clock of this card's first sample (``None``: it never started)."""
        ...

    def first_driven_sample(self) -> int | None:
        """Sample index on the master's clock of the first sample it played off 0 V (``None``: none)."""
        ...


@dataclass(frozen=True)
class SetCard:
    """One card of the set: its part, its driver, and which rows of the rig's buffer are its own."""

    role: CardRole
    driver: AnalogOutput
    #: Rows of ``daq.channels`` (the compiled buffer) this card plays, in its own channel order.
    rows: tuple[int, ...]

    @property
    def device(self) -> str:
        """The card's DAQmx device name."""
        return self.role.device


class CardSet(AnalogOutputBase):
    """Every card of a rig as one :class:`~daqctl.drivers.base.AnalogOutput` (the master first).

    The base's checks run on the whole block (range, finiteness, the 0 V last sample) before any
    card is written, and each card's driver runs its own again. A failure of any card, in any call,
    stops every card and writes 0 V to every card (the base's failure path calls :meth:`_abort`
    and :meth:`_write_zeros`, which try every card even when one fails); a zero that fails on any
    card is raised naming it, and :meth:`card_outputs` says which are known at 0 V.

    Args:
        daq: The rig's ``[daq]`` table (several cards, or one: then a set of one card).
        make_card: Builds each card's driver from its :class:`~daqctl.drivers.cards.CardRole`
            (``lambda role: NidaqmxDriver(daq, role=role, ...)``, or a simulated card).
    """

    def __init__(self, daq: DaqConfig, make_card: CardFactory) -> None:
        roles = card_roles(daq)
        row_of = {ch: i for i, ch in enumerate(daq.channels)}
        cards = tuple(SetCard(role, make_card(role), tuple(row_of[ch] for ch in role.rig_channels)) for role in roles)
        first = cards[0].driver.capabilities
        super().__init__(
            replace(
                first,
                channels=tuple(daq.channels),
                max_finite_samples=min(c.driver.capabilities.max_finite_samples for c in cards),
                # each card pads its own task; the set's rows are the rig's
                even_channel_count=False,
            )
        )
        self.daq = daq
        self._cards = cards
        self._own_name = {ch: own for c in cards for own, ch in zip(c.role.channels, c.role.rig_channels, strict=True)}
        #: Rows of the configured generation each card plays (indices into the block written).
        self._rows: dict[str, list[int]] = {}
        self._outputs: dict[str, CardOutputs] = {c.device: "unknown" for c in cards}
        self.last_zero_error: str | None = None

    # ---- what the set is made of --------------------------------------------------------

    @property
    def cards(self) -> tuple[SetCard, ...]:
        """Every card, the master first."""
        return self._cards

    @property
    def master(self) -> SetCard:
        """The card whose sample clock and start trigger every other card follows."""
        return self._cards[0]

    @property
    def slaves(self) -> tuple[SetCard, ...]:
        """Every card but the master, in the rig's order."""
        return self._cards[1:]

    def card(self, device: str) -> SetCard:
        """The card named ``device``."""
        for c in self._cards:
            if c.device == device:
                return c
        raise KeyError(device)

    def card_outputs(self) -> dict[str, CardOutputs]:
        """Each card's outputs as the last call that set them left them: ``zero``, ``unknown`` or ``driven``."""
        return dict(self._outputs)

    def output_levels(self) -> dict[str, float]:
        """The voltage each rig channel generates now, from every card that can tell (a simulated card)."""
        out: dict[str, float] = {}
        for c in self._cards:
            levels = getattr(c.driver, "output_levels", None)
            if callable(levels):
                own = levels()
                out.update({rig: own[ch] for ch, rig in zip(c.role.channels, c.role.rig_channels, strict=True)})
        return out

    def start_samples(self) -> dict[str, int | None]:
        """Each card's first sample on the master's clock (``None``: it never started, or the card cannot tell)."""
        out: dict[str, int | None] = {}
        for c in self._cards:
            out[c.device] = c.driver.start_sample() if isinstance(c.driver, StartReporting) else None
        return out

    def cards_status(self) -> list[dict[str, object]]:
        """One entry per card for ``/status`` and the CLI: device, role, state, outputs, start sample."""
        starts = self.start_samples()
        return [
            {
                "device": c.device,
                "role": "master" if c.role.is_master else "slave",
                "state": c.driver.state.value,
                "outputs": self._outputs[c.device],
                "start_sample": starts[c.device],
                "first_driven_sample": (
                    c.driver.first_driven_sample() if isinstance(c.driver, StartReporting) else None
                ),
            }
            for c in self._cards
        ]

    def abort(self) -> None:
        """Stop every card now and write 0 V on every card: each card's own abort does both, each tried.

        One call per card, not an abort and then a second zero (the base class's order): on the
        e-stop path every call to a card is one more round trip before its 0 V.

        Raises:
            DaqError: the abort or its 0 V failed on some card(s), named; the others were stopped and zeroed.
        """
        if self._state is GenerationState.CLOSED:
            return
        self._aborted = True
        try:
            failed = self._every_card("abort", lambda d: d.abort(), zeroes=True)
            if failed:
                raise DaqError(
                    f"0 V was not confirmed on {_names(failed)} (abort: {self.last_zero_error}): "
                    "their outputs are unknown",
                    code="daq.zero",
                )
        finally:
            self._mark_idle()

    # ---- hooks ----------------------------------------------------------------------------

    def clock_s(self) -> float:
        """The master's clock: every card plays on its sample clock."""
        return self.master.driver.clock_s()

    def _samples_generated(self) -> int:
        counts = []
        for c in self._cards:
            if c.device not in self._rows:
                continue
            n = c.driver.generated_count()
            if n is None:
                raise DaqError(f"{c.device} cannot say how many samples it generated", code="daq.state")
            counts.append(n)
        return min(counts) if counts else 0

    def _open(self) -> None:
        opened: list[SetCard] = []
        try:
            for c in self._cards:
                c.driver.open()  # each card writes 0 V first
                opened.append(c)
                self._outputs[c.device] = "zero"
        except BaseException:
            for c in reversed(opened):
                try:
                    c.driver.close()
                except Exception:
                    log.exception("closing %s after a failed open of the card set failed", c.device)
                    self._outputs[c.device] = "unknown"
            raise

    def _close(self) -> None:
        failed = self._every_card("close", lambda d: d.close(), zeroes=True)
        if failed:
            raise DaqError(f"closing the card set failed on {_names(failed)}", code="daq.close")

    def _configure(self, timing: Timing) -> float:
        self._rows = {}
        for c in self._cards:
            rows = [i for i, ch in enumerate(timing.channels) if ch in c.role.rig_channels]
            if not rows:
                continue  # a card none of whose channels the generation drives holds its 0 V
            own = tuple(self._own_name[timing.channels[i]] for i in rows)
            try:
                c.driver.configure(replace(timing, channels=own))
            except DaqctlError as e:
                raise _on_card(c, e) from e
            self._rows[c.device] = rows
        if self.master.device not in self._rows and len(self._rows) > 0 and len(self._cards) > 1:
            # the slaves' clock is the master's: it plays (its channels at 0 V) whenever any card does
            own = self.master.role.channels[:1]
            try:
                self.master.driver.configure(replace(timing, channels=own))
            except DaqctlError as e:
                raise _on_card(self.master, e) from e
            self._rows[self.master.device] = []
        return timing.sample_rate_hz

    def _write(self, block: Volts) -> None:
        for c in self._cards:
            rows = self._rows.get(c.device)
            if rows is None:
                continue
            part = block[rows] if rows else np.zeros((1, block.shape[1]))
            try:
                c.driver.write(np.ascontiguousarray(part))
            except DaqctlError as e:
                raise _on_card(c, e) from e

    def _start(self) -> None:
        playing = [c for c in self._cards if c.device in self._rows]
        slaves = [c for c in playing if not c.role.is_master]
        master = [c for c in playing if c.role.is_master]
        for c in slaves:
            try:
                c.driver.start()  # armed: waits for the master's start trigger
            except DaqctlError as e:
                raise _on_card(c, e) from e
            self._outputs[c.device] = "driven"
        self._check_armed(slaves)
        for c in master:
            try:
                self._outputs[c.device] = "driven"
                c.driver.start()  # its start edge starts every armed slave on the same sample
            except DaqctlError as e:
                raise _on_card(c, e) from e

    def _check_armed(self, slaves: Sequence[SetCard]) -> None:
        """Refuse to start the master unless every slave is armed: a slave armed after it misses the edge."""
        unarmed = [c for c in slaves if c.driver.state is not GenerationState.RUNNING]
        if unarmed:
            states = ", ".join(f"{c.device} ({c.driver.state.value})" for c in unarmed)
            raise DaqError(
                f"the master {self.master.device} was not started: {states} not armed for its start trigger "
                "(a slave started after the master misses it); nothing was played",
                code="daq.start_order",
            )

    def _wait(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for c in self._cards:
            if c.device not in self._rows:
                continue
            try:
                c.driver.wait(max(0.0, deadline - time.monotonic()))
            except GenerationAborted:
                raise
            except DaqctlError as e:
                raise _on_card(c, e) from e
        for c in self._cards:
            if c.device in self._rows:
                self._outputs[c.device] = "zero"  # played to its 0 V last sample

    def _abort(self) -> None:
        # the base class's failure path (a stop, then a zero of its own): each card's abort zeroes it too
        failed = self._every_card("abort", lambda d: d.abort(), zeroes=True)
        if failed:
            raise DaqError(f"abort failed on {_names(failed)}: their outputs are unknown", code="daq.zero")

    def _write_zeros(self) -> None:
        failed = self._every_card("0 V write", lambda d: d.write_zeros(), zeroes=True)
        if failed:
            raise DaqError(
                f"0 V was not written on {_names(failed)}: their outputs hold their last values",
                code="daq.zero",
            )

    def _every_card(self, what: str, action: Callable[[AnalogOutput], None], *, zeroes: bool) -> list[str]:
        """Run ``action`` on every card at once, each tried whatever another did; the devices where it failed.

        One thread a card besides the caller's (the master's): a card whose abort or 0 V write takes
        its whole deadline (a link that stopped answering) delays no other card's 0 V, as on the
        dead-man watchdog's path.
        """
        outcome: dict[str, str | None] = {}

        def run(c: SetCard) -> None:
            if c.driver.state is GenerationState.CLOSED and what != "close":
                outcome[c.device] = "closed"
                return
            try:
                action(c.driver)
            except Exception as e:
                log.error("%s failed on %s: %s", what, c.device, e)
                outcome[c.device] = str(e)
            else:
                outcome[c.device] = None

        others = [
            threading.Thread(target=run, args=(c,), name=f"{what} {c.device}", daemon=True) for c in self._cards[1:]
        ]
        for t in others:
            t.start()
        run(self._cards[0])
        for t in others:
            t.join()
        failed: list[str] = []
        errors: list[str] = []
        for c in self._cards:
            error = outcome.get(c.device, "did not answer")
            if error is not None:
                failed.append(c.device)
                errors.append(f"{c.device}: {error}")
            if zeroes:
                self._outputs[c.device] = "unknown" if error is not None else "zero"
        self.last_zero_error = "; ".join(errors) if errors else None
        return failed


def _names(devices: Sequence[str]) -> str:
    return ", ".join(devices)


def _on_card(card: SetCard, error: DaqctlError) -> DaqctlError:
    """``error`` as raised by one card, its message naming that card (same type, same codes)."""
    if error.message.startswith(f"{card.device}: "):
        return error
    return replace(error, message=f"{card.device}: {error.message}")
