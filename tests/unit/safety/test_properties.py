"""Property tests over random sequences: nothing emitted exceeds a limit, every buffer ends at 0 V,
and a rejected sequence writes nothing. An independent per-sample oracle (tests/interlock_oracle.py)
judges every sequence: the interlocks refuse exactly what it finds over a limit, and a played
sequence's I²t headroom, duty and peak current are the oracle's, on rigs with converter offsets too."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from daqctl.backends import build_simulator
from daqctl.errors import DaqctlError, InterlockTripped, SequenceError
from daqctl.rig.config import CORNERS, Rig, load_rig, load_rig_text
from daqctl.sequences.document import parse_sequence
from tests.conftest import RIGS, SERIES_RIG
from tests.interlock_oracle import borderline, breaches, judge

RIG_2X2 = load_rig(RIGS / "daa-2x2.toml")
# Tight limits so that random sequences trip every interlock often.
_text = (RIGS / "daa-2x2.toml").read_text()
TIGHT_TEXT = (
    _text[: _text.index("[limits]")] + "[limits]\nmax_current_a = 6.0\nmax_pulse_ms = 30\n"
    "i2t_budget_a2s = 1.5\ncooling_tau_s = 0.5\nduty_window_s = 0.1\nmax_duty = 0.45\n"
    + _text[_text.index("[array]") :]
)
TIGHT = load_rig_text(TIGHT_TEXT)
SERIES = load_rig_text(SERIES_RIG)
# Converters with offsets up to the bound (idle current), gains off unity, and the tight limits.
_offsets = iter([0.01, -0.004, 0.0, 0.007, -0.01, 0.003, 0.0, -0.0065])
_gains = iter([1.0, 1.25, 0.9, 1.0, 1.1, 1.0, 1.3, 0.95])
OFFSET = load_rig_text(
    re.sub(
        r"gain_a_per_v = 1\.0\noffset_a = 0\.0",
        lambda _: f"gain_a_per_v = {next(_gains)}\noffset_a = {next(_offsets)}",
        TIGHT_TEXT,
    )
)
COILS_2X2 = [c.name for c in RIG_2X2.coils]
COILS_SERIES = [c.name for c in SERIES.coils] + ["Z9.x"]

amps = st.floats(min_value=-10, max_value=10, allow_nan=False).map(lambda a: round(a, 3))
ms = st.sampled_from([0.01, 0.5, 1.0, 3.0, 4.0, 5.0, 10.0, 20.0, 25.0, 40.0, 0.123])


def items(coils: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    some = st.lists(st.sampled_from(coils), min_size=1, max_size=4, unique=True)
    return st.one_of(
        st.builds(
            lambda a, d, h, r, n, sk: {
                "type": "step",
                "axis": a,
                "direction": d,
                "driving_a": d_a(h),
                "holding_a": r,
                "return_a": n,
                "repeat": sk[0],
                "skip_return": sk[1],
            },
            st.sampled_from(["x", "y"]),
            st.sampled_from(["+", "-"]),
            st.floats(0.5, 10),
            st.sampled_from([0.0, 0.5, 1.0, 2.0]),
            st.floats(0.5, 10).map(lambda a: round(a, 2)),
            st.tuples(st.integers(1, 3), st.booleans()),
        ),
        st.builds(lambda c, a, w: {"type": "pulse", "coils": c, "current_a": a, "width_ms": w}, some, amps, ms),
        st.builds(
            lambda c, a, b, m: {"type": "ramp", "coils": c, "from_a": a, "to_a": b, "ms": m}, some, amps, amps, ms
        ),
        st.builds(lambda m: {"type": "wait", "ms": m}, ms),
        st.builds(lambda c, r: {"type": "home", "corner": c, "return_a": r}, st.sampled_from(CORNERS), amps.map(abs)),
    )


def d_a(x: float) -> float:
    return round(x, 2)


def sequences(coils: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    return st.builds(
        lambda it, p: {"pulse_ms": p, "items": it},
        st.lists(items(coils), min_size=1, max_size=6),
        st.sampled_from([20.0, 10.0, 2.5]),
    )


#: Problem message → the limit it reports.
_KINDS = (("I²t", "i2t"), ("without a break", "width"), ("duty", "duty"), ("exceeds its limit", "current"))


def _reported(e: InterlockTripped) -> set[tuple[str, str]]:
    out = set()
    for p in e.problems:
        coil = p.message.split()[1]
        out.add((coil, next(kind for needle, kind in _KINDS if needle in p.message)))
    return out


def _check_played(rig: Rig, doc: dict[str, Any]) -> None:
    c = build_simulator(rig, physics=False, record=True)
    with c:
        zeros_after_open = c.driver.zero_writes
        verdicts = None
        try:
            sequence = parse_sequence(doc)
            # The oracle judges, sample by sample, what the card would play (tests/interlock_oracle.py).
            verdicts = judge(rig, c.compile(sequence).volts())
            summary = c.run(sequence)
        except (SequenceError, InterlockTripped) as e:
            event(f"refused: {type(e).__name__}")
            assert e.problems, "a refusal must say what and where"
            assert all(p.loc or p.message for p in e.problems)
            if isinstance(e, InterlockTripped):
                assert verdicts is not None
                if not borderline(rig, verdicts):
                    expected = breaches(rig, verdicts)
                    # every breach at once: a commanded current over its limit hides none of the others
                    assert expected == _reported(e), (expected, e.problems)
            # rejected: not one sample reached the card, and it never left 0 V
            assert c.driver.recorded()[1].shape[1] == 0
            assert c.driver.all_zero()
            assert c.driver.zero_writes == zeros_after_open
            return
        except DaqctlError as e:  # any other refusal is a bug in this test's universe
            raise AssertionError(f"unexpected {e!r}") from e
        event("played")
        assert summary.outcome == "completed"
        _, volts = c.driver.recorded()
        assert volts.shape[1] == summary.samples_per_channel
        assert np.all(volts[:, -1] == 0.0), "every buffer ends at 0 V"
        assert c.driver.all_zero()
        assert volts.min() >= rig.daq.min_v and volts.max() <= rig.daq.max_v
        assert verdicts is not None and verdicts == judge(rig, volts)  # checked what was played
        assert borderline(rig, verdicts) or not breaches(rig, verdicts)
        for coil, v in verdicts.items():
            budget = rig.coil_limits(coil).i2t_budget_a2s
            assert summary.i2t_headroom[coil] == pytest.approx(1 - v.i2t_peak / budget, abs=2e-6)
            assert summary.duty_peak[coil] == pytest.approx(v.duty_peak, abs=1e-6)
            assert summary.peak_current_a[coil] == pytest.approx(v.peak_a, abs=1e-12)


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_2X2))
def test_random_sequences_on_the_2x2_rig(doc: dict[str, Any]) -> None:
    _check_played(RIG_2X2, doc)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_2X2))
def test_random_sequences_against_tight_limits(doc: dict[str, Any]) -> None:
    _check_played(TIGHT, doc)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_SERIES))
def test_random_sequences_on_a_series_wired_rig(doc: dict[str, Any]) -> None:
    _check_played(SERIES, doc)


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_2X2))
def test_random_sequences_on_converters_with_offsets(doc: dict[str, Any]) -> None:
    # Every converter delivers its offset at 0 V: the oracle counts it in I²t, duty and peak.
    assert {c.offset_a for c in OFFSET.converters} >= {0.01, -0.01, 0.007}
    _check_played(OFFSET, doc)


@settings(max_examples=60, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["pulse_ms", "items", "settle_ms", "bogus", "initial_corners"]),
        st.one_of(
            st.none(),
            st.integers(),
            st.floats(allow_nan=True),
            st.text(max_size=5),
            st.lists(st.integers(), max_size=2),
        ),
    )
)
def test_garbage_documents_are_refused_with_a_location(doc: dict[str, Any]) -> None:
    try:
        parse_sequence(doc)
    except SequenceError as e:
        assert e.problems and all(isinstance(p.loc, str) for p in e.problems)
    else:
        raise AssertionError(f"garbage accepted: {doc}")
