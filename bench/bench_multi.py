"""Several objects planned together: success rate, makespan and plan time on random instances.

Instances (seeds fixed): 2 and 3 plates on the 4 × 4 array (deploy/rigs/daa-4x4.toml), 3 and 5 on an
8 × 8 array at the same 9.9 mm pitch (built here), every plate 22 × 22 mm, a 1 mm margin, each start
and target where at least three MPMs carry the plate and every two plates keep the margin. Compares,
on the same instances:

* daqctl's planner (:meth:`MultiPlanner.plan`, ``auto``: prioritised space-time A* with its fallbacks);
* the plain baseline: each object planned alone, no reservations (:meth:`MultiPlanner.independent`),
  which succeeds only where the lone paths happen to keep the margin;
* moving one object at a time: the same plan's steps one object a window (its ``one_at_a_time_windows``).

Prints per set the success rates, the makespan of the plans found against one at a time (ratio < 1:
planning together is faster), the plan times, and the 8 × 8 / 3 plates plan time against 1 s. Not a
test: numbers depend on the machine.
"""

from __future__ import annotations

import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daqctl.errors import PlanningError
from daqctl.planner import load_step_table
from daqctl.planner.multi import MultiPlanner
from daqctl.planner.support import ArrayTops
from daqctl.planner.trajectory import MultiTrajectory, parse_trajectory_document
from daqctl.rig import Rig, load_rig, load_rig_text

ROOT = Path(__file__).resolve().parents[1]
RIGS = ROOT / "deploy" / "rigs"
PLATE_UM = 22_000.0
MARGIN_UM = 1_000.0
PITCH_MM = 9.9
SETS = [("4x4", 4, 2, 8, 1), ("4x4", 4, 3, 8, 2), ("8x8", 8, 3, 8, 3), ("8x8", 8, 5, 8, 4)]


def array_rig(n: int) -> Rig:
    """An n × n array of daa-2x2's EDAs at its pitch, every coil on its own channel, eight a card (Dev1 master)."""
    chans = [f"Dev{k // 8 + 1}/ao{k % 8}" for k in range(2 * n * n)]
    lines = [f'name = "daa-{n}x{n}-bench"', "[daq]", "[daq.sync]", 'master = "Dev1"']
    for card in range((len(chans) + 7) // 8):
        own = ", ".join(f'"ao{j}"' for j in range(min(8, len(chans) - 8 * card)))
        lines += ["[[daq.cards]]", f'device = "Dev{card + 1}"', f"channels = [{own}]"]
    lines += ["[array]", f"pitch_mm = {PITCH_MM}"]
    for r in range(n):
        for c in range(n):
            k = r * n + c + 1
            lines += ["[[array.actuators]]", f'id = "A{k}"', f"position_mm = [{PITCH_MM * c:.4f}, {PITCH_MM * r:.4f}]"]
    for ch in chans:
        lines += ["[[converters]]", f'channel = "{ch}"']
    for a in range(1, n * n + 1):
        for axis, off in (("x", 0), ("y", 1)):
            lines += ["[[coils]]", f'name = "A{a}.{axis}"', f'channel = "{chans[2 * (a - 1) + off]}"']
    return load_rig_text("\n".join(lines), "<bench>")


def instance(rig: Rig, tops: ArrayTops, k: int, rng: random.Random) -> MultiTrajectory | None:
    """Random starts and targets for ``k`` plates (each carried, every two the margin apart), or ``None``."""
    pos = tops.centres_um
    lo, hi = pos.min(axis=0) + 500.0, pos.max(axis=0) - 500.0
    obj = (PLATE_UM, PLATE_UM)

    def config() -> list[tuple[float, float]] | None:
        pts: list[tuple[float, float]] = []
        for _ in range(2000):
            p = (rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]))
            if not tops.carried(p, obj):
                continue
            if all(_gap(p, q) >= MARGIN_UM + 100.0 and not _shared(tops, p, q) for q in pts):
                pts.append(p)
                if len(pts) == k:
                    return pts
        return None

    starts, targets = config(), config()
    if starts is None or targets is None:
        return None
    doc = {
        "objects": [
            {"name": f"p{i}", "start_um": list(s), "targets_um": [list(t)], "object_um": [PLATE_UM, PLATE_UM]}
            for i, (s, t) in enumerate(zip(starts, targets, strict=True))
        ],
        "safety_margin_um": MARGIN_UM,
    }
    traj = parse_trajectory_document(doc)
    assert isinstance(traj, MultiTrajectory)
    return traj


def _gap(p: tuple[float, float], q: tuple[float, float]) -> float:
    dx = max(abs(p[0] - q[0]) - PLATE_UM, 0.0)
    dy = max(abs(p[1] - q[1]) - PLATE_UM, 0.0)
    return float((dx * dx + dy * dy) ** 0.5)


def _shared(tops: ArrayTops, p: tuple[float, float], q: tuple[float, float]) -> bool:
    hw = PLATE_UM / 2
    return bool(
        tops.mask((p[0] - hw, p[1] - hw, p[0] + hw, p[1] + hw))
        & tops.mask((q[0] - hw, q[1] - hw, q[0] + hw, q[1] + hw))
    )


def main() -> None:
    table = load_step_table(RIGS / "daa-2x2.steps.csv")
    rigs = {"4x4": load_rig(RIGS / "daa-4x4.toml"), "8x8": array_rig(8)}
    print(
        f"{'set':<14} {'n':>3} {'ours ok':>8} {'lone ok':>8} {'makespan / one at a time':>25} "
        f"{'plan ms (mean, max)':>22} {'lone ms':>8} {'algorithms'}"
    )
    for name, _size, k, count, seed in SETS:
        rig = rigs[name]
        planner = MultiPlanner(table, rig)
        tops = planner.tops
        rng = random.Random(seed)
        ok = lone_ok = made = 0
        ratios: list[float] = []
        times: list[float] = []
        lone_times: list[float] = []
        algorithms: dict[str, int] = {}
        for _ in range(count * 5):
            if made == count:
                break
            traj = instance(rig, tops, k, rng)
            if traj is None:
                continue
            made += 1
            t0 = time.perf_counter()
            lone, _lone_makespan = planner.independent(traj)
            lone_times.append((time.perf_counter() - t0) * 1000.0)
            lone_ok += lone
            t0 = time.perf_counter()
            try:
                plan = planner.plan(traj)
            except PlanningError:
                times.append((time.perf_counter() - t0) * 1000.0)
                continue
            times.append((time.perf_counter() - t0) * 1000.0)
            ok += 1
            ratios.append(plan.window_count / max(1, plan.one_at_a_time_windows))
            key = plan.algorithm.split(",")[0] if "held" not in plan.algorithm else "prioritised, starts held"
            algorithms[key] = algorithms.get(key, 0) + 1
        ratio = f"{statistics.mean(ratios):.2f} ({min(ratios):.2f}–{max(ratios):.2f})" if ratios else "-"
        print(
            f"{name + f' / {k} plates':<14} {made:>3} {ok / max(1, made):>8.0%} {lone_ok / max(1, made):>8.0%} "
            f"{ratio:>25} {statistics.mean(times):>10.0f}, {max(times):>9.0f} {statistics.mean(lone_times):>8.0f} "
            f"{algorithms}"
        )
        if name == "8x8" and k == 3:
            ok_times = sorted(times)
            print(
                f"  8 x 8, 3 plates: plan time median {statistics.median(ok_times):.0f} ms, max {max(ok_times):.0f} ms "
                f"({'under' if max(ok_times) < 1000 else 'NOT under'} 1 s for every instance)"
            )


if __name__ == "__main__":
    main()
