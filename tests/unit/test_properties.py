"""Property tests over random sequences: nothing emitted exceeds a limit, every buffer ends at 0 V,
and a rejected sequence writes nothing."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from daqctl.backends import build_simulator
from daqctl.config import Rig, load_rig, load_rig_text
from daqctl.errors import DaqctlError, InterlockTripped, SequenceError
from daqctl.sequence import parse_sequence
from tests.conftest import RIGS, SERIES_RIG

RIG_2X2 = load_rig(RIGS / "daa-2x2.toml")
# Tight limits so that random sequences trip every interlock often.
_text = (RIGS / "daa-2x2.toml").read_text()
TIGHT = load_rig_text(
    _text[: _text.index("[limits]")] + "[limits]\nmax_current_a = 6.0\nmax_pulse_ms = 30\n"
    "i2t_budget_a2s = 1.5\ncooling_tau_s = 0.5\nduty_window_s = 0.1\nmax_duty = 0.45\n"
    + _text[_text.index("[array]") :]
)
SERIES = load_rig_text(SERIES_RIG)
COILS_2X2 = [c.name for c in RIG_2X2.coils]
COILS_SERIES = [c.name for c in SERIES.coils] + ["Z9.x"]

amps = st.floats(min_value=-10, max_value=10, allow_nan=False).map(lambda a: round(a, 3))
ms = st.sampled_from([0.5, 1.0, 5.0, 10.0, 20.0, 25.0, 40.0, 0.123])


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
    )


def d_a(x: float) -> float:
    return round(x, 2)


def sequences(coils: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    return st.builds(
        lambda it, p: {"pulse_ms": p, "items": it},
        st.lists(items(coils), min_size=1, max_size=6),
        st.sampled_from([20.0, 10.0, 2.5]),
    )


def _check_played(rig: Rig, doc: dict[str, Any]) -> None:
    c = build_simulator(rig, physics=False, record=True)
    with c:
        zeros_after_open = c.driver.zero_writes
        try:
            sequence = parse_sequence(doc)
            summary = c.run(sequence)
        except (SequenceError, InterlockTripped) as e:
            event(f"refused: {type(e).__name__}")
            assert e.problems, "a refusal must say what and where"
            assert all(p.loc or p.message for p in e.problems)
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
        lsb = rig.daq.lsb_v
        for coil in rig.coils:
            if coil.channel is None:
                continue
            conv = rig.converter_by_channel[coil.channel]
            current = conv.gain_a_per_v * volts[rig.channel_index[coil.channel]] + conv.offset_a
            limit = rig.coil_limits(coil.name)
            assert np.abs(current).max() <= limit.max_current_a + abs(conv.gain_a_per_v) * lsb / 2 + 1e-9
            # longest run of flowing current within the pulse-width limit
            flowing = np.abs(current) > max(0.01, 1.5 * abs(conv.offset_a))
            if flowing.any():
                edges = np.flatnonzero(np.diff(np.concatenate([[0], flowing.astype(np.int8), [0]])))
                runs = edges[1::2] - edges[::2]
                assert runs.max() / rig.daq.sample_rate_hz * 1e3 <= limit.max_pulse_ms + 1e-6


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_2X2))
def test_random_sequences_on_the_2x2_rig(doc: dict[str, Any]) -> None:
    _check_played(RIG_2X2, doc)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_2X2))
def test_random_sequences_against_tight_limits(doc: dict[str, Any]) -> None:
    _check_played(TIGHT, doc)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(COILS_SERIES))
def test_random_sequences_on_a_series_wired_rig(doc: dict[str, Any]) -> None:
    _check_played(SERIES, doc)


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
