"""Play a sequence, letting the coils cool first when the thermal interlocks would refuse it now.

Why: a long scan or trajectory at high currents fills the coils' I²t budget (and the duty
window) faster than the leaky accumulator empties it ([DAA2x2] gives no thermal data; the
rig's limits are conservative). The interlocks refuse such a sequence before any sample is
written; waiting at 0 V lets the accumulator decay (``H·e^(−t/τ)``) and the same sequence
is then accepted. The check is the interlocks' own, every time: this only waits.
"""

from __future__ import annotations

from daqctl.control import RigController
from daqctl.errors import InterlockTripped
from daqctl.models import SequenceSummary
from daqctl.sequences import Sequence, parse_sequence

#: Interlock refusals that time at 0 V clears (I²t, duty); a current or pulse-width refusal never clears.
THERMAL_CODE = "interlock.tripped"


def run_cooled(
    controller: RigController, sequence: Sequence, *, max_wait_s: float = 120.0
) -> tuple[SequenceSummary, float]:
    """Run ``sequence``; while the thermal interlocks refuse it, play a 0 V wait of τ/2 and try again.

    Returns:
        The run's summary and the seconds waited.

    Raises:
        InterlockTripped: refused for another reason, or still refused after ``max_wait_s``.
    """
    waited = 0.0
    tau = min(controller.rig.coil_limits(c.name).cooling_tau_s for c in controller.rig.coils)
    pause_s = max(0.1, tau / 2)
    while True:
        try:
            controller.check(sequence, validation_only=True)
        except InterlockTripped as e:
            if e.code != THERMAL_CODE or waited + pause_s > max_wait_s:
                raise
            wait = parse_sequence({"name": "cooling", "items": [{"type": "wait", "ms": pause_s * 1000.0}]})
            summary = controller.run(wait)
            if summary.outcome != "completed":
                return summary, waited
            waited += pause_s
            continue
        return controller.run(sequence), waited
