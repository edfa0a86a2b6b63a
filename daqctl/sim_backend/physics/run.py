"""Play a sequence on a fresh simulated card with the plant attached (tests, calibration, bench)."""

from __future__ import annotations

from typing import Any

from daqctl.drivers.base import Timing
from daqctl.rig import Rig
from daqctl.sequences import CompiledSequence, compile_sequence, parse_sequence
from daqctl.sim_backend.physics.plant import ArrayPlant, attach_plant, plate_motion
from daqctl.sim_backend.simdaq import SimDaq, simulated_capabilities


def play_on_plant(
    rig: Rig, sequence: dict[str, Any], *, seed: int | None = None, plant: ArrayPlant | None = None
) -> tuple[ArrayPlant, CompiledSequence, dict[str, object]]:
    """Compile ``sequence`` for ``rig``, stream it on a virtual-time :class:`SimDaq` driving the plant.

    Args:
        rig: A rig with physics.
        sequence: A sequence document (as decoded JSON).
        seed: Plant seed (default the rig's).
        plant: Continue on an existing plant (its MPM corners are the compiler's starting corners).

    Returns:
        The plant, the compiled sequence and :func:`plate_motion` of it.
    """
    corners = plant.corners() if plant is not None else None
    compiled = compile_sequence(rig, parse_sequence(sequence), corners)
    daq = SimDaq(simulated_capabilities(rig.daq), record=False)
    daq.open()
    if plant is None:
        p = attach_plant(daq, rig, seed=seed)
        if p is None:
            raise ValueError(f"rig {rig.name} has no [physics] table")
        plant = p
        offset = 0.0
    else:
        # the new card's clock starts at 0: the plant's device time goes on from where it ended
        offset = plant.end_s or 0.0
        resumed = plant

        def listener(t_s: float, rate: float, channels: tuple[str, ...], volts: Any) -> None:
            resumed.on_played(t_s + offset, rate, channels, volts)

        daq.add_listener(listener)
    t0 = daq.clock_s() + offset
    daq.configure(Timing(compiled.channels, compiled.sample_rate_hz, compiled.samples_per_channel, streamed=True))
    daq.start()
    for chunk in compiled.chunks():
        daq.write(chunk.volts)
    daq.wait(timeout_s=compiled.summary.duration_s + 1.0)
    daq.close()
    return plant, compiled, plate_motion(plant, compiled, t0_s=t0)
