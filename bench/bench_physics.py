"""Real-time factor of the simulator physics (simulated device time / wall time), against the kernel it replaced.

Three runs, each played through the simulated PCI-6733 with the plant attached, as the CLI
does (compiler, simulated card, plant and plate report: the whole run):

* one 2×2 step on ``daa-2x2`` with the plate's rotation on (driving pulse + four returns:
  100 ms of device time);
* [Conveyor8]'s long-range run on ``conveyor-8``: 400 sequences at 5 A (72 s of device time);
* three x steps at 3 A on ``daa-4x4``, its two 22 mm plates each stepping (1 s of device time).

Each is timed on this kernel and, alternately in the same process, on the kernel before it
(``BASELINE``: the one plate over every MPM, Gauss–Seidel over all of them every step), taken
from the repository's history with ``git archive`` into a cache directory (no copy of it is
kept in the tree), so that the ratio holds on a busy machine. That kernel cannot carry two
plates: the 4 × 4 case has no baseline. Then what the integrator did (steps taken, how the
plates were solved). Not a test: no timing is asserted. ``python bench/bench_physics.py [--quick]``
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import statistics
import subprocess
import sys
import tarfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daqctl.rig import Rig, load_rig  # noqa: E402
from daqctl.sequences import CompiledSequence, compile_sequence, parse_sequence  # noqa: E402
from daqctl.sim_backend.physics.plant import ArrayPlant  # noqa: E402
from daqctl.sim_backend.physics.run import play_on_plant  # noqa: E402

#: The kernel before several plates and the checked supports (main before them).
BASELINE = "b74b415134f9cc36cc5e0ee6924617fa5e0f8090"
#: Its whole-run factors, measured by this bench before the change (2026-12-21, the shared 2-core box).
RECORDED = {"daa-2x2": "31-39x", "conveyor-8": "36-54x"}
#: The factors this simulator is to reach (whole run).
TARGET = {"daa-2x2": 50, "conveyor-8": 100, "daa-4x4": 25}


def baseline_physics(commit: str = BASELINE) -> ModuleType:
    """The physics package at ``commit``, as an importable package ``baseline_physics`` (extracted once, cached).

    Its imports of itself are renamed; everything else it imports (rig, compiler, simulated
    card) is today's, which reads the same rig files.
    """
    cache = (
        Path(os.environ.get("DAQCTL_CACHE_DIR", Path.home() / ".cache" / "daqctl")) / f"bench-baseline-{commit[:12]}"
    )
    pkg = cache / "baseline_physics"
    if not (pkg / "kernel.py").exists():
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", commit, "daqctl/sim_backend/physics"],
            check=True,
            capture_output=True,
        ).stdout
        pkg.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            for member in tar.getmembers():
                if member.isfile() and member.name.endswith(".py"):
                    f = tar.extractfile(member)
                    assert f is not None
                    text = f.read().decode().replace("daqctl.sim_backend.physics", "baseline_physics")
                    (pkg / Path(member.name).name).write_text(text)
    if str(cache) not in sys.path:
        sys.path.insert(0, str(cache))
    return importlib.import_module("baseline_physics")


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


def report(name: str, rig_file: str, seq: dict[str, Any], repeats: int, baseline: ModuleType | None) -> None:
    rig = load_rig(ROOT / "deploy" / "rigs" / rig_file)
    key = rig_file.removesuffix(".toml")
    t = time.perf_counter()
    warm_up = step("x", 3.0, 7.0, 1)  # force maps and JIT, both kernels
    play_on_plant(rig, warm_up)
    if baseline is not None:
        baseline.run.play_on_plant(rig, warm_up)
    warm = time.perf_counter() - t
    compiled = compile_sequence(rig, parse_sequence(seq))
    device = compiled.summary.duration_s
    whole_fns: dict[str, Callable[[], object]] = {"new": lambda: play_on_plant(rig, seq)}
    alone_fns: dict[str, Callable[[], object]] = {"new": integrator_alone(ArrayPlant, rig, compiled)}
    if baseline is not None:
        whole_fns["old"] = lambda: baseline.run.play_on_plant(rig, seq)
        alone_fns["old"] = integrator_alone(baseline.plant.ArrayPlant, rig, compiled)
    whole = alternate(whole_fns, repeats)
    alone = alternate(alone_fns, repeats)
    print(f"{name}: {device:.3f} s of device time (first runs incl. force maps/JIT: {warm:.2f} s)")
    for label, times in (("whole run", whole), ("integrator alone", alone)):
        new = min(times["new"])
        line = f"  {label:16s} this kernel {new * 1e3:8.1f} ms -> {device / new:4.0f}x real time"
        if "old" in times:
            old = min(times["old"])
            ratios = sorted(o / n for o, n in zip(times["old"], times["new"], strict=True))
            line += (
                f" | kernel before, same process {old * 1e3:8.1f} ms -> {device / old:4.0f}x | speed-up "
                f"{old / new:.2f} (alternated pairs: median {statistics.median(ratios):.2f}, "
                f"range {ratios[0]:.2f}-{ratios[-1]:.2f})"
            )
        else:
            line += " | the kernel before cannot carry two plates"
        print(line + f"; best of {repeats}")
    print(f"  target (whole run): {TARGET[key]}x; recorded before the change (whole run): {RECORDED.get(key, 'n/a')}")
    plant, _, motion = play_on_plant(rig, seq)
    c = plant.counters()
    possible = device / plant.dt_s
    kern = min(alone["new"])
    print(
        f"  integrator: {c['steps']} of {possible:.0f} steps of {plant.dt_s * 1e6:.0f} µs taken "
        f"({100 * c['steps'] / possible:.1f} %; the rest skipped at rest; {c['rest_steps']} of them taken from rest "
        f"as a converter drifted), {c['mpm_solves']} MPM solves "
        f"({c['mpm_solves'] / max(c['steps'], 1):.1f} a step of {len(plant.actuators)} MPMs), "
        f"{c['pgs_sweeps'] / max(c['steps'], 1):.1f} Gauss–Seidel sweeps a step; plate-steps held by resting MPMs "
        f"{c['held_plate_steps']} (tries refused {c['held_plate_misses']}), sliding over pinned MPMs "
        f"{c['pinned_plate_steps']} (refused {c['pinned_plate_misses']}); {c['support_solves']} support solves; "
        f"{1e9 * kern / max(c['steps'], 1):.0f} ns per step taken; "
        f"{100 * kern / min(whole['new']):.0f} % of the whole run"
    )
    plates = motion.get("plates")
    if isinstance(plates, dict):
        for pname, m in plates.items():
            print(f"  plate {pname}: displacement {m['displacement_um']} µm over {len(m['steps_um'])} steps")
    else:
        steps = motion["steps_um"]
        assert isinstance(steps, list)
        print(f"  plate: displacement {motion['displacement_um']} µm over {len(steps)} steps")


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a rough look, not a measurement)")
    ap.add_argument("--no-baseline", action="store_true", help="time this kernel only (no git history needed)")
    args = ap.parse_args(argv)
    few = args.quick
    baseline = None if args.no_baseline else baseline_physics()
    if baseline is not None:
        importlib.import_module("baseline_physics.run")
    report(
        "daa-2x2, one x step at 3 A, rotation on (driving + four 7 A returns)",
        "daa-2x2.toml",
        step("x", 3.0, 7.0, 1),
        10 if few else 60,
        baseline,
    )
    report(
        "conveyor-8, [Conveyor8] long range: 400 sequences at 5 A",
        "conveyor-8.toml",
        step("x", 5.0, 5.0, 400),
        1 if few else 3,
        baseline,
    )
    report(
        "daa-4x4, two 22 mm plates, three x steps at 3 A (driving + sixteen 7 A returns each)",
        "daa-4x4.toml",
        step("x", 3.0, 7.0, 3),
        2 if few else 10,
        None,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
