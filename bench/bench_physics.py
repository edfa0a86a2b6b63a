"""Real-time factor of the simulator physics (simulated device time / wall time), against its baseline.

Two runs, each played through the simulated PCI-6733 with the plant attached, as the CLI
does (compiler, simulated card, plant and plate report: the whole run):

* one 2×2 step on ``daa-2x2`` with the plate's rotation on (driving pulse + four returns:
  100 ms of device time);
* [Conveyor8]'s long-range run on ``conveyor-8``: 400 sequences at 5 A (72 s of device time).

Each is timed on this kernel and, alternately in the same process, on the frozen kernel it
replaced (``tests.physics_reference``, commit 8d559f9: today's code path before
the rewrite into named steps), so the ratio holds on a busy machine; the factors recorded
before that rewrite are printed too, labelled as such. Then what the wall time went to (the integrator alone against
the rest; steps taken and skipped at rest, Gauss–Seidel sweeps) and what the plate's rotation
costs. Not a test: no timing is asserted. ``python bench/bench_physics.py [--quick]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daqctl.rig import Rig, load_rig  # noqa: E402
from daqctl.sequences import (  # noqa: E402
    CompiledSequence,
    compile_sequence,
    parse_sequence,
)
from daqctl.sim_backend.physics import kernel  # noqa: E402
from daqctl.sim_backend.physics.plant import ArrayPlant  # noqa: E402
from daqctl.sim_backend.physics.run import play_on_plant  # noqa: E402
from tests.physics_reference.plant import ArrayPlant as ReferencePlant  # noqa: E402
from tests.physics_reference.run import play_on_plant as play_on_reference  # noqa: E402

#: This bench's whole-run factors before the kernel's rewrite (2026-12-15, the shared 2-core box, three runs).
RECORDED_BEFORE = {"daa-2x2": "30-34x", "conveyor-8": "28-45x"}


def step(axis: str, driving_a: float, return_a: float, repeat: int) -> dict[str, Any]:
    item = {"type": "step", "axis": axis, "direction": "+", "driving_a": driving_a, "return_a": return_a}
    return {"pulse_ms": 20, "items": [{**item, "holding_a": 0.0, "repeat": repeat}]}


def alternate(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, list[float]]:
    """Wall time of each function, called in turn ``repeats`` times (so load hits all alike)."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    return times


def integrator_alone(plant_cls: type[Any], rig: Rig, compiled: CompiledSequence) -> Callable[[], object]:
    """The sequence's samples handed to a fresh plant in one block: the integrator without card or compiler."""
    volts = compiled.volts()

    def run() -> object:
        plant = plant_cls(rig)
        plant.on_played(0.0, compiled.sample_rate_hz, compiled.channels, volts)
        return plant

    return run


def report(name: str, rig_file: str, seq: dict[str, Any], repeats: int) -> None:
    rig = load_rig(ROOT / "deploy" / "rigs" / rig_file)
    t = time.perf_counter()
    warm_up = step("x", 3.0, 7.0, 1)  # force maps and JIT, both kernels
    play_on_plant(rig, warm_up)
    play_on_reference(rig, warm_up)
    warm = time.perf_counter() - t
    compiled = compile_sequence(rig, parse_sequence(seq))
    device = compiled.summary.duration_s
    whole = alternate({"new": lambda: play_on_plant(rig, seq), "old": lambda: play_on_reference(rig, seq)}, repeats)
    alone = alternate(
        {"new": integrator_alone(ArrayPlant, rig, compiled), "old": integrator_alone(ReferencePlant, rig, compiled)},
        repeats,
    )
    key = rig_file.removesuffix(".toml")
    print(f"{name}: {device:.3f} s of device time (first runs incl. force maps/JIT: {warm:.2f} s)")
    for label, times in (("whole run", whole), ("integrator alone", alone)):
        new, old = min(times["new"]), min(times["old"])
        ratios = sorted(o / n for o, n in zip(times["old"], times["new"], strict=True))
        print(
            f"  {label:16s} this kernel {new * 1e3:8.1f} ms -> {device / new:4.0f}x real time | "
            f"frozen kernel, same process {old * 1e3:8.1f} ms -> {device / old:4.0f}x | "
            f"speed-up {old / new:.2f} (alternated pairs: median {statistics.median(ratios):.2f}, "
            f"range {ratios[0]:.2f}-{ratios[-1]:.2f}; best of {repeats})"
        )
    print(f"  recorded before the rewrite by this bench (whole run): {RECORDED_BEFORE[key]}")
    plant, _, motion = play_on_plant(rig, seq)
    c = plant.counters()
    possible = device / plant.dt_s
    kern = min(alone["new"])
    print(
        f"  integrator: {c['steps']} of {possible:.0f} steps of {plant.dt_s * 1e6:.0f} µs taken "
        f"({100 * c['steps'] / possible:.1f} %; the rest skipped at rest), "
        f"{c['pgs_sweeps'] / max(c['steps'], 1):.1f} Gauss–Seidel sweeps/step (max {kernel.PGS_ITERATIONS}), "
        f"{c['support_solves']} support solves; {1e9 * kern / max(c['steps'], 1):.0f} ns per step taken; "
        f"{100 * kern / min(whole['new']):.0f} % of the whole run"
    )
    steps = motion["steps_um"]
    assert isinstance(steps, list)
    print(f"  plate: displacement {motion['displacement_um']} µm over {len(steps)} steps")


def rotation_cost(repeats: int) -> None:
    """The 2×2 step's integrator with and without the plate's rotation, measured in alternation."""
    rig = load_rig(ROOT / "deploy" / "rigs" / "daa-2x2.toml")
    assert rig.physics is not None
    ph = rig.physics
    flat = rig.model_copy(
        update={"physics": ph.model_copy(update={"plate": ph.plate.model_copy(update={"rotation": False})})}
    )
    seq = parse_sequence(step("x", 3.0, 7.0, 1))
    turning = integrator_alone(ArrayPlant, rig, compile_sequence(rig, seq))
    still = integrator_alone(ArrayPlant, flat, compile_sequence(flat, seq))
    turning()
    still()
    times = alternate({"turning": turning, "still": still}, repeats)
    device = compile_sequence(rig, seq).summary.duration_s
    t_turn, t_still = min(times["turning"]), min(times["still"])
    print(
        f"plate rotation (daa-2x2 step, integrator alone): {device / t_turn:.0f}x with it, {device / t_still:.0f}x "
        f"without; it costs {t_turn / t_still:.2f}x the time"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a rough look, not a measurement)")
    args = ap.parse_args(argv)
    few = args.quick
    report(
        "daa-2x2, one x step at 3 A, rotation on (driving + four 7 A returns)",
        "daa-2x2.toml",
        step("x", 3.0, 7.0, 1),
        10 if few else 60,
    )
    rotation_cost(5 if few else 20)
    report(
        "conveyor-8, [Conveyor8] long range: 400 sequences at 5 A",
        "conveyor-8.toml",
        step("x", 5.0, 5.0, 400),
        1 if few else 3,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
