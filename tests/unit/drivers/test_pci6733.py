"""What one PCI-6733 is: a rig naming channels it lacks is named, with how many it has."""

from __future__ import annotations

from daqctl.drivers.pci6733 import PCI6733_CHANNELS, one_card_problem
from daqctl.rig.config import Rig


def test_the_shipped_rigs_of_one_card_fit_it(rig_2x2: Rig, rig_8: Rig) -> None:
    assert tuple(f"ao{i}" for i in range(8)) == PCI6733_CHANNELS
    assert one_card_problem(rig_2x2.daq) is None and one_card_problem(rig_8.daq) is None


def test_one_card_naming_four_cards_worth_of_channels_is_named(rig_2x2: Rig) -> None:
    one = rig_2x2.daq.model_copy(update={"channels": [f"ao{i}" for i in range(32)]})
    problem = one_card_problem(one)
    assert problem is not None
    assert (problem.loc, problem.value, problem.limit) == ("daq.channels", 32, 8)
    assert problem.message == (
        "32 channels named; one PCI-6733 has 8 (ao0–ao7); a rig of several cards is not supported yet"
    )


def test_daa_4x4_on_four_cards_is_not_one_cards(rig_4x4: Rig) -> None:
    problem = one_card_problem(rig_4x4.daq)
    assert problem is not None
    assert (problem.loc, problem.value, problem.limit) == ("daq.cards", 4, 1)
    assert problem.message == (
        "4 cards named (Dev1, Dev2, Dev3, Dev4); this driver drives one PCI-6733; "
        "a rig of several cards is not supported yet"
    )


def test_a_channel_past_ao7_is_named_even_among_few(rig_2x2: Rig) -> None:
    few = rig_2x2.daq.model_copy(update={"channels": ["ao0", "ao12"]})
    problem = one_card_problem(few)
    assert problem is not None and problem.loc == "daq.channels"
    assert problem.message.startswith("ao12 not on the card: one PCI-6733 has 8 (ao0–ao7)")
