"""What the card's samples drive (``_drive.py``): each generation's records, built from the rig and the rate."""

from __future__ import annotations

import numpy as np
import pytest

from daqctl.rig.config import Rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.physics import ArrayPlant
from tests.conftest import step_seq


@pytest.mark.parametrize(
    ("rate_hz", "group", "substeps", "dt_s"),
    [
        (100_000.0, 1, 1, 1e-5),  # one sample, one 10 µs step
        (25_000.0, 1, 4, 1 / 25_000 / 4),
        (30_000.0, 1, 3, 1 / 30_000 / 3),  # 33.3 µs per sample: three steps of 11.1 µs
        (400_000.0, 4, 1, 4 / 400_000),  # four samples per 10 µs step
    ],
)
def test_the_integrator_step_fits_the_sample_rate(
    rig_2x2: Rig, rate_hz: float, group: int, substeps: int, dt_s: float
) -> None:
    plant = ArrayPlant(rig_2x2)
    assert plant.dt_s == pytest.approx(1e-5)  # the rig's, until samples come
    plant.on_played(0.0, rate_hz, ("ao0", "ao1"), np.zeros((2, 0)))
    model = plant.records.model[0]
    assert (int(model["group"]), int(model["substeps"])) == (group, substeps)
    assert plant.dt_s == pytest.approx(dt_s, rel=1e-12) and float(model["dt"]) == plant.dt_s
    assert int(model["hist_every"]) == max(1, int(rate_hz // 1000))


def test_a_new_generation_keeps_each_converter_output_by_channel_name(rig_2x2: Rig) -> None:
    """The converters lag: a generation starting mid-pulse, its channels reordered, starts from their outputs."""
    compiled = compile_sequence(rig_2x2, parse_sequence(step_seq("x", 5.0, 1.0)))
    volts = compiled.volts()
    rate = compiled.sample_rate_hz
    cut = int(np.argmax(np.abs(volts).max(axis=0) > 1.0)) + 10  # ten samples into the first pulse
    plant = ArrayPlant(rig_2x2)
    plant.on_played(0.0, rate, compiled.channels, volts[:, :cut])
    before = dict(zip(compiled.channels, plant.records.channel_state["current"].tolist(), strict=True))
    assert max(abs(a) for a in before.values()) > 0.5  # a coil is being driven at the cut
    reordered = tuple(reversed(compiled.channels))
    plant.on_played(cut / rate, rate, reordered, volts[::-1, :0])
    after = dict(zip(reordered, plant.records.channel_state["current"].tolist(), strict=True))
    assert after == before


def test_the_channel_order_changes_nothing_the_plant_does(rig_2x2: Rig) -> None:
    """Coils are wired by channel name: the same samples, rows in another order, move the plate alike."""
    compiled = compile_sequence(rig_2x2, parse_sequence(step_seq("y", 4.0)))
    volts = compiled.volts()
    in_order, reversed_rows = ArrayPlant(rig_2x2), ArrayPlant(rig_2x2)
    in_order.on_played(0.0, compiled.sample_rate_hz, compiled.channels, volts)
    reversed_rows.on_played(0.0, compiled.sample_rate_hz, tuple(reversed(compiled.channels)), volts[::-1])
    assert in_order.plate_position_um()[1] > 10.0  # it moved
    assert reversed_rows.plate_pose() == in_order.plate_pose()
    assert reversed_rows.corners() == in_order.corners()
