"""Compiler: step semantics ([DAA2x2] Fig. 3/7), exact edges, quantisation, refusals, chunks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from daqctl.errors import SequenceError
from daqctl.rig.config import Rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence, parse_sequence_json

LSB = 20 / 65536


def seq(*items: dict[str, Any], **top: Any) -> Any:
    return parse_sequence({"items": list(items), **top})


STEP_X = {"type": "step", "axis": "x", "direction": "+", "driving_a": 3.0, "holding_a": 1.0, "return_a": 7.0}


def test_20ms_pulse_is_exactly_2000_samples_at_the_commanded_level(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq({"type": "pulse", "coils": ["A1.x"], "current_a": 2.5}))
    v = c.volts()
    row = rig_2x2.channel_index["ao0"]
    level = round(2.5 / LSB) * LSB
    assert v.shape == (8, 2001)
    assert np.all(v[row, :2000] == level)
    assert v[row, 2000] == 0.0
    assert np.count_nonzero(v[row]) == 2000
    assert np.all(np.delete(v, row, axis=0) == 0.0)


def test_quantised_to_16_bit_codes(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq({"type": "ramp", "coils": ["A1.x"], "from_a": -3.3, "to_a": 9.7, "ms": 13.37}))
    v = c.volts()
    codes = v / LSB
    assert np.array_equal(codes, np.rint(codes))
    assert codes.min() >= -32768 and codes.max() <= 32767
    assert abs(v[0, 0] - -3.3) <= LSB / 2 and abs(v[0, c.samples_per_channel - 2] - 9.7) <= LSB / 2


def test_peak_current_is_what_the_card_plays(rig_2x2: Rig, rig_series: Rig) -> None:
    # The peak is the DAC's nearest code to 7 A, not the commanded 7 A.
    c = compile_sequence(rig_2x2, seq({"type": "pulse", "coils": ["A1.x"], "current_a": -7.0}))
    assert c.summary.peak_current_a["A1.x"] == round(7.0 / LSB) * LSB != 7.0
    assert c.summary.peak_current_a["A1.x"] == np.abs(c.coil_currents(c.volts())["A1.x"]).max()
    # a coil that is never driven still carries its converter's offset at 0 V (ao1: 2 mA)
    idle = compile_sequence(rig_series, seq({"type": "wait", "ms": 5}))
    assert idle.summary.peak_current_a == {"A1.x": 0.0, "A2.x": 0.0, "A1.y": 0.002, "A2.y": 0.002}
    ramp = compile_sequence(
        rig_series, seq({"type": "ramp", "coils": ["A1.x", "A2.x"], "from_a": 0.0, "to_a": 1, "ms": 1})
    )
    assert ramp.summary.peak_current_a["A1.y"] == 0.002


def test_a_ramp_of_one_sample_is_refused(rig_2x2: Rig) -> None:
    # both end points must be samples: one sample would play only from_a
    with pytest.raises(SequenceError, match=r"items\[0\]\.ms: a ramp's first and last sample are its end points"):
        compile_sequence(rig_2x2, seq({"type": "ramp", "coils": ["A1.x"], "from_a": 0, "to_a": 7, "ms": 0.01}))


def test_every_buffer_ends_with_an_all_zero_sample(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq({"type": "pulse", "coils": ["A1.x", "A2.y"], "current_a": -4, "width_ms": 5}))
    assert np.all(c.volts()[:, -1] == 0.0)


def test_step_expands_as_daa2x2_fig3(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq(STEP_X))
    segs = list(c.segments())
    kinds = [s.kind for s in segs]
    assert kinds == ["driving", "return", "return", "return", "return", "tail"]
    drive = segs[0]
    # driving on every x coil together; holding towards each MPM's y- wall (they start at x-y-)
    assert {k: v for k, v in drive.coil_currents.items() if k.endswith(".x")} == {
        f"A{i}.x": (3.0, 3.0) for i in range(1, 5)
    }
    assert {k: v for k, v in drive.coil_currents.items() if k.endswith(".y")} == {
        f"A{i}.y": (-1.0, -1.0) for i in range(1, 5)
    }
    # then each MPM returned alone, in rig order, with the return current towards x-
    assert [s.actuator for s in segs[1:5]] == ["A1", "A2", "A3", "A4"]
    assert all(s.coil_currents == {f"{s.actuator}.x": (-7.0, -7.0)} for s in segs[1:5])
    assert c.summary.final_corners == {a: "x-y-" for a in ["A1", "A2", "A3", "A4"]}
    assert c.summary.pulse_count == 5 and c.summary.step_count == 1
    assert c.summary.duration_s == pytest.approx(0.10001)


def test_a_step_on_daa_4x4_fills_its_32_rows_and_ends_at_0_v(rig_4x4: Rig) -> None:
    c = compile_sequence(rig_4x4, seq(STEP_X))
    v = c.volts()
    assert c.channels == tuple(f"Dev{card}/ao{ch}" for card in range(1, 5) for ch in range(8))  # four cards
    assert v.shape == (32, c.samples_per_channel)
    assert np.all(v[:, -1] == 0.0)
    segs = list(c.segments())
    assert [s.kind for s in segs] == ["driving"] + ["return"] * 16 + ["tail"]
    # Driving on the 16 x coils together (ao0, ao2, ...), holding on the 16 y coils (ao1, ao3, ...).
    drive = v[:, segs[0].start : segs[0].start + segs[0].n]
    assert np.all(np.abs(drive[0::2] - 3.0) <= LSB) and np.all(np.abs(drive[1::2] + 1.0) <= LSB)
    # Then each MPM returned alone, in rig order: its x row at -7 A, every other row at 0 V.
    assert [s.actuator for s in segs[1:17]] == rig_4x4.actuator_ids
    for k, ret in enumerate(segs[1:17]):
        played = v[:, ret.start : ret.start + ret.n]
        others = np.delete(played, 2 * k, axis=0)
        assert np.all(np.abs(played[2 * k] + 7.0) <= LSB) and np.all(others == 0.0), ret.actuator
    assert c.summary.final_corners == dict.fromkeys(rig_4x4.actuator_ids, "x-y-")
    assert c.summary.pulse_count == 17


def test_holding_pushes_towards_the_wall_each_mpm_rests_on(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq(STEP_X, initial_corners={"A2": "x-y+", "A3": "x-y+"}))
    drive = next(iter(c.segments()))
    assert drive.coil_currents["A1.y"] == (-1.0, -1.0)
    assert drive.coil_currents["A2.y"] == (1.0, 1.0)
    assert drive.coil_currents["A3.y"] == (1.0, 1.0)


def test_reversal_inserts_individual_repositioning_pulses(rig_2x2: Rig) -> None:
    back = dict(STEP_X, direction="-")
    c = compile_sequence(rig_2x2, seq(back))
    segs = [s for s in c.segments() if s.kind != "tail"]
    assert [s.kind for s in segs[:4]] == ["reposition"] * 4
    assert all(len(s.coil_currents) == 1 and next(iter(s.coil_currents.values())) == (7.0, 7.0) for s in segs[:4])
    assert segs[4].kind == "driving" and segs[4].coil_currents["A1.x"] == (-3.0, -3.0)
    assert [s.coil_currents[f"{s.actuator}.x"] for s in segs[5:9]] == [(7.0, 7.0)] * 4
    assert c.summary.final_corners == {a: "x+y-" for a in ["A1", "A2", "A3", "A4"]}


def test_skip_return_and_return_order_and_settle(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq(dict(STEP_X, skip_return=True)))
    assert [s.kind for s in c.segments()] == ["driving", "tail"]
    assert c.summary.final_corners["A1"] == "x+y-"
    c = compile_sequence(rig_2x2, seq(dict(STEP_X, return_order=["A4", "A3", "A2", "A1"]), settle_ms=5))
    segs = list(c.segments())
    assert [s.actuator for s in segs if s.kind == "return"] == ["A4", "A3", "A2", "A1"]
    assert [s.kind for s in segs[:3]] == ["driving", "settle", "return"]
    assert segs[1].n == 500


def test_skip_return_then_repeat_repositions(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq(dict(STEP_X, skip_return=True, repeat=2)))
    assert [s.kind for s in c.segments()] == ["driving"] + ["reposition"] * 4 + ["driving", "tail"]


def test_y_step_uses_y_coils_and_x_holding(rig_2x2: Rig) -> None:
    c = compile_sequence(
        rig_2x2, seq({"type": "step", "axis": "y", "direction": "+", "driving_a": 2, "holding_a": 1, "return_a": 7})
    )
    drive = next(iter(c.segments()))
    assert drive.coil_currents["A1.y"] == (2, 2) and drive.coil_currents["A1.x"] == (-1, -1)


def test_unwired_y_coil_refused_by_name(rig_8: Rig) -> None:
    with pytest.raises(SequenceError) as e:
        compile_sequence(rig_8, seq({"type": "pulse", "coils": ["A3.y"], "current_a": 2}))
    assert any("items[0]: coil A3.y is not wired to any channel" in line for line in e.value.lines())
    with pytest.raises(SequenceError) as e:
        compile_sequence(rig_8, seq(dict(STEP_X)))  # 1 A holding needs the y coils
    assert any("coil A1.y is not wired" in line for line in e.value.lines())
    # without holding the conveyor steps fine: 1 driving pulse + 8 returns
    c = compile_sequence(rig_8, seq(dict(STEP_X, holding_a=0)))
    assert c.summary.pulse_count == 9


def test_series_channel_refuses_partial_drive_naming_channel(rig_series: Rig) -> None:
    with pytest.raises(SequenceError) as e:
        compile_sequence(rig_series, seq({"type": "pulse", "coils": ["A1.x"], "current_a": 2}))
    assert any("channel ao0 drives A1.x, A2.x in series" in line and "without A2.x" in line for line in e.value.lines())
    # a step drives both together, but the return phase would need each alone: refused
    with pytest.raises(SequenceError) as e:
        compile_sequence(rig_series, seq(dict(STEP_X, holding_a=0)))
    assert all("ao0" in line for line in e.value.lines())
    ok = compile_sequence(rig_series, seq(dict(STEP_X, holding_a=0, skip_return=True)))
    assert ok.summary.pulse_count == 1


def test_series_channel_current_and_wiring_sign(rig_series: Rig) -> None:
    # both x coils at 3 A through a 0.5 A/V converter: 6 V on ao0
    c = compile_sequence(rig_series, seq({"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 3}))
    assert c.volts()[0, 0] == pytest.approx(6.0, abs=LSB)
    # A2.y is wired reversed: the same coil current on both is a conflict on ao1
    with pytest.raises(SequenceError, match="asked for different currents"):
        compile_sequence(rig_series, seq({"type": "pulse", "coils": ["A1.y", "A2.y"], "current_a": 1}))


def test_converter_offset_is_compensated_and_idle_is_exact_zero(rig_series: Rig) -> None:
    c = compile_sequence(
        rig_series, seq({"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 1}, {"type": "wait", "ms": 1})
    )
    v = c.volts()
    assert np.all(v[1] == 0.0)  # ao1 undriven: 0 V, not -offset/gain
    currents = c.coil_currents(v[:, :1])
    assert currents["A1.x"][0] == pytest.approx(1.0, abs=LSB)


def test_out_of_range_is_an_error_never_clipped(rig_series: Rig) -> None:
    # 6 A through 0.5 A/V needs 12 V: refused with item, channel, value and range
    with pytest.raises(SequenceError) as e:
        compile_sequence(
            rig_series, seq({"type": "wait", "ms": 1}, {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 6})
        )
    p = e.value.problems[0]
    assert p.loc == "items[1]" and "ao0" in p.message and p.value == 12.0 and p.limit == [-10.0, 10.0]


def test_non_integer_sample_count_is_refused(rig_2x2: Rig) -> None:
    with pytest.raises(SequenceError, match=r"items\[0\].width_ms: 0.00123 ms is not a whole number of samples"):
        compile_sequence(rig_2x2, seq({"type": "pulse", "coils": ["A1.x"], "current_a": 1, "width_ms": 0.00123}))


def test_every_problem_is_reported_with_its_item_index(rig_2x2: Rig) -> None:
    with pytest.raises(SequenceError) as e:
        compile_sequence(
            rig_2x2,
            seq(
                {"type": "pulse", "coils": ["Z9.x"], "current_a": 1},
                {"type": "wait", "ms": 1},
                dict(STEP_X, return_order=["A1", "A7"]),
                initial_corners={"A9": "x+y+"},
            ),
        )
    locs = {p.loc for p in e.value.problems}
    assert {"items[0].coils", "items[2].return_order", "initial_corners.A9"} <= locs


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ('{"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": NaN}]}', "not a number JSON allows"),
        ('{"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 11}]}', "items[0].pulse.current_a"),
        ('{"items": [{"type": "jump"}]}', "items[0]"),
        ('{"items": [{"type": "wait", "ms": 5, "extra": 1}]}', "items[0].wait.extra"),
        ('{"items": []}', "items"),
        ('{"items": [', "not valid JSON"),
        (
            '{"items": [{"type": "step", "axis": "z", "direction": "+", "driving_a": 2, "return_a": 7}]}',
            "items[0].step.axis",
        ),
    ],
)
def test_bad_documents_are_located(doc: str, needle: str) -> None:
    with pytest.raises(SequenceError) as e:
        parse_sequence_json(doc)
    assert any(needle in line for line in e.value.lines()), e.value.lines()


def test_chunks_are_bounded_and_concatenate_to_the_whole(rig_2x2: Rig) -> None:
    c = compile_sequence(
        rig_2x2, seq(dict(STEP_X, repeat=7), {"type": "ramp", "coils": ["A2.y"], "from_a": 0, "to_a": 4, "ms": 33})
    )
    chunks = list(c.chunks(chunk_samples=4096))
    assert all(ch.volts.shape[1] <= 4096 for ch in chunks)
    # contiguous: each chunk starts where the one before it ended (boundaries move to all-zero instants)
    assert [ch.start for ch in chunks] == [0, *np.cumsum([ch.volts.shape[1] for ch in chunks])[:-1].tolist()]
    whole = np.concatenate([ch.volts for ch in chunks], axis=1)
    assert np.array_equal(whole, c.volts())
    # spans locate every sample to its item
    assert all(sum(n for _, n, _ in ch.spans) == ch.volts.shape[1] for ch in chunks)


def _train(on_ms: int, off_ms: int, n: int) -> list[dict[str, Any]]:
    """5 A on A1.x for ``on_ms``, 0 A for ``off_ms``, ``n`` times (the streamed train of a kill test)."""
    pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": 5.0, "width_ms": on_ms}
    return [pulse, {"type": "wait", "ms": off_ms}] * n


def test_streamed_chunks_end_on_an_all_zero_instant_wherever_their_span_has_one(rig_2x2: Rig) -> None:
    """An underflow holds the last sample written: at a chunk's end that is 0 V, not a pulse's current."""
    c = compile_sequence(rig_2x2, seq(*_train(100, 100, 20)))  # 4 s: fixed 65536-sample chunks end mid-pulse
    size = rig_2x2.daq.chunk_samples
    chunks = list(c.chunks())
    assert len(chunks) > 4 and all(ch.volts.shape[1] <= size for ch in chunks)
    for ch in chunks:
        assert not ch.volts[:, -1].any(), f"chunk at sample {ch.start} ends at {ch.volts[:, -1]} V"
    assert [ch.start for ch in chunks] == [0, *np.cumsum([ch.volts.shape[1] for ch in chunks])[:-1].tolist()]
    assert np.array_equal(np.concatenate([ch.volts for ch in chunks], axis=1), c.volts())
    assert all(sum(n for _, n, _ in ch.spans) == ch.volts.shape[1] for ch in chunks)
    # Each span keeps its item: the samples of a pulse item are its level, those of a wait 0 V.
    for ch in chunks:
        for off, n, item in ch.spans:
            level = ch.volts[0, off : off + n]
            assert (level != 0).all() if item % 2 == 0 else not level.any(), (ch.start, off, n, item)


def test_chunks_are_full_where_no_instant_has_every_channel_at_zero(rig_2x2: Rig) -> None:
    turns = [{"type": "pulse", "coils": [coil], "current_a": 2.0, "width_ms": 50} for coil in ("A1.x", "A2.x")] * 40
    c = compile_sequence(rig_2x2, seq(*turns))
    size = rig_2x2.daq.chunk_samples
    lengths = [ch.volts.shape[1] for ch in c.chunks()]
    assert lengths[:-1] == [size] * (len(lengths) - 1) and sum(lengths) == c.samples_per_channel


def test_ten_minute_sequence_never_allocates_whole(rig_2x2: Rig) -> None:
    import tracemalloc

    ten_min = seq({"type": "wait", "ms": 599_000}, dict(STEP_X, repeat=10))
    c = compile_sequence(rig_2x2, ten_min)
    assert c.samples_per_channel == 60_000_001
    whole = c.samples_per_channel * 8 * 8
    tracemalloc.start()
    n = 0
    for ch in c.chunks():
        n += ch.volts.shape[1]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n == c.samples_per_channel
    assert peak < 16 * 2**20 < whole / 100


def test_raw_pulse_tracks_corners(rig_2x2: Rig) -> None:
    c = compile_sequence(
        rig_2x2,
        seq(
            {"type": "pulse", "coils": ["A1.x", "A1.y"], "current_a": 4},
            {"type": "pulse", "coils": ["A2.y"], "current_a": 1.0},
        ),
    )
    assert c.summary.final_corners["A1"] == "x+y+"
    assert c.summary.final_corners["A2"] == "x-y-"  # 1 A is below the switching current


def test_sequence_too_long_refused(rig_2x2: Rig) -> None:
    with pytest.raises(SequenceError, match="longer than 24 h"):
        compile_sequence(rig_2x2, seq(*[{"type": "wait", "ms": 3_600_000}] * 25))


def test_one_corner_rule_for_the_summary_and_the_next_sequence(rig_2x2: Rig) -> None:
    # A step commands every MPM across, whatever its driving current (here below switch_current_a):
    # the summary's final corners and the corners carried to the next sequence must agree.
    from daqctl.backends import build_simulator

    weak = dict(STEP_X, driving_a=1.2, holding_a=0.0, skip_return=True)
    c = build_simulator(rig_2x2, physics=False)
    with c:
        s = c.run(seq(weak))
        assert s.final_corners == {a: "x+y-" for a in rig_2x2.actuator_ids}
        assert c.corners == s.final_corners
        compiled = compile_sequence(rig_2x2, seq(weak))
        assert compiled.corners_after(compiled.samples_per_channel) == compiled.summary.final_corners
        # the next +x step therefore starts with individual repositioning pulses
        kinds = [x.kind for x in c.compile(seq(dict(STEP_X))).segments()]
        assert kinds[:4] == ["reposition"] * 4


def test_home_brings_every_mpm_to_the_corner_one_pulse_at_a_time(rig_2x2: Rig) -> None:
    c = compile_sequence(rig_2x2, seq({"type": "home", "corner": "x+y-"}, settle_ms=1))
    pulses = [s for s in c.segments() if s.kind == "home"]
    # an x and a y return pulse per MPM, each alone, towards the corner's sides, 7 A by default
    assert [(s.actuator, s.coil_currents) for s in pulses] == [
        (a, {f"{a}.{axis}": (i, i)}) for a in ("A1", "A2", "A3", "A4") for axis, i in (("x", 7.0), ("y", -7.0))
    ]
    assert [s.kind for s in c.segments()][:4] == ["home", "settle", "home", "settle"]
    assert c.summary.pulse_count == 8 and c.summary.step_count == 0
    unknown = {a: "x?y?" for a in rig_2x2.actuator_ids}
    after = compile_sequence(rig_2x2, seq({"type": "home", "corner": "x+y-"}), unknown)
    assert after.summary.final_corners == {a: "x+y-" for a in rig_2x2.actuator_ids}


def test_a_step_needs_known_corners(rig_2x2: Rig) -> None:
    unknown = {"A1": "x?y?", "A2": "x-y-", "A3": "x?y-", "A4": "x-y?"}
    with pytest.raises(SequenceError) as e:
        compile_sequence(rig_2x2, seq(STEP_X), unknown)
    (p,) = e.value.problems
    # A4 only lacks its y side, which the 1 A holding current needs
    assert p.loc == "items[0]" and p.message.startswith("the corner of A1, A3, A4 is not known")
    assert '{"type": "home", "corner": "x-y-"}' in p.message and "initial_corners" in p.message
    # without holding the y side is not needed; a home or initial_corners makes the rest known
    with pytest.raises(SequenceError, match="the corner of A1, A3 is not known"):
        compile_sequence(rig_2x2, seq(dict(STEP_X, holding_a=0)), unknown)
    compile_sequence(rig_2x2, seq({"type": "home", "corner": "x-y+"}, STEP_X), unknown)
    given = {a: "x-y-" for a in rig_2x2.actuator_ids}
    assert compile_sequence(rig_2x2, seq(STEP_X, initial_corners=given), unknown).summary.step_count == 1
    # a raw pulse above the switching current makes its side known
    pulses = [{"type": "pulse", "coils": [f"{a}.x", f"{a}.y"], "current_a": -7} for a in ("A1", "A3", "A4")]
    compile_sequence(rig_2x2, seq(*pulses, STEP_X), unknown)


def test_home_pulses_only_what_a_coil_can_move(rig_8: Rig, rig_series: Rig) -> None:
    # conveyor-8: y coils unwired: only x pulses; the y side can only be the one the MPMs rest on
    c = compile_sequence(rig_8, seq({"type": "home", "corner": "x+y-"}))
    assert {next(iter(s.coil_currents)) for s in c.segments() if s.kind == "home"} == {f"A{i}.x" for i in range(1, 9)}
    with pytest.raises(SequenceError, match=r"items\[0\]\.corner: A1 cannot be brought to y\+: it has no wired y coil"):
        compile_sequence(rig_8, seq({"type": "home", "corner": "x+y+"}))
    # coils in series cannot move one MPM alone: refused, naming the channel
    with pytest.raises(SequenceError, match=r"channel ao0 drives A1\.x, A2\.x in series: this home pulse"):
        compile_sequence(rig_series, seq({"type": "home", "corner": "x-y-"}))


def test_every_item_asking_for_refused_currents_is_named_however_often_the_rig_compiled_them(rig_series: Rig) -> None:
    # What wired and checked is kept for the rig and not checked again; what was refused is,
    # for every item that asks for it, and on every compile: none of it hides behind the first.
    ok = {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 3, "width_ms": 1}
    partial = {"type": "pulse", "coils": ["A1.x"], "current_a": 2, "width_ms": 1}
    too_high = {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 6, "width_ms": 1}  # 12 V at 0.5 A/V
    wait = {"type": "wait", "ms": 1}
    compile_sequence(rig_series, seq(ok, wait, ok))
    for _ in range(2):
        with pytest.raises(SequenceError) as e:
            compile_sequence(rig_series, seq(ok, partial, wait, partial, too_high, wait, too_high, ok))
        series = sorted(p.loc for p in e.value.problems if "in series" in p.message)
        ranges = sorted(p.loc for p in e.value.problems if p.kind == "range")
        assert series == ["items[1]", "items[3]"]
        assert ranges == ["items[4]", "items[6]"]
