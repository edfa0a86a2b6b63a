"""Rig config: the shipped rigs load; a bad rig fails with the key path and the reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from daqctl.errors import ConfigError
from daqctl.rig.config import Rig, load_rig, load_rig_text
from tests.conftest import RIGS, SERIES_RIG


def test_daa_2x2_matches_its_paper(rig_2x2: Rig) -> None:
    assert rig_2x2.daq.model == "PCI-6733"
    assert rig_2x2.daq.sample_rate_hz == 100_000
    assert rig_2x2.actuator_ids == ["A1", "A2", "A3", "A4"]
    assert [c.channel for c in rig_2x2.coils] == [f"ao{i}" for i in range(8)]
    assert all(len(rig_2x2.coils_on_channel(f"ao{i}")) == 1 for i in range(8))
    assert rig_2x2.daq.lsb_v == pytest.approx(20 / 65536)


def test_conveyor_8_has_one_channel_per_x_coil_and_unwired_y(rig_8: Rig) -> None:
    x = [c for c in rig_8.coils if c.axis == "x"]
    y = [c for c in rig_8.coils if c.axis == "y"]
    assert len(rig_8.actuator_ids) == 8
    assert sorted(c.channel for c in x if c.channel) == [f"ao{i}" for i in range(8)]
    assert all(c.channel is None for c in y) and len(y) == 8


def test_daa_4x4_is_sixteen_daa_2x2_edas_on_a_4x4_grid(rig_4x4: Rig, rig_2x2: Rig) -> None:
    assert rig_4x4.actuator_ids == [f"A{n}" for n in range(1, 17)]
    for n, actuator in enumerate(rig_4x4.array.actuators):  # row-major from the origin
        row, col = divmod(n, 4)
        assert actuator.position_mm == pytest.approx((9.9 * col, 9.9 * row)), actuator.id
    assert rig_4x4.array.pitch_mm == rig_2x2.array.pitch_mm == 9.9
    assert rig_4x4.limits == rig_2x2.limits
    like = {"channels", "cards", "sync"}
    assert rig_4x4.daq.model_dump(exclude=like) == rig_2x2.daq.model_dump(exclude=like)
    four, two = rig_4x4.physics, rig_2x2.physics
    assert four is not None and two is not None
    assert four.model_dump(exclude={"plate", "plates"}) == two.model_dump(exclude={"plate", "plates"})
    assert rig_4x4.planner is None


def test_daa_4x4_has_each_of_its_32_coils_on_its_own_channel_and_converter(rig_4x4: Rig, rig_2x2: Rig) -> None:
    # Four cards, one per row of EDAs: A<n>'s coils are the (2n-1)th and 2nth channels, eight a card.
    assert rig_4x4.daq.channels == [f"Dev{card}/ao{ch}" for card in range(1, 5) for ch in range(8)]
    assert [c.name for c in rig_4x4.coils] == [f"A{n}.{axis}" for n in range(1, 17) for axis in "xy"]
    assert [c.channel for c in rig_4x4.coils] == rig_4x4.daq.channels
    assert all(len(rig_4x4.coils_on_channel(ch)) == 1 for ch in rig_4x4.daq.channels)
    assert [c.channel for c in rig_4x4.converters] == rig_4x4.daq.channels
    like_2x2 = {c.model_dump_json(exclude={"channel"}) for c in rig_2x2.converters}
    assert {c.model_dump_json(exclude={"channel"}) for c in rig_4x4.converters} == like_2x2
    assert all(c.sign == 1 and c.limits is None for c in rig_4x4.coils)


def _mpm_tops_under(
    rig: Rig, center_mm: tuple[float, float], size_mm: tuple[float, float]
) -> tuple[set[str], set[str]]:
    """The MPMs whose top is under a plate in every corner of the stroke, and those it touches in any."""
    assert rig.physics is not None
    half = [rig.physics.mpm.dimensions_mm[k] / 2 for k in (0, 1)]
    reach = rig.physics.geometry.stroke_mm / 2
    wholly, partly = set(), set()
    for a in rig.array.actuators:
        lo = [a.position_mm[k] - half[k] - reach for k in (0, 1)]
        hi = [a.position_mm[k] + half[k] + reach for k in (0, 1)]
        edge_lo = [center_mm[k] - size_mm[k] / 2 for k in (0, 1)]
        edge_hi = [center_mm[k] + size_mm[k] / 2 for k in (0, 1)]
        if all(edge_lo[k] <= lo[k] and hi[k] <= edge_hi[k] for k in (0, 1)):
            wholly.add(a.id)
        if all(lo[k] < edge_hi[k] and edge_lo[k] < hi[k] for k in (0, 1)):
            partly.add(a.id)
    return wholly, partly


def test_daa_4x4s_two_plates_start_apart_each_on_four_mpm_tops(rig_4x4: Rig, rig_2x2: Rig) -> None:
    assert rig_4x4.physics is not None and rig_2x2.physics is not None
    left, right = rig_4x4.physics.all_plates
    assert (left.name, right.name) == ("left", "right")
    assert rig_4x4.physics.plate == left  # what reads one plate reads the first
    one = rig_2x2.physics.plate
    for plate in (left, right):
        assert (plate.mass_mg, plate.size_mm, plate.rotation) == (one.mass_mg, one.size_mm, True)
    assert left.start_center_mm is not None and right.start_center_mm is not None
    # Side by side along x with a gap, level along y: the footprints do not meet.
    gap_mm = right.start_center_mm[0] - left.start_center_mm[0] - (left.size_mm[0] + right.size_mm[0]) / 2
    assert gap_mm == pytest.approx(1.1)
    assert left.start_center_mm[1] == right.start_center_mm[1]
    assert _mpm_tops_under(rig_4x4, left.start_center_mm, left.size_mm) == ({"A5", "A6", "A9", "A10"},) * 2
    assert _mpm_tops_under(rig_4x4, right.start_center_mm, right.size_mm) == ({"A7", "A8", "A11", "A12"},) * 2


def test_daa_4x4_with_its_plates_overlapping_is_refused_by_name() -> None:
    text = (RIGS / "daa-4x4.toml").read_text(encoding="utf-8")
    moved = text.replace("start_center_mm = [26.4, 14.85]", "start_center_mm = [24.0, 14.85]")
    assert moved != text
    with pytest.raises(ConfigError) as e:
        load_rig_text(moved, "daa-4x4-overlapping")
    assert [p.loc for p in e.value.problems] == ["physics"]
    assert "plates[1].start_center_mm: it starts overlapping plates[0] ('left')" in e.value.problems[0].message


def test_coil_limits_merge_overrides_and_converter(rig_series: Rig) -> None:
    text = SERIES_RIG.replace(
        'name = "A1.x"\nchannel = "ao0"', 'name = "A1.x"\nchannel = "ao0"\nlimits = {max_pulse_ms = 30}'
    )
    rig = load_rig_text(text)
    assert rig.coil_limits("A1.x").max_pulse_ms == 30
    assert rig.coil_limits("A2.x").max_pulse_ms == rig.limits.max_pulse_ms


@pytest.mark.parametrize(
    ("edit", "loc", "reason"),
    [
        (("gain_a_per_v = 0.5", "gain_a_per_v = 0"), "converters[0].gain_a_per_v", "must not be zero"),
        (('channels = ["ao0", "ao1"]', 'channels = ["ao0", "dac1"]'), "daq.channels", "'dac1'"),
        (('name = "A2.y"', 'name = "A9.y"'), "", "actuator 'A9' is not in array.actuators"),
        (("[daq]", "[daq]\nsample_rate_hz = 2e6"), "daq", "exceeds the card's max_update_rate_hz"),
        (("[daq]", "[daq]\nbogus = 1"), "daq.bogus", "Extra inputs are not permitted"),
        (("gain_a_per_v = 1.0", "gain_a_per_v = nan"), "converters[1].gain_a_per_v", "finite"),
        (('name = "A1.y"', 'name = "A1-y"'), "coils[2].name", "'<actuator>.<axis>'"),
    ],
)
def test_bad_rig_names_key_path_and_reason(edit: tuple[str, str], loc: str, reason: str) -> None:
    text = SERIES_RIG.replace(*edit, 1)
    assert text != SERIES_RIG
    with pytest.raises(ConfigError) as e:
        load_rig_text(text, "bad.toml")
    lines = e.value.lines()
    assert any(line.startswith(loc) and reason in line for line in lines), lines


def test_a_sample_rate_the_card_cannot_make_is_refused_naming_the_nearest_it_can() -> None:
    # 20 MHz / 300 kHz = 66.7: DAQmx would play 20 MHz / 67 = 298.5 kHz, every pulse 0.5 % longer.
    with pytest.raises(ConfigError) as e:
        load_rig_text(SERIES_RIG.replace("[daq]", "[daq]\nsample_rate_hz = 300_000", 1), "bad.toml")
    (line,) = [x for x in e.value.lines() if x.startswith("daq")]
    assert "300000 is not a rate the PCI-6733 makes" in line
    assert "298507.463 Hz (N = 67)" in line and "303030.303 Hz (N = 66)" in line
    for exact in ("250_000", "1_000_000", "40_000"):  # 20 MHz / 80, / 20, / 500
        assert load_rig_text(SERIES_RIG.replace("[daq]", f"[daq]\nsample_rate_hz = {exact}", 1)).daq


@pytest.mark.parametrize(
    ("edit", "loc", "value"),
    [
        (("[limits]\n", "[limits]\nmin_off_ms = 0\n"), "limits.min_off_ms", "0 ms"),
        (("[limits]\n", "[limits]\nmin_off_ms = 3.4\n"), "limits.min_off_ms", "3.4 ms"),
        (
            ('name = "A2.y"\nchannel = "ao3"', 'name = "A2.y"\nchannel = "ao3"\nlimits = {min_off_ms = 1}'),
            "coils[3].limits.min_off_ms",
            "1 ms",
        ),
    ],
)
def test_a_min_off_time_below_the_lags_floor_is_refused_naming_the_floor(
    edit: tuple[str, str], loc: str, value: str
) -> None:
    # 0.5 ms lag, 10 A: the current needs 0.5 ms · ln(10 A / 10 mA) = 3.454 ms to fall under 10 mA;
    # a shorter minimum off-time would end pulses the coil never stopped carrying (0: no bridging).
    text = (RIGS / "daa-2x2.toml").read_text().replace(*edit, 1)
    with pytest.raises(ConfigError) as e:
        load_rig_text(text, "bad.toml")
    line = next(x for x in e.value.lines() if loc in x)
    assert f"{loc}: {value} is below the 3.454 ms floor of coil A" in line
    ok = (RIGS / "daa-2x2.toml").read_text().replace("[limits]\n", "[limits]\nmin_off_ms = 3.5\n", 1)
    assert load_rig_text(ok).min_off_ms("A1.x") == 3.5


def test_coil_on_channel_without_converter_is_named() -> None:
    text = SERIES_RIG.replace('[[converters]]\nchannel = "ao1"\ngain_a_per_v = 1.0\noffset_a = 0.002\n', "")
    with pytest.raises(ConfigError) as e:
        load_rig_text(text)
    assert any("coils[2].channel: no converter is configured on 'ao1'" in line for line in e.value.lines())


def test_toml_syntax_error_is_one_clear_line() -> None:
    with pytest.raises(ConfigError) as e:
        load_rig_text("name = \n", "broken.toml")
    assert "not valid TOML" in str(e.value)


def test_cli_bad_rig_exits_2_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SERIES_RIG.replace("gain_a_per_v = 0.5", "gain_a_per_v = 0"))
    seq = tmp_path / "s.json"
    seq.write_text('{"items": [{"type": "wait", "ms": 1}]}')
    r = subprocess.run(
        [sys.executable, "-m", "daqctl.cli.main", "validate", str(seq), "--rig", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "error: converters[0].gain_a_per_v: gain_a_per_v must not be zero" in r.stderr


def test_missing_rig_file_is_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read rig file"):
        load_rig(tmp_path / "nope.toml")


def test_shipped_rigs_all_load() -> None:
    for path in RIGS.glob("*.toml"):
        assert load_rig(path).name


def test_model_copy_refreshes_cached_lookups(rig_series: Rig) -> None:
    assert rig_series.converter_by_channel["ao0"].gain_a_per_v == 0.5  # fills the cache
    conv = [c.model_copy(update={"gain_a_per_v": 2.0}) if c.channel == "ao0" else c for c in rig_series.converters]
    copy = rig_series.model_copy(update={"converters": conv})
    assert copy.converter_by_channel["ao0"].gain_a_per_v == 2.0
    assert rig_series.converter_by_channel["ao0"].gain_a_per_v == 0.5


def test_a_converter_offset_beyond_the_flow_threshold_is_refused() -> None:
    # 0 V is not 0 A: with 0 V in, a 3 A offset would drive 3 A through every wait, zero and
    # e-stop. Refused (rather than counted) because such a current never ends: the coil would
    # be "carrying current" 100 % of the time, and no sequence could ever pass the duty check.
    text = SERIES_RIG.replace("offset_a = 0.002", "offset_a = 3.0")
    with pytest.raises(ConfigError) as e:
        load_rig_text(text, "offset.toml")
    (line,) = e.value.lines()
    assert line.startswith("converters[1].offset_a: offset 3 A is beyond ±0.01 A")
    assert "calibrate the converter's zero" in line
    for ok in ("0.01", "-0.01", "0.0"):
        assert load_rig_text(SERIES_RIG.replace("offset_a = 0.002", f"offset_a = {ok}")).converters[
            1
        ].offset_a == float(ok)


def test_min_off_time_derives_from_the_converter_lag_or_is_set(rig_2x2: Rig, rig_series: Rig) -> None:
    # τ·ln(I_max / 10 mA): 0.5 ms · ln(1000) on the shipped rig's 10 A coils
    assert rig_2x2.min_off_ms("A1.x") == pytest.approx(3.4539, abs=1e-4)
    assert rig_series.min_off_ms("A1.x") == 0.0  # no lag declared: the current follows the card
    text = SERIES_RIG.replace(
        'name = "A1.x"\nchannel = "ao0"', 'name = "A1.x"\nchannel = "ao0"\nlimits = {min_off_ms = 7}'
    )
    rig = load_rig_text(text + "\n[limits]\nmin_off_ms = 2.5\n")
    assert rig.min_off_ms("A1.x") == 7.0 and rig.min_off_ms("A2.x") == 2.5
