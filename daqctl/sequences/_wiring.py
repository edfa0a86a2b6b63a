"""Wiring: a segment's coil currents → the volts of the channels that drive them.

Coils in series on one channel must all be driven, with consistent currents; each
converter's calibration turns the channel's current into volts (``V = (I - offset) / gain``).
"""

from __future__ import annotations

from daqctl.errors import Problem
from daqctl.rig import Rig
from daqctl.sequences._segments import Segment


def channel_plan(rig: Rig, s: Segment, problems: list[Problem] | None = None) -> dict[int, tuple[float, float]]:
    """Row of each driven channel → (volts at first sample, volts at last sample).

    A coil unknown or unwired, or a channel whose coils in series the segment drives only in
    part or with different currents, is left out and said in ``problems`` (when given).
    """
    plan: dict[int, tuple[float, float]] = {}
    for ch, driven in _per_channel(rig, s, problems).items():
        if not _series_consistent(rig, s, ch, driven, problems):
            continue
        conv = rig.converter_by_channel[ch]
        _, i0, i1 = driven[0]
        plan[rig.channel_index[ch]] = (conv.volts_for(i0), conv.volts_for(i1))
    return plan


def _per_channel(rig: Rig, s: Segment, problems: list[Problem] | None) -> dict[str, list[tuple[str, float, float]]]:
    """Channel → (coil, first and last current in the channel's direction) of each coil it drives."""
    loc = f"items[{s.item_index}]"
    per_channel: dict[str, list[tuple[str, float, float]]] = {}
    for coil, (a0, a1) in s.coil_currents.items():
        cfg = rig.coil_by_name.get(coil)
        if cfg is None:
            if problems is not None:
                problems.append(
                    Problem(loc=f"{loc}.coils", message=f"unknown coil {coil!r} on rig {rig.name}", value=coil)
                )
            continue
        if cfg.channel is None:
            if problems is not None:
                problems.append(
                    Problem(loc=loc, message=f"coil {coil} is not wired to any channel on rig {rig.name}", value=coil)
                )
            continue
        # Coils in series carry the channel's current; the sign is the wiring's direction.
        per_channel.setdefault(cfg.channel, []).append((coil, a0 * cfg.sign, a1 * cfg.sign))
    return per_channel


def _series_consistent(
    rig: Rig, s: Segment, ch: str, driven: list[tuple[str, float, float]], problems: list[Problem] | None
) -> bool:
    """Whether the segment drives every coil in series on ``ch``, all with the same current."""
    loc = f"items[{s.item_index}]"
    wired = [c.name for c in rig.coils_on_channel(ch)]
    names = [d[0] for d in driven]
    missing = [c for c in wired if c not in names]
    if missing:
        if problems is not None:
            problems.append(
                Problem(
                    loc=loc,
                    message=(
                        f"channel {ch} drives {', '.join(wired)} in series: this {s.kind} pulse drives "
                        f"{', '.join(names)} without {', '.join(missing)}"
                    ),
                    value=ch,
                )
            )
        return False
    firsts = {round(d[1], 9) for d in driven}
    lasts = {round(d[2], 9) for d in driven}
    if len(firsts) > 1 or len(lasts) > 1:
        if problems is not None:
            problems.append(
                Problem(
                    loc=loc,
                    message=f"coils {', '.join(names)} in series on channel {ch} are asked for different currents",
                    value=ch,
                )
            )
        return False
    return True
