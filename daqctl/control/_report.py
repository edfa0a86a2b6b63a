"""What the controller reports: a sequence's summary, and the rig's state for ``GET /status``.

Built from what the controller tracks (the corners book, the interlocks, the outputs) and, on
the simulator, what the plant says; nothing here changes any of it.
"""

from __future__ import annotations

from typing import Any, Protocol

from daqctl.control._corners import public
from daqctl.drivers.base import AnalogOutput
from daqctl.drivers.card_set import CardSet
from daqctl.drivers.cards import card_roles
from daqctl.models import CardReport, PlateMotion, SequenceSummary
from daqctl.rig import Rig
from daqctl.safety import CheckedSequence, Interlocks


class Plant(Protocol):
    """What the controller reads from a simulated plant (the physics of array and plate)."""

    def plate_pose(self) -> tuple[float, float, float]:
        """True plate pose: x, y (µm) and turn about z (mrad) since it started, in one read."""
        ...

    def corners(self) -> dict[str, str]:
        """Each simulated MPM's corner."""
        ...


def summary_of(
    checked: CheckedSequence,
    *,
    corners: dict[str, str],
    plant: Plant | None,
    outcome: str | None,
    plate: dict[str, Any] | None,
    estop_latched: bool | None,
    cards: list[dict[str, Any]] | None = None,
) -> SequenceSummary:
    """The summary of a checked (or played) sequence; ``corners``: the tracked ones, final unless it completed."""
    s = checked.compiled.summary
    return SequenceSummary(
        duration_s=s.duration_s,
        samples_per_channel=s.samples_per_channel,
        sample_rate_hz=s.sample_rate_hz,
        pulse_count=s.pulse_count,
        ramp_count=s.ramp_count,
        step_count=s.step_count,
        channels=list(s.channels),
        peak_current_a=s.peak_current_a,
        i2t_headroom={k: round(v, 6) for k, v in checked.i2t_headroom.items()},
        duty_peak={k: round(v, 6) for k, v in checked.duty_peak.items()},
        initial_corners=public(s.initial_corners),
        final_corners=public(s.final_corners if outcome in (None, "completed") else corners),
        outcome=outcome,
        plate=PlateMotion.model_validate(plate) if plate is not None else None,
        simulated_corners=plant.corners() if plant is not None else None,
        estop_latched=estop_latched,
        cards=[CardReport.model_validate(c) for c in cards] if cards is not None else None,
    )


def cards_of(rig: Rig, driver: AnalogOutput | None) -> list[dict[str, Any]] | None:
    """Each card of a rig of several, the master first (``None``: one card); with ``driver``, as it is now.

    Without a driver (validate: nothing is played) each card's part alone; with the card set that
    played, each card's start sample on the master's clock and its own outputs.
    """
    if not rig.daq.several_cards:
        return None
    now = {c["device"]: c for c in driver.cards_status()} if isinstance(driver, CardSet) else {}
    out: list[dict[str, Any]] = []
    for role in card_roles(rig.daq):
        card: dict[str, Any] = {
            "device": role.device,
            "role": "master" if role.is_master else "slave",
            "channels": list(role.rig_channels),
        }
        if role.device in now:
            card["start_sample"] = now[role.device]["start_sample"]
            card["first_driven_sample"] = now[role.device]["first_driven_sample"]
            card["outputs"] = now[role.device]["outputs"]
        out.append(card)
    return out


def cards_status(driver: AnalogOutput) -> list[dict[str, Any]] | None:
    """Each card's device, role, state and outputs for ``/status`` (``None``: one card)."""
    if not isinstance(driver, CardSet):
        return None
    return [{k: c[k] for k in ("device", "role", "state", "outputs")} for c in driver.cards_status()]


def status_of(
    rig_name: str,
    interlocks: Interlocks,
    now_s: float,
    *,
    outputs: str,
    running: bool,
    corners: dict[str, str],
    pulses_played: int,
    plant: Plant | None,
    cards: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The rig's state at device time ``now_s``, for ``GET /status`` and the live view."""
    out: dict[str, Any] = {
        "rig": rig_name,
        "estop_latched": interlocks.estop_latched,
        "estop_reason": interlocks.estop_reason,
        "outputs": outputs,
        "running": running,
        "i2t_headroom": {k: round(v, 6) for k, v in interlocks.headroom(now_s).items()},
        "corners": public(corners),
        "pulses_played": pulses_played,
    }
    if cards is not None:
        out["cards"] = cards
    if plant is not None:
        x, y, turn = plant.plate_pose()
        out["plate_position_um"] = [x, y]
        out["plate_rotation_mrad"] = turn
        out["simulated_corners"] = plant.corners()
    return out
