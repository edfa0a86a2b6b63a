"""Breach reports: every limit a compiled sequence breaks, as problems naming item, coil, value and limit.

The currents the items command, the card's output range, and each coil scan's first
breach per limit (current, I²t, width, duty), located in the sequence's time.
"""

from __future__ import annotations

from collections.abc import Container
from dataclasses import dataclass

import numpy as np

from daqctl.errors import Problem
from daqctl.rig import FLOW_THRESHOLD_A, Rig
from daqctl.safety._coil_scan import CoilScan
from daqctl.safety._scan import NO_TRIP, TRIP_AT, TRIP_CURRENT, TRIP_DUTY, TRIP_I2T, TRIP_WIDTH, WIDTH_GAPS
from daqctl.sequences import CompiledSequence


@dataclass(frozen=True)
class Commanded:
    """A current an item commands over a coil's limit: the problem, and the coil it names."""

    loc: str
    coil: str
    problem: Problem


def commanded_currents(rig: Rig, compiled: CompiledSequence, coils: Container[str]) -> list[Commanded]:
    """Every item asking one of ``coils`` for more than its limit (each distinct set of currents judged once)."""
    plan = compiled.plan
    problems: list[Commanded] = []
    for ref, currents in enumerate(plan.commanded):
        over = [
            (coil, peak, lim)
            for coil, peak in currents.items()
            if coil in coils and peak > (lim := rig.coil_limits(coil).max_current_a) + 1e-9
        ]
        if not over:
            continue
        items = np.unique(plan.rec_item[plan.rec_commanded == ref]).tolist()
        for item in items:
            for coil, peak, lim in over:
                message = f"coil {coil} current {peak:g} A exceeds its limit {lim:g} A (item {item + 1} asks it)"
                problem = Problem(loc=f"items[{item}]", message=message, value=peak, limit=lim, kind="current")
                problems.append(Commanded(problem.loc, coil, problem))
    problems.sort(key=lambda p: int(p.loc[6:-1]))
    return problems


def output_range(rig: Rig, compiled: CompiledSequence) -> list[Problem]:
    """The card's range, on every quantised level and ramp end (a ramp's samples lie between its ends)."""
    plan = compiled.plan
    lo, hi = rig.daq.min_v, rig.daq.max_v
    rq0, rq1 = plan.ramp_q(compiled.quantiser)
    volts = np.concatenate([plan.levels, rq0, rq1], axis=0)
    problems = []
    for row in np.flatnonzero((volts < lo).any(axis=0) | (volts > hi).any(axis=0)).tolist():
        worst = float(np.abs(volts[:, row]).max())
        problems.append(
            Problem(
                loc="items",
                message=f"channel {compiled.channels[row]} outside [{lo:g}, {hi:g}] V",
                value=worst,
                limit=[lo, hi],
                kind="range",
            )
        )
    return problems


def scan_breaches(
    rig: Rig, name: str, result: CoilScan, rate_hz: float, commanded: set[tuple[str, str]]
) -> list[tuple[int, int, Problem]]:
    """(item, limit, problem) of each limit the scan of coil ``name`` found broken.

    A current over the limit that the item itself commands (in ``commanded``, (loc, coil)) is
    said once, by the commanded check, and left out here.
    """
    found = []
    for kind in (TRIP_CURRENT, TRIP_I2T, TRIP_WIDTH, TRIP_DUTY):
        item = int(result.trip_item[kind])
        if item == NO_TRIP or (kind == TRIP_CURRENT and (f"items[{item}]", name) in commanded):
            continue
        at = int(result.trip_value[TRIP_AT + kind])
        value = float(result.trip_value[kind])
        gaps = int(result.trip_value[WIDTH_GAPS])
        found.append((item, kind, breach_problem(rig, name, kind, item, value, rate_hz, gaps, at)))
    return found


def breach_problem(rig: Rig, name: str, kind: int, item: int, value: float, rate: float, gaps: int, at: int) -> Problem:
    """One breach, located: the item (``loc`` from 0; the message counts from 1, as the page does) and the time."""
    lim = rig.coil_limits(name)
    loc = f"items[{item}]"
    # A pulse begun in an earlier sequence (and continued here) started before this one: t = 0.
    when = f"{max(at, 0) / rate:.6g} s into the sequence, in item {item + 1}"
    if kind == TRIP_CURRENT:
        return Problem(
            loc=loc,
            message=f"coil {name} current {value:.4g} A exceeds its limit {lim.max_current_a:g} A, {when}",
            value=round(value, 6),
            limit=lim.max_current_a,
            kind="current",
        )
    if kind == TRIP_I2T:
        return Problem(
            loc=loc,
            message=(
                f"coil {name} I²t {value:.4g} A²s exceeds its budget "
                f"{lim.i2t_budget_a2s:g} A²s (τ {lim.cooling_tau_s:g} s): the budget runs out {when}"
            ),
            value=round(value, 6),
            limit=lim.i2t_budget_a2s,
            kind="i2t",
        )
    if kind == TRIP_WIDTH:
        return _width_problem(rig, name, loc, value / rate * 1e3, gaps, when)
    return Problem(
        loc=loc,
        message=(
            f"coil {name} duty {value:.1%} over {lim.duty_window_s:g} s exceeds {lim.max_duty:.0%} "
            f"(the window ending {when})"
        ),
        value=round(value, 6),
        limit=lim.max_duty,
        kind="duty",
    )


def _width_problem(rig: Rig, name: str, loc: str, width_ms: float, gaps: int, when: str) -> Problem:
    """A pulse too long, with why its gaps and lag tail count as current."""
    lim = rig.coil_limits(name)
    min_off = rig.min_off_ms(name)
    coil = rig.coil_by_name[name]
    lagged = coil.channel is not None and rig.converter_by_channel[coil.channel].lag_ms > 0
    bridged = (
        f" ({gaps} gap(s) shorter than its {min_off:.3g} ms minimum off-time do not end a pulse: "
        "through the converter's lag the coil still carries current)"
        if gaps
        else ""
    )
    if lagged:
        bridged += f"; counted until the converter's lag brings its current under {FLOW_THRESHOLD_A * 1e3:g} mA"
    return Problem(
        loc=loc,
        message=(
            f"coil {name} carries current for {width_ms:.4g} ms without a break, "
            f"longer than its {lim.max_pulse_ms:g} ms limit{bridged}; the pulse starts {when}"
        ),
        value=round(width_ms, 6),
        limit=lim.max_pulse_ms,
        kind="width",
    )


def unique(problems: list[Problem]) -> list[Problem]:
    """``problems`` without repeats (same place, same message), in order."""
    seen: set[tuple[str, str]] = set()
    out = []
    for p in problems:
        if (p.loc, p.message) not in seen:
            seen.add((p.loc, p.message))
            out.append(p)
    return out
