"""Rig configuration: the TOML file describing one setup, validated by pydantic.

Channels, converters, the coils on them, the actuator array and every coil's safety limits, read by the compiler,
the interlocks, the drivers, the simulator and the service. Errors name the key path of each fault.
How: docs/internals/rig.md."""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from daqctl.errors import ConfigError, Problem
from daqctl.rig.physics import PhysicsConfig
from daqctl.rig.planner import PlannerConfig

#: The four stable corners of an MPM in its cavity: the side of the stroke it
#: rests on along x and along y ([DAA2x2] §2.1: "four equilibrium positions").
Corner = Literal["x-y-", "x+y-", "x+y+", "x-y+"]
CORNERS: tuple[str, ...] = ("x-y-", "x+y-", "x+y+", "x-y+")
#: The side of a stroke nobody knows (after a crash): a tracked corner may read ``x?y?``.
UNKNOWN_SIDE = "?"
TRACKED_CORNER_RE = re.compile(r"^x[-+?]y[-+?]$")


def known_corner(corner: str) -> str | None:
    """The corner, or ``None`` while either of its sides is unknown (what ``/status`` shows)."""
    return None if UNKNOWN_SIDE in corner else corner


Axis = Literal["x", "y"]

CHANNEL_RE = re.compile(r"^ao([0-9]|[1-9][0-9])$")
#: A DAQmx device name as NI MAX gives it (``Dev1``, ``PXI1Slot2``, ``cDAQ1Mod1``).
DEVICE_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
#: A channel of a rig of several cards: the card's device name, then its analog output (``Dev2/ao3``),
#: as DAQmx itself names a physical channel.
CARD_CHANNEL_RE = re.compile(r"^(?P<device>[A-Za-z][A-Za-z0-9_]{0,63})/(?P<channel>ao([0-9]|[1-9][0-9]))$")
#: The RTSI bus lines of a PCI card (NI RTSI: eight trigger lines, ``RTSI0``…``RTSI6`` routable, ``RTSI7``
#: the bus clock).
RTSI_LINES: tuple[str, ...] = tuple(f"RTSI{i}" for i in range(7))
RtsiLine = Annotated[str, Field(pattern=r"^RTSI[0-6]$")]
COIL_RE = re.compile(r"^(?P<actuator>[A-Za-z][A-Za-z0-9_]*)\.(?P<axis>[xy])$")

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]

#: A coil carries current, for the pulse-width and duty interlocks, when |I| exceeds this, A.
#: A fixed physical threshold (not scaled by anything the rig declares), so no current above
#: it can hide from those checks; 10 mA is 0.1 % of the converters' 10 A range and 33 codes
#: of the 16-bit card at 1 A/V.
FLOW_THRESHOLD_A = 0.01
#: Largest converter offset a rig may declare, A. With 0 V at its input (every wait, the
#: tail sample of every buffer, every zero and e-stop) a converter still delivers
#: ``offset_a``; beyond the flow threshold that idle current would be a pulse that never
#: ends (100 % duty for ever). A calibrated V→A converter's zero error is well inside it.
MAX_OFFSET_A = FLOW_THRESHOLD_A


#: The PCI-6733's sample clock timebase, Hz: the card makes ``20 MHz / N`` for a whole ``N``
#: (NI 671X/673X specifications; DAQmx, "Clock Frequency Coercion": another rate is coerced).
PCI6733_TIMEBASE_HZ = 20_000_000.0
#: Largest divisor of the 24-bit sample clock counter (slower rates need the 100 kHz timebase).
MAX_TIMEBASE_DIVISOR = 2**24


def timebase_divisor(rate_hz: float, timebase_hz: float = PCI6733_TIMEBASE_HZ) -> int:
    """The divisor DAQmx picks for ``rate_hz``: the nearest whole ``timebase / rate`` (at least 1)."""
    return max(1, round(timebase_hz / rate_hz))


def coerced_rate_hz(rate_hz: float, timebase_hz: float = PCI6733_TIMEBASE_HZ) -> float:
    """The rate the card really makes when asked for ``rate_hz`` (300 kHz → 20 MHz / 67 ≈ 298.5 kHz)."""
    return timebase_hz / timebase_divisor(rate_hz, timebase_hz)


def is_exact_rate(rate_hz: float, timebase_hz: float = PCI6733_TIMEBASE_HZ) -> bool:
    """Whether the card makes ``rate_hz`` itself, without coercing it."""
    return abs(coerced_rate_hz(rate_hz, timebase_hz) - rate_hz) <= 1e-9 * rate_hz


def exact_rates_near(rate_hz: float, timebase_hz: float = PCI6733_TIMEBASE_HZ) -> tuple[float, float]:
    """The card's exact rates just below and just above ``rate_hz`` (``timebase / N``)."""
    n = timebase_hz / rate_hz
    return timebase_hz / math.ceil(n), timebase_hz / max(1, math.floor(n))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CardConfig(_Strict):
    """One card of a rig of several: its DAQmx device name and the analog outputs the rig uses on it."""

    device: Annotated[str, Field(pattern=DEVICE_RE.pattern)]
    channels: list[str] = Field(min_length=1)

    @field_validator("channels")
    @classmethod
    def _channel_names(cls, v: list[str]) -> list[str]:
        return _checked_channels(v)


class SyncConfig(_Strict):
    """How the cards of a rig play as one: which card is the master, and over which RTSI lines.

    The master card's AO sample clock and start trigger reach the other cards over the RTSI bus;
    every other card (a slave) takes its sample clock and its start trigger from them, is started
    first and waits; the master is started last, and its start edge starts every card on the same
    sample clock edge (NI-DAQmx, "Synchronization": AO devices that cannot share one task). With no
    line named, DAQmx routes the master's own terminals (``/Dev1/ao/SampleClock``,
    ``/Dev1/ao/StartTrigger``) over the RTSI cable itself; a named line (``RTSI0``) is exported by the
    master and read by each slave at ``/<slave>/RTSI0``.
    """

    #: The master card's device (default: the first card).
    master: str | None = None
    #: RTSI line carrying the master's AO sample clock, or ``None`` for DAQmx's own route.
    sample_clock_line: RtsiLine | None = None
    #: RTSI line carrying the master's AO start trigger, or ``None`` for DAQmx's own route.
    start_trigger_line: RtsiLine | None = None

    @model_validator(mode="after")
    def _two_lines(self) -> SyncConfig:
        if self.sample_clock_line is not None and self.sample_clock_line == self.start_trigger_line:
            raise ValueError(
                f"sample_clock_line and start_trigger_line are both {self.sample_clock_line}: "
                "one RTSI line carries one signal"
            )
        return self


def _checked_channels(v: list[str]) -> list[str]:
    for ch in v:
        if not CHANNEL_RE.match(ch):
            raise ValueError(f"channel {ch!r} is not an analog output name like 'ao0'")
    if len(set(v)) != len(v):
        raise ValueError("channels must be unique")
    return v


def card_channel(device: str, channel: str) -> str:
    """The rig's name of ``channel`` on card ``device`` in a rig of several cards (``Dev2/ao3``)."""
    return f"{device}/{channel}"


class DaqConfig(_Strict):
    """The analog-output card (an NI PCI-6733 on the lab rigs), or several of them playing as one.

    One card: ``device`` and ``channels`` (``ao0``…). Several: ``[[daq.cards]]``, each with its
    ``device`` and ``channels``, and ``[daq.sync]``; ``channels`` is then every card's channels named
    ``<device>/<channel>`` (``Dev2/ao3``), in card order, which is the order of the rows of a compiled
    buffer; ``device`` is the master's. The rig names its channels one way only: a ``[daq]`` table
    with ``cards`` may not also set ``device`` or ``channels``. Range, resolution and rates are every
    card's (one model).
    """

    device: str = "Dev1"
    model: Literal["PCI-6733"] = "PCI-6733"
    channels: list[str] = Field(default_factory=lambda: [f"ao{i}" for i in range(8)], min_length=1)
    min_v: FiniteFloat = -10.0
    max_v: FiniteFloat = 10.0
    resolution_bits: Annotated[int, Field(ge=8, le=24)] = 16
    max_update_rate_hz: PositiveFloat = 1_000_000.0
    sample_rate_hz: PositiveFloat = 100_000.0
    #: Samples per channel per chunk of a streamed sequence (bounds memory).
    chunk_samples: Annotated[int, Field(ge=1024, le=1_048_576)] = 65_536
    #: The cards of a rig of several (``None``: one card, ``device`` and ``channels``).
    cards: list[CardConfig] | None = Field(default=None, min_length=2)
    #: How the cards play as one (only with ``cards``; default: the first card is the master).
    sync: SyncConfig | None = None

    @model_validator(mode="before")
    @classmethod
    def _one_way_to_name_channels(cls, data: Any) -> Any:
        """With ``cards``, derive ``channels`` and ``device`` (refusing either given as well)."""
        if not isinstance(data, Mapping):
            return data
        if "sync" in data and "cards" not in data:
            raise ValueError("sync: only a rig of several cards ([[daq.cards]]) has a master to follow")
        cards = data.get("cards")
        if cards is None:
            return data
        both = [k for k in ("device", "channels") if k in data]
        if both:
            raise ValueError(
                f"{' and '.join(both)}: a rig of several cards names its channels in [[daq.cards]] only "
                "(each card's device and channels); leave daq." + " and daq.".join(both) + " out"
            )
        if not isinstance(cards, list) or not all(isinstance(c, Mapping) for c in cards):
            return data  # the field's own validation says what is wrong
        devices = [c.get("device") for c in cards]
        for i, dev in enumerate(devices):
            if devices.count(dev) > 1 and devices.index(dev) != i:
                raise ValueError(f"cards[{i}].device: {dev!r} is named by more than one card")
        out = dict(data)
        out["channels"] = [
            card_channel(str(c.get("device")), str(ch)) for c in cards for ch in (c.get("channels") or [])
        ]
        sync = data.get("sync")
        master = sync.get("master") if isinstance(sync, Mapping) else None
        out["device"] = master if isinstance(master, str) else str(cards[0].get("device") if cards else "")
        return out

    @field_validator("channels")
    @classmethod
    def _channel_names(cls, v: list[str]) -> list[str]:
        if v and all(CARD_CHANNEL_RE.match(ch) for ch in v):
            if len(set(v)) != len(v):
                raise ValueError("channels must be unique")
            return v  # derived from [[daq.cards]]: each card's own names were checked there
        return _checked_channels(v)

    @model_validator(mode="after")
    def _cards_distinct(self) -> DaqConfig:
        if self.cards is None:
            return self
        devices = [c.device for c in self.cards]
        if self.sync is not None and self.sync.master is not None and self.sync.master not in devices:
            raise ValueError(f"sync.master: {self.sync.master!r} is not one of the cards ({', '.join(devices)})")
        return self

    @property
    def several_cards(self) -> bool:
        """Whether the rig's channels are on several cards (``[[daq.cards]]``)."""
        return self.cards is not None

    def card_list(self) -> tuple[CardConfig, ...]:
        """Every card, the master first (one card: ``device`` with ``channels``)."""
        if self.cards is None:
            return (CardConfig(device=self.device, channels=list(self.channels)),)
        master = [c for c in self.cards if c.device == self.device]
        return (*master, *(c for c in self.cards if c.device != self.device))

    @property
    def master_device(self) -> str:
        """The card whose sample clock and start trigger the others follow (one card: that card)."""
        return self.device

    def card_of(self, channel: str) -> tuple[str, str]:
        """The card and its own channel name for one of ``channels`` (``Dev2/ao3`` → ``("Dev2", "ao3")``)."""
        m = CARD_CHANNEL_RE.match(channel)
        if self.cards is not None and m is not None:
            return m["device"], m["channel"]
        return self.device, channel

    def sample_clock_source(self, device: str) -> str | None:
        """The terminal a slave card takes its sample clock from (``None`` for the master: its own)."""
        if device == self.device:
            return None
        line = self.sync.sample_clock_line if self.sync else None
        return f"/{device}/{line}" if line else f"/{self.device}/ao/SampleClock"

    def start_trigger_source(self, device: str) -> str | None:
        """The terminal a slave card takes its start trigger from (``None`` for the master: software start)."""
        if device == self.device:
            return None
        line = self.sync.start_trigger_line if self.sync else None
        return f"/{device}/{line}" if line else f"/{self.device}/ao/StartTrigger"

    @model_validator(mode="after")
    def _range_and_rate(self) -> DaqConfig:
        if self.min_v >= self.max_v:
            raise ValueError(f"min_v ({self.min_v}) must be below max_v ({self.max_v})")
        if self.sample_rate_hz > self.max_update_rate_hz:
            raise ValueError(
                f"sample_rate_hz {self.sample_rate_hz:g} exceeds the card's "
                f"max_update_rate_hz {self.max_update_rate_hz:g}"
            )
        # What is checked must be what plays: DAQmx would coerce a rate the timebase cannot
        # divide down to, and every pulse would then last longer (or shorter), with another I²t,
        # than the interlocks judged. So such a rate is refused here, naming the ones it can make.
        rate = self.sample_rate_hz
        slowest = PCI6733_TIMEBASE_HZ / MAX_TIMEBASE_DIVISOR
        if rate < slowest:
            raise ValueError(
                f"sample_rate_hz {rate:g} is below the slowest rate of the {self.model}'s "
                f"{PCI6733_TIMEBASE_HZ / 1e6:g} MHz sample clock timebase ({slowest:.6g} Hz)"
            )
        if not is_exact_rate(rate):
            below, above = exact_rates_near(rate)
            raise ValueError(
                f"sample_rate_hz {rate:g} is not a rate the {self.model} makes: its sample clock is "
                f"{PCI6733_TIMEBASE_HZ / 1e6:g} MHz / N for a whole N (DAQmx would play "
                f"{coerced_rate_hz(rate):.6g} Hz instead); the nearest it makes are "
                f"{below:.9g} Hz (N = {round(PCI6733_TIMEBASE_HZ / below)}) and "
                f"{above:.9g} Hz (N = {round(PCI6733_TIMEBASE_HZ / above)})"
            )
        return self

    @property
    def lsb_v(self) -> float:
        """One code step of the DAC: (max_v - min_v) / 2**bits (305 µV on the PCI-6733)."""
        return (self.max_v - self.min_v) / float(2**self.resolution_bits)


class ConverterConfig(_Strict):
    """A voltage-to-current converter fed by one channel: I = gain·V + offset."""

    channel: str
    gain_a_per_v: FiniteFloat = 1.0
    #: Current delivered with 0 V at the input, A (|offset_a| ≤ MAX_OFFSET_A).
    offset_a: FiniteFloat = 0.0
    max_current_a: Annotated[float, Field(gt=0, le=10.0, allow_inf_nan=False)] = 10.0
    #: First-order lag of the converter's output current, ms: the simulator models it, and the
    #: interlocks derive each coil's default minimum off-time from it (``min_off_ms``).
    lag_ms: Annotated[float, Field(ge=0, le=100.0, allow_inf_nan=False)] = 0.0

    @field_validator("gain_a_per_v")
    @classmethod
    def _gain_nonzero(cls, v: float) -> float:
        if v == 0:
            raise ValueError("gain_a_per_v must not be zero")
        return v

    @field_validator("offset_a")
    @classmethod
    def _offset_bounded(cls, v: float) -> float:
        if abs(v) > MAX_OFFSET_A:
            raise ValueError(
                f"offset {v:g} A is beyond ±{MAX_OFFSET_A:g} A: with 0 V at its input (every wait, zero and "
                f"e-stop) the converter would drive {abs(v):g} A, above the {FLOW_THRESHOLD_A:g} A at which a coil "
                "counts as carrying current; calibrate the converter's zero"
            )
        return v

    def volts_for(self, current_a: float) -> float:
        """Voltage the card must output for the converter to deliver ``current_a``."""
        return (current_a - self.offset_a) / self.gain_a_per_v

    def amps_for(self, volts: float) -> float:
        """Current the converter delivers for ``volts`` at its input."""
        return self.gain_a_per_v * volts + self.offset_a


class CoilLimits(_Strict):
    """Safety limits of one coil (the PCB wires under one MPM along one axis)."""

    max_current_a: Annotated[float, Field(gt=0, le=10.0, allow_inf_nan=False)] = 10.0
    max_pulse_ms: PositiveFloat = 100.0
    #: Thermal budget of the leaky I²t accumulator, A²·s.
    i2t_budget_a2s: PositiveFloat = 100.0
    #: Cooling time constant of the accumulator, s.
    cooling_tau_s: PositiveFloat = 5.0
    duty_window_s: PositiveFloat = 1.0
    #: Largest fraction of any ``duty_window_s`` window with current flowing.
    max_duty: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] = 0.6
    #: A gap in a coil's current shorter than this does not end its pulse (pulse width, duty), ms.
    #: ``None``: derived from the converter's lag (:meth:`Rig.min_off_floor_ms`), which is also
    #: the least a rig may set.
    min_off_ms: Annotated[float, Field(ge=0, le=10_000.0, allow_inf_nan=False)] | None = None


class CoilLimitsOverride(_Strict):
    """Per-coil overrides of the rig's default limits (unset fields inherit)."""

    max_current_a: Annotated[float, Field(gt=0, le=10.0, allow_inf_nan=False)] | None = None
    max_pulse_ms: PositiveFloat | None = None
    i2t_budget_a2s: PositiveFloat | None = None
    cooling_tau_s: PositiveFloat | None = None
    duty_window_s: PositiveFloat | None = None
    max_duty: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] | None = None
    min_off_ms: Annotated[float, Field(ge=0, le=10_000.0, allow_inf_nan=False)] | None = None


class CoilConfig(_Strict):
    """One coil ``<actuator>.<axis>``, wired to a channel with a sign, or unwired."""

    name: str
    #: ``None`` leaves the coil unwired: a sequence that uses it is refused.
    channel: str | None = None
    #: +1: positive channel current pushes the MPM towards +axis; -1: reversed wiring.
    sign: Literal[1, -1] = 1
    limits: CoilLimitsOverride | None = None

    @field_validator("name")
    @classmethod
    def _coil_name(cls, v: str) -> str:
        if not COIL_RE.match(v):
            raise ValueError(f"coil name {v!r} must be '<actuator>.<axis>' such as 'A1.x'")
        return v

    @property
    def actuator(self) -> str:
        """Actuator id this coil drives (``A1`` for ``A1.x``)."""
        return self.name.split(".", 1)[0]

    @property
    def axis(self) -> Axis:
        """Axis this coil drives its MPM along."""
        return "x" if self.name.endswith(".x") else "y"


class ActuatorConfig(_Strict):
    """One EDA of the array: its id, the centre of its cavity, its MPM's initial corner."""

    id: Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_]*$")]
    position_mm: tuple[FiniteFloat, FiniteFloat]
    initial_corner: Corner = "x-y-"


class ArrayConfig(_Strict):
    """The actuator array: pitch between EDAs and the EDAs in rig order."""

    pitch_mm: PositiveFloat
    actuators: list[ActuatorConfig] = Field(min_length=1)
    #: Smallest current assumed to switch an MPM when the compiler tracks corners through
    #: raw pulses and ramps ([DAA2x2] Fig. 9: 1.5 A is the minimum that moves it along x).
    switch_current_a: Annotated[float, Field(gt=0, le=10.0, allow_inf_nan=False)] = 1.5


class Rig(_Strict):
    """One setup: card, converters, actuator array, coils and limits."""

    name: str
    description: str = ""
    daq: DaqConfig = Field(default_factory=DaqConfig)
    converters: list[ConverterConfig] = Field(min_length=1)
    array: ArrayConfig
    coils: list[CoilConfig] = Field(min_length=1)
    limits: CoilLimits = Field(default_factory=CoilLimits)
    physics: PhysicsConfig | None = None
    #: How trajectories are planned (step table, object, reachable area): :mod:`daqctl.rig.planner`.
    planner: PlannerConfig | None = None

    @model_validator(mode="after")
    def _cross_check(self) -> Rig:
        problems: list[str] = []
        channels = set(self.daq.channels)
        conv_channels = [c.channel for c in self.converters]
        for i, ch in enumerate(conv_channels):
            if ch not in channels:
                problems.append(f"converters[{i}].channel: {ch!r} is not one of daq.channels")
            if conv_channels.count(ch) > 1 and conv_channels.index(ch) == i:
                problems.append(f"converters[{i}].channel: more than one converter on {ch!r}")
        ids = [a.id for a in self.array.actuators]
        for i, a in enumerate(ids):
            if ids.count(a) > 1 and ids.index(a) == i:
                problems.append(f"array.actuators[{i}].id: duplicate actuator {a!r}")
        names = [c.name for c in self.coils]
        for i, coil in enumerate(self.coils):
            if names.count(coil.name) > 1 and names.index(coil.name) == i:
                problems.append(f"coils[{i}].name: duplicate coil {coil.name!r}")
            if coil.actuator not in ids:
                problems.append(f"coils[{i}].name: actuator {coil.actuator!r} is not in array.actuators")
            if coil.channel is not None:
                if coil.channel not in channels:
                    problems.append(f"coils[{i}].channel: {coil.channel!r} is not one of daq.channels")
                elif coil.channel not in conv_channels:
                    problems.append(f"coils[{i}].channel: no converter is configured on {coil.channel!r}")
        if not problems:
            problems += self._min_off_floors()
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _min_off_floors(self) -> list[str]:
        """A declared ``min_off_ms`` below the floor its converter's lag sets (0 would turn gap bridging off)."""
        problems = []
        for i, coil in enumerate(self.coils):
            declared = self.coil_limits(coil.name).min_off_ms
            floor = self.min_off_floor_ms(coil.name)
            if declared is None or declared >= floor - 1e-9:
                continue
            own = coil.limits is not None and coil.limits.min_off_ms is not None
            loc = f"coils[{i}].limits.min_off_ms" if own else "limits.min_off_ms"
            assert coil.channel is not None  # an unwired coil's floor is 0
            conv = self.converter_by_channel[coil.channel]
            problems.append(
                f"{loc}: {declared:g} ms is below the {floor:.4g} ms floor of coil {coil.name}: its converter's "
                f"{conv.lag_ms:g} ms lag takes lag_ms·ln((I_max + |offset_a|) / {FLOW_THRESHOLD_A * 1e3:g} mA) "
                f"to bring {self.coil_limits(coil.name).max_current_a:g} A under the flow threshold, so a shorter gap "
                "does not end a pulse (leave min_off_ms out to use the floor)"
            )
        return problems

    # ---- look-ups used everywhere -------------------------------------------------

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Rig:
        """A copy with ``update`` applied; the cached look-ups are dropped so they follow the update."""
        copy = super().model_copy(update=update, deep=deep)
        for name in _CACHED_LOOKUPS:
            copy.__dict__.pop(name, None)
        return copy

    @cached_property
    def coil_by_name(self) -> dict[str, CoilConfig]:
        """Coils by name, in rig order."""
        return {c.name: c for c in self.coils}

    @cached_property
    def converter_by_channel(self) -> dict[str, ConverterConfig]:
        """Converters by the channel that feeds them."""
        return {c.channel: c for c in self.converters}

    @cached_property
    def actuator_ids(self) -> list[str]:
        """Actuator ids in rig order (the default return order of a step)."""
        return [a.id for a in self.array.actuators]

    @cached_property
    def channel_index(self) -> dict[str, int]:
        """Row of each channel in a compiled buffer (the order of ``daq.channels``)."""
        return {ch: i for i, ch in enumerate(self.daq.channels)}

    def coils_on_channel(self, channel: str) -> list[CoilConfig]:
        """Every coil wired (in series) to ``channel``."""
        return [c for c in self.coils if c.channel == channel]

    def coil_limits(self, name: str) -> CoilLimits:
        """Effective limits of a coil: rig defaults, its overrides, and its converter's maximum."""
        coil = self.coil_by_name[name]
        merged: dict[str, Any] = self.limits.model_dump()
        if coil.limits is not None:
            merged.update(coil.limits.model_dump(exclude_none=True))
        if coil.channel is not None:
            conv = self.converter_by_channel[coil.channel]
            merged["max_current_a"] = min(merged["max_current_a"], conv.max_current_a)
        return CoilLimits(**merged)

    def min_off_ms(self, name: str) -> float:
        """A coil's minimum off-time: a gap in its current shorter than this does not end a pulse, ms.

        The rig's ``min_off_ms`` if it sets one (never below :meth:`min_off_floor_ms`: the rig
        is refused otherwise), else that floor.
        """
        limits = self.coil_limits(name)
        if limits.min_off_ms is not None:
            return limits.min_off_ms
        return self.min_off_floor_ms(name)

    def min_off_floor_ms(self, name: str) -> float:
        """The shortest gap that can end a pulse of this coil, set by its converter's first-order lag, ms.

        Once the card leaves a level ``I``, the lagged current settles on the idle current ``I₀``
        (the converter's offset, 0 V in) as ``i(t) − I₀ = (I − I₀)·exp(−t/τ)``: it is under the
        flow threshold after ``τ·ln(|I − I₀| / FLOW_THRESHOLD_A)``, at worst
        ``τ·ln((I_max + |I₀|) / FLOW_THRESHOLD_A)`` (3.45 ms for τ = 0.5 ms, 10 A and no offset).
        Through a shorter gap the coil never stops carrying current, so two pulses either
        side of it are one.
        """
        coil = self.coil_by_name[name]
        if coil.channel is None:
            return 0.0
        conv = self.converter_by_channel[coil.channel]
        worst_a = self.coil_limits(name).max_current_a + abs(conv.offset_a)
        return conv.lag_ms * math.log(max(worst_a / FLOW_THRESHOLD_A, 1.0))

    def initial_corners(self) -> dict[str, str]:
        """Each MPM's corner at power-up, as declared in the rig."""
        return {a.id: a.initial_corner for a in self.array.actuators}


_CACHED_LOOKUPS = ("coil_by_name", "converter_by_channel", "actuator_ids", "channel_index")


def format_loc(loc: tuple[int | str, ...]) -> str:
    """A pydantic location as a key path: ``("coils", 3, "channel")`` → ``coils[3].channel``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def validation_problems(err: ValidationError) -> list[Problem]:
    """Turn a pydantic error into located problems (``coils[3].channel: …``)."""
    problems = []
    for e in err.errors():
        loc = format_loc(tuple(p for p in e["loc"] if not (isinstance(p, str) and p.startswith("function-"))))
        msg = e["msg"].removeprefix("Value error, ")
        value = e.get("input")
        if not isinstance(value, (int, float, str, bool)) or isinstance(value, dict):
            value = None
        problems.append(Problem(loc=loc, message=msg, value=value))
    return problems


def load_rig_text(text: str, source: str = "<rig>") -> Rig:
    """Parse and validate a rig from TOML text.

    Raises:
        ConfigError: with one problem per fault, each naming the key path.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(
            f"{source}: not valid TOML: {e}", [Problem(loc="", message=f"not valid TOML: {e}")], code="config.toml"
        ) from None
    try:
        return Rig.model_validate(data)
    except ValidationError as e:
        problems = validation_problems(e)
        raise ConfigError(
            f"{source}: invalid rig ({len(problems)} problem(s))", problems, code="config.invalid"
        ) from None


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig TOML file.

    Raises:
        ConfigError: the file is missing, not TOML, or invalid (key path and reason).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{p}: cannot read rig file: {e.strerror}", code="config.io") from None
    return load_rig_text(text, str(p))
