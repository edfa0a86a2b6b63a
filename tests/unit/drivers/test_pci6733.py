"""What one PCI-6733 is: a card asked for channels it lacks is named, with how many it has."""

from __future__ import annotations

from daqctl.drivers.cards import card_roles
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
        "32 channels named on Dev1; one PCI-6733 has 8 (ao0–ao7); name each card in [[daq.cards]]"
    )


def test_daa_4x4_on_four_cards_is_not_one_cards(rig_4x4: Rig) -> None:
    problem = one_card_problem(rig_4x4.daq)
    assert problem is not None
    assert (problem.loc, problem.value, problem.limit) == ("daq.cards", 4, 1)
    assert problem.message == (
        "4 cards named (Dev1, Dev2, Dev3, Dev4); one driver drives one PCI-6733: "
        "give each card's driver its part (daqctl.drivers.cards.card_roles)"
    )


def test_each_card_of_daa_4x4_is_judged_on_its_own_channels(rig_4x4: Rig) -> None:
    roles = card_roles(rig_4x4.daq)
    assert [r.device for r in roles] == ["Dev1", "Dev2", "Dev3", "Dev4"]
    assert [one_card_problem(rig_4x4.daq, r) for r in roles] == [None] * 4
    nine = roles[2].__class__(device="Dev3", channels=(*roles[2].channels, "ao8"), rig_channels=())
    problem = one_card_problem(rig_4x4.daq, nine)
    assert problem is not None and problem.loc == "daq.cards[Dev3].channels"
    assert problem.message == "9 channels named on Dev3; one PCI-6733 has 8 (ao0–ao7)"
    past = roles[1].__class__(device="Dev2", channels=("ao0", "ao8"), rig_channels=())
    problem = one_card_problem(rig_4x4.daq, past)
    assert problem is not None and problem.message == "ao8 not on Dev2: one PCI-6733 has 8 (ao0–ao7)"


def test_a_channel_past_ao7_is_named_even_among_few(rig_2x2: Rig) -> None:
    few = rig_2x2.daq.model_copy(update={"channels": ["ao0", "ao12"]})
    problem = one_card_problem(few)
    assert problem is not None and problem.loc == "daq.channels"
    assert problem.message == "ao12 not on Dev1: one PCI-6733 has 8 (ao0–ao7)"
