"""A rig of several cards: ``[[daq.cards]]`` and ``[daq.sync]``, read one way only."""

from __future__ import annotations

import pytest

from daqctl.drivers.cards import card_roles
from daqctl.errors import ConfigError
from daqctl.rig.config import DaqConfig, Rig, load_rig_text
from tests.conftest import RIGS

RIG_4X4 = (RIGS / "daa-4x4.toml").read_text(encoding="utf-8")


def _problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as e:
        load_rig_text(text, "edited")
    return e.value.lines()


def test_daa_4x4_is_four_cards_with_dev1_the_master(rig_4x4: Rig) -> None:
    daq = rig_4x4.daq
    assert daq.several_cards and daq.master_device == daq.device == "Dev1"
    assert [c.device for c in daq.card_list()] == ["Dev1", "Dev2", "Dev3", "Dev4"]
    assert all(c.channels == [f"ao{i}" for i in range(8)] for c in daq.card_list())
    assert daq.card_of("Dev3/ao5") == ("Dev3", "ao5")
    # The slaves follow the master's own terminals (no RTSI line named: DAQmx routes them).
    assert daq.sample_clock_source("Dev1") is None and daq.start_trigger_source("Dev1") is None
    assert daq.sample_clock_source("Dev4") == "/Dev1/ao/SampleClock"
    assert daq.start_trigger_source("Dev4") == "/Dev1/ao/StartTrigger"


def test_one_card_reads_as_a_list_of_one(rig_2x2: Rig) -> None:
    daq = rig_2x2.daq
    assert not daq.several_cards
    (card,) = daq.card_list()
    assert (card.device, card.channels) == ("Dev1", daq.channels)
    assert daq.card_of("ao3") == ("Dev1", "ao3")


def test_named_rtsi_lines_are_read_at_each_slave_and_the_master_may_be_any_card() -> None:
    daq = DaqConfig.model_validate(
        {
            "cards": [{"device": "Dev1", "channels": ["ao0"]}, {"device": "Dev2", "channels": ["ao0", "ao1"]}],
            "sync": {"master": "Dev2", "sample_clock_line": "RTSI0", "start_trigger_line": "RTSI1"},
        }
    )
    assert daq.device == "Dev2" and [c.device for c in daq.card_list()] == ["Dev2", "Dev1"]
    assert daq.channels == ["Dev1/ao0", "Dev2/ao0", "Dev2/ao1"]  # rows in the rig's card order
    assert daq.sample_clock_source("Dev1") == "/Dev1/RTSI0"
    assert daq.start_trigger_source("Dev1") == "/Dev1/RTSI1"


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        # Channels named both ways: refused, whichever key repeats them.
        (
            ('[daq]\nmodel = "PCI-6733"', '[daq]\nchannels = ["ao0"]\nmodel = "PCI-6733"'),
            "daq: channels: a rig of several cards names its channels in [[daq.cards]] only",
        ),
        (
            ('[daq]\nmodel = "PCI-6733"', '[daq]\ndevice = "Dev9"\nmodel = "PCI-6733"'),
            "daq: device: a rig of several cards names its channels in [[daq.cards]] only",
        ),
        (('device = "Dev4"', 'device = "Dev3"'), "daq: cards[3].device: 'Dev3' is named by more than one card"),
        (('master = "Dev1"', 'master = "Dev7"'), "daq: sync.master: 'Dev7' is not one of the cards"),
        (('master = "Dev1"', 'master = "Dev1"\nspeed = 2'), "daq.sync.speed: Extra inputs are not permitted"),
        (
            ('master = "Dev1"', 'master = "Dev1"\nsample_clock_line = "RTSI2"\nstart_trigger_line = "RTSI2"'),
            "sample_clock_line and start_trigger_line are both RTSI2: one RTSI line carries one signal",
        ),
        (('master = "Dev1"', 'sample_clock_line = "RTSI7"'), "daq.sync.sample_clock_line: String should match"),
        (('device = "Dev2"\nchannels = ["ao0"', 'device = "Dev2"\nchannels = ["a0"'), "'a0' is not an analog output"),
    ],
)
def test_a_bad_cards_table_is_refused_naming_where(edit: tuple[str, str], expected: str) -> None:
    assert edit[0] in RIG_4X4
    lines = _problems(RIG_4X4.replace(edit[0], edit[1], 1))
    assert any(expected in line for line in lines), lines


def test_a_coil_on_a_card_the_rig_does_not_name_is_refused() -> None:
    lines = _problems(RIG_4X4.replace('channel = "Dev4/ao7"', 'channel = "Dev5/ao7"'))
    assert any("'Dev5/ao7' is not one of daq.channels" in line for line in lines), lines


def test_sync_without_cards_is_refused(rig_2x2: Rig) -> None:
    with pytest.raises(ValueError, match="sync: only a rig of several cards"):
        DaqConfig.model_validate({"sync": {"master": "Dev1"}})


def test_one_card_in_a_cards_list_is_refused() -> None:
    with pytest.raises(ValueError, match="cards\n  List should have at least 2 items"):
        DaqConfig.model_validate({"cards": [{"device": "Dev1", "channels": ["ao0"]}]})


def test_each_card_plays_its_part_the_master_first(rig_4x4: Rig, rig_2x2: Rig) -> None:
    master, *slaves = card_roles(rig_4x4.daq)
    assert master.device == "Dev1" and master.is_master
    assert master.export_sample_clock_to is None and master.export_start_trigger_to is None
    assert master.rig_channels == tuple(f"Dev1/ao{i}" for i in range(8))
    assert [s.device for s in slaves] == ["Dev2", "Dev3", "Dev4"]
    for s in slaves:
        assert not s.is_master and s.channels == tuple(f"ao{i}" for i in range(8))
        assert (s.sample_clock_source, s.start_trigger_source) == ("/Dev1/ao/SampleClock", "/Dev1/ao/StartTrigger")
    (one,) = card_roles(rig_2x2.daq)
    assert one.is_master and one.channels == one.rig_channels == tuple(rig_2x2.daq.channels)
    lines = DaqConfig.model_validate(
        {
            "cards": [{"device": "Dev1", "channels": ["ao0"]}, {"device": "Dev2", "channels": ["ao0"]}],
            "sync": {"sample_clock_line": "RTSI0", "start_trigger_line": "RTSI1"},
        }
    )
    master, slave = card_roles(lines)
    assert (master.export_sample_clock_to, master.export_start_trigger_to) == ("/Dev1/RTSI0", "/Dev1/RTSI1")
    assert (slave.sample_clock_source, slave.start_trigger_source) == ("/Dev2/RTSI0", "/Dev2/RTSI1")
