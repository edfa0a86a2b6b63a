"""Expansion: a sequence's items into blocks of segments, tracking every MPM's corner.

A ``step`` expands as in [DAA2x2] Fig. 3 / Fig. 7 (repositioning pulses, one driving
pulse, one return pulse per actuator); its repetitions after the first that start from
a fixed point of the corners are one block however often they repeat. See
``docs/internals/sequences.md``.
"""

from __future__ import annotations

from collections.abc import Iterator

from daqctl.errors import Problem
from daqctl.rig import UNKNOWN_SIDE, Rig
from daqctl.sequences._segments import PULSE_KINDS, Block, Segment, SegmentKind, side
from daqctl.sequences.document import HomeItem, PulseItem, RampItem, Sequence, StepItem, WaitItem, WindowItem

#: Longest sequence accepted, s (a typo of a few zeros should not book the rig for a year).
MAX_SEQUENCE_S = 24 * 3600.0
#: Samples of 0 V appended after the last item.
TAIL_SAMPLES = 1


class _Repetition:
    """Collects one repetition's segments (starts from the repetition's start), moving ``corners`` as it goes."""

    def __init__(self, corners: dict[str, str], settle_n: int) -> None:
        self.corners = corners
        self.settle_n = settle_n
        self.segments: list[Segment] = []
        self.n = 0

    def add(
        self,
        n: int,
        idx: int,
        kind: SegmentKind,
        currents: dict[str, tuple[float, float]],
        actuator: str | None = None,
        switches: tuple[tuple[str, str, str], ...] = (),
    ) -> None:
        s = Segment(self.n, n, idx, kind, currents, actuator, switches)
        s.apply(self.corners)
        self.segments.append(s)
        self.n += n
        # settle_ms: 0 A after each pulse of a step (driving, each return, each repositioning).
        if self.settle_n and kind in PULSE_KINDS and kind != "pulse":
            self.segments.append(Segment(self.n, self.settle_n, idx, "settle", {}))
            self.n += self.settle_n


class Expansion:
    """One pass over a sequence's items, yielding their blocks in time order.

    The corners are those the blocks yielded so far leave: a step's repositioning and holding
    decisions read them. Item-level problems (unknown actuators, bad timing) go to ``problems``.
    """

    def __init__(self, rig: Rig, sequence: Sequence, initial_corners: dict[str, str], problems: list[Problem]) -> None:
        self.rig = rig
        self.sequence = sequence
        self.sample_rate_hz = rig.daq.sample_rate_hz
        self.problems = problems
        self.corners = dict(initial_corners)
        self.pos = 0
        self.pulse_n = self._samples(sequence.pulse_ms, "pulse_ms")
        self.settle_n = 0 if sequence.settle_ms == 0 else self._samples(sequence.settle_ms, "settle_ms")

    def blocks(self) -> Iterator[Block]:
        """Every item's blocks, then the 0 V tail; stops at the first item past :data:`MAX_SEQUENCE_S`."""
        for idx, item in enumerate(self.sequence.items):
            loc = f"items[{idx}]"
            if isinstance(item, StepItem):
                yield from self._step_blocks(item, idx, loc)
            elif isinstance(item, PulseItem):
                yield self._pulse(item, idx, loc)
            elif isinstance(item, RampItem):
                yield self._ramp(item, idx, loc)
            elif isinstance(item, HomeItem):
                rep = self._home(self._repetition(), item, idx, self._return_order(item, loc))
                yield self._block(rep, idx)
            elif isinstance(item, WindowItem):
                if self._window_readable(item, loc):
                    yield self._block(self._window(self._repetition(), item, idx), idx)
            elif isinstance(item, WaitItem):
                rep = self._repetition()
                rep.add(self._samples(item.ms, f"{loc}.ms"), idx, "wait", {})
                yield self._block(rep, idx)
            if self.pos / self.sample_rate_hz > MAX_SEQUENCE_S:
                self.problems.append(
                    Problem(
                        loc=loc,
                        message=f"the sequence is longer than {MAX_SEQUENCE_S / 3600:g} h",
                        limit=MAX_SEQUENCE_S,
                    )
                )
                return
        tail = self._repetition()
        tail.add(TAIL_SAMPLES, -1, "tail", {})
        yield self._block(tail, -1)

    def _repetition(self) -> _Repetition:
        return _Repetition(self.corners, self.settle_n)

    def _block(self, rep: _Repetition, idx: int, repeat: int = 1) -> Block:
        b = Block(self.pos, rep.n, repeat, idx, tuple(rep.segments))
        self.pos += b.n
        return b

    def _samples(self, ms: float, loc: str) -> int:
        exact = ms * self.sample_rate_hz / 1000.0
        n = round(exact)
        if abs(exact - n) > 1e-6 * max(1.0, exact) or n < 1:
            self.problems.append(
                Problem(
                    loc=loc,
                    message=f"{ms:g} ms is not a whole number of samples at {self.sample_rate_hz:g} Hz ({exact:g})",
                    value=ms,
                )
            )
            return max(n, 1)
        return n

    # ---- raw pulses and ramps ----------------------------------------------------------

    def _raw_switches(self, coils: list[str], current: float) -> tuple[tuple[str, str, str], ...]:
        # A raw pulse or ramp is assumed to switch an MPM when it reaches the rig's switching
        # current ([DAA2x2] Fig. 9: 1.5 A is the least that moves it along x).
        if abs(current) < self.rig.array.switch_current_a:
            return ()
        to_side = "+" if current > 0 else "-"
        return tuple(
            (act, axis, to_side)
            for act, _, axis in (c.partition(".") for c in coils)
            if act in self.corners and axis in ("x", "y")
        )

    def _pulse(self, item: PulseItem, idx: int, loc: str) -> Block:
        rep = self._repetition()
        n = self.pulse_n if item.width_ms is None else self._samples(item.width_ms, f"{loc}.width_ms")
        currents = {c: (item.current_a, item.current_a) for c in item.coils}
        rep.add(n, idx, "pulse", currents, switches=self._raw_switches(item.coils, item.current_a))
        return self._block(rep, idx)

    def _ramp(self, item: RampItem, idx: int, loc: str) -> Block:
        rep = self._repetition()
        n = self._samples(item.ms, f"{loc}.ms")
        if n < 2:
            self.problems.append(
                Problem(
                    loc=f"{loc}.ms",
                    message=f"a ramp's first and last sample are its end points: {item.ms:g} ms at "
                    f"{self.sample_rate_hz:g} Hz is a single sample",
                    value=item.ms,
                )
            )
            n = 2
        peak = item.to_a if abs(item.to_a) >= abs(item.from_a) else item.from_a
        currents = {c: (item.from_a, item.to_a) for c in item.coils}
        rep.add(n, idx, "ramp", currents, switches=self._raw_switches(item.coils, peak))
        return self._block(rep, idx)

    # ---- displacement steps and homing ([DAA2x2]) --------------------------------------

    def _step_blocks(self, item: StepItem, idx: int, loc: str) -> Iterator[Block]:
        """A step's repetitions: the first, then each until the corners reach a fixed point of it."""
        order = self._return_order(item, loc)
        if not self._corners_known(item, loc):
            return
        yield self._block(self._step(self._repetition(), item, idx, order), idx)
        left = item.repeat - 1
        while left > 0:
            before = dict(self.corners)
            rep = self._step(self._repetition(), item, idx, order)
            if self.corners == before:
                # The corners this repetition starts from are a fixed point of it: every
                # further repetition is this one again.
                yield self._block(rep, idx, left)
                left = 0
            else:
                yield self._block(rep, idx)
                left -= 1

    def _step(self, rep: _Repetition, item: StepItem, idx: int, order: list[str]) -> _Repetition:
        """One repetition of a displacement step, from the corners ``rep`` tracks."""
        corners = rep.corners
        pulse_n = self.pulse_n
        actuators = self.rig.actuator_ids
        ax = item.axis
        other = "y" if ax == "x" else "x"
        to_side = item.direction
        from_side = "-" if to_side == "+" else "+"
        back_a = item.return_a if from_side == "+" else -item.return_a
        drive_a = item.driving_a if to_side == "+" else -item.driving_a
        # Before a step every MPM must rest on the side it leaves from; one on the other side
        # is brought back alone (as in a return phase) so the plate stays.
        for a in order:
            if side(corners[a], ax) != from_side:
                rep.add(pulse_n, idx, "reposition", {f"{a}.{ax}": (back_a, back_a)}, a, ((a, ax, from_side),))
        # Driving pulse on every actuator together ([DAA2x2] Fig. 3b); the holding current
        # pushes each MPM against the wall it rests on along the other axis, so it slides along
        # that straight wall ([DAA2x2] §2.1).
        currents: dict[str, tuple[float, float]] = {f"{a}.{ax}": (drive_a, drive_a) for a in actuators}
        if item.holding_a > 0:
            for a in actuators:
                h = item.holding_a if side(corners[a], other) == "+" else -item.holding_a
                currents[f"{a}.{other}"] = (h, h)
        rep.add(pulse_n, idx, "driving", currents, switches=tuple((a, ax, to_side) for a in actuators))
        if not item.skip_return:
            # Return phase: each MPM alone ([DAA2x2] Fig. 3c–d), the others hold the plate.
            for a in order:
                rep.add(pulse_n, idx, "return", {f"{a}.{ax}": (back_a, back_a)}, a, ((a, ax, from_side),))
        return rep

    def _window_readable(self, item: WindowItem, loc: str) -> bool:
        """Whether every move's actuators are the rig's and every side the window needs is known."""
        ok = True
        for m, move in enumerate(item.moves):
            bad = [a for a in move.actuators if a not in self.corners]
            if bad:
                self.problems.append(
                    Problem(loc=f"{loc}.moves[{m}].actuators", message=f"unknown actuator(s) {', '.join(bad)}")
                )
                ok = False
                continue
            other = "y" if move.axis == "x" else "x"
            unknown = [
                a
                for a in move.actuators
                if side(self.corners[a], move.axis) == UNKNOWN_SIDE
                or (move.holding_a > 0 and side(self.corners[a], other) == UNKNOWN_SIDE)
            ]
            if unknown:
                self.problems.append(
                    Problem(
                        loc=f"{loc}.moves[{m}]",
                        message=f"the corner of {', '.join(unknown)} is not known (as after a crash): home the MPMs "
                        'first with an item {"type": "home", "corner": "x-y-"}, or give "initial_corners"',
                        value=",".join(unknown),
                        kind="corners",
                    )
                )
                ok = False
        return ok

    def _window(self, rep: _Repetition, item: WindowItem, idx: int) -> _Repetition:
        """One pulse window: each move a step of its own MPMs, their driving pulses together.

        Repositionings and returns are paired across the moves: the k-th pulse of every move in
        one segment (each MPM alone under its own object, which the object's other MPMs hold).
        """
        corners = rep.corners
        pulse_n = self.pulse_n
        repositions: list[list[tuple[str, float, tuple[str, str, str]]]] = []
        returns: list[list[tuple[str, float, tuple[str, str, str]]]] = []
        driving: dict[str, tuple[float, float]] = {}
        driven: list[tuple[str, str, str]] = []
        for move in item.moves:
            ax = move.axis
            other = "y" if ax == "x" else "x"
            from_side = "-" if move.direction == "+" else "+"
            back_a = item.return_a if from_side == "+" else -item.return_a
            drive_a = move.driving_a if move.direction == "+" else -move.driving_a
            repositions.append(
                [(f"{a}.{ax}", back_a, (a, ax, from_side)) for a in move.actuators if side(corners[a], ax) != from_side]
            )
            returns.append([(f"{a}.{ax}", back_a, (a, ax, from_side)) for a in move.actuators])
            for a in move.actuators:
                driving[f"{a}.{ax}"] = (drive_a, drive_a)
                if move.holding_a > 0:
                    h = move.holding_a if side(corners[a], other) == "+" else -move.holding_a
                    driving[f"{a}.{other}"] = (h, h)
                driven.append((a, ax, move.direction))
        for k in range(max((len(r) for r in repositions), default=0)):
            pulses = [r[k] for r in repositions if k < len(r)]
            rep.add(
                pulse_n, idx, "reposition", {c: (i, i) for c, i, _ in pulses}, None, tuple(sw for _, _, sw in pulses)
            )
        rep.add(pulse_n, idx, "driving", driving, switches=tuple(driven))
        for k in range(max(len(r) for r in returns)):
            pulses = [r[k] for r in returns if k < len(r)]
            rep.add(pulse_n, idx, "return", {c: (i, i) for c, i, _ in pulses}, None, tuple(sw for _, _, sw in pulses))
        return rep

    def _corners_known(self, item: StepItem, loc: str) -> bool:
        """Whether every side this step needs is known; if not, say which MPMs and how to home them."""
        ax = item.axis
        other = "y" if ax == "x" else "x"
        unknown = [
            a
            for a in self.rig.actuator_ids
            if side(self.corners[a], ax) == UNKNOWN_SIDE
            or (item.holding_a > 0 and side(self.corners[a], other) == UNKNOWN_SIDE)
        ]
        if unknown:
            self.problems.append(
                Problem(
                    loc=loc,
                    message=(
                        f"the corner of {', '.join(unknown)} is not known (as after a crash): a step needs it "
                        'to choose its return and holding currents; home the MPMs first with an item {"type": '
                        '"home", "corner": "x-y-"} before the step (any corner), or give "initial_corners"'
                    ),
                    value=",".join(unknown),
                    kind="corners",
                )
            )
        return not unknown

    def _home(self, rep: _Repetition, item: HomeItem, idx: int, order: list[str]) -> _Repetition:
        """Every MPM to ``item.corner``: a return pulse along x, then along y, each MPM alone."""
        corners = rep.corners
        for a in order:
            for axis in ("x", "y"):
                to_side = side(item.corner, axis)
                coil = self.rig.coil_by_name.get(f"{a}.{axis}")
                if coil is None or coil.channel is None:
                    # Nothing can move it along this axis: it must already rest on that side.
                    if side(corners[a], axis) != to_side:
                        self.problems.append(
                            Problem(
                                loc=f"items[{idx}].corner",
                                message=(
                                    f"{a} cannot be brought to {axis}{to_side}: it has no wired {axis} coil and "
                                    f"rests on {axis}{side(corners[a], axis)}"
                                ),
                                value=item.corner,
                                kind="corners",
                            )
                        )
                    continue
                i = item.return_a if to_side == "+" else -item.return_a
                rep.add(self.pulse_n, idx, "home", {f"{a}.{axis}": (i, i)}, a, ((a, axis, to_side),))
        return rep

    def _return_order(self, item: StepItem | HomeItem, loc: str) -> list[str]:
        actuators = self.rig.actuator_ids
        order = item.return_order or actuators
        bad = [a for a in order if a not in actuators]
        if bad or sorted(order) != sorted(actuators):
            self.problems.append(
                Problem(
                    loc=f"{loc}.return_order",
                    message=(
                        f"unknown actuator(s) {', '.join(bad)}"
                        if bad
                        else f"must list every actuator once ({', '.join(actuators)})"
                    ),
                    value=",".join(order),
                )
            )
            return actuators
        return order
