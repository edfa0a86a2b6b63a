"""The simulator's numbers, recorded and compared: what a change of the kernel moved, and by how much.

This script computes every physics test's numbers, the calibration report's figures and
[Conveyor8]'s long-range numbers the way its test or report does (same rig, sequence, seed)
and either records them or compares them with the record (bit-identical, or the largest
difference), so a change of the kernel says what it changed:

    python tools/physics_baseline.py --record    # write tests/unit/data/physics_baseline.json
    python tools/physics_baseline.py             # recompute, compare: bit-identical or max |Δ|
    python tools/physics_baseline.py --only conveyor_long_range

The record was written by the kernel as of commit 8d559f9 (before the rewrite into named steps). Not a test
(about a minute on one core): the simulator is judged against the papers by
``tests/unit/sim_backend/physics/test_papers.py``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daqctl.drivers.base import Timing  # noqa: E402
from daqctl.rig import Rig, load_rig  # noqa: E402
from daqctl.sequences import compile_sequence, parse_sequence  # noqa: E402
from daqctl.sim_backend.physics import ArrayPlant, attach_plant, plate_motion  # noqa: E402
from daqctl.sim_backend.physics.kernel import solve_support  # noqa: E402
from daqctl.sim_backend.physics.run import play_on_plant  # noqa: E402
from daqctl.sim_backend.simdaq import SimDaq  # noqa: E402
from tools import calibrate  # noqa: E402

RIGS = ROOT / "deploy" / "rigs"
RECORD = ROOT / "tests" / "unit" / "data" / "physics_baseline.json"
#: Tolerance of the issue for numbers whose arithmetic changed, µm.
TOL_UM = 0.01

Numbers = dict[str, Any]


def seq(
    axis: str, driving_a: float, holding_a: float = 0.0, *, repeat: int = 1, return_a: float = 7.0
) -> dict[str, Any]:
    """The tests' step document (tests.conftest.step_seq; scripts do not import the test tree)."""
    item = {
        "type": "step",
        "axis": axis,
        "direction": "+",
        "driving_a": driving_a,
        "holding_a": holding_a,
        "return_a": return_a,
        "repeat": repeat,
    }
    return {"pulse_ms": 20, "items": [item]}


def _phys(rig: Rig, **update: Any) -> Rig:
    assert rig.physics is not None
    return rig.model_copy(update={"physics": rig.physics.model_copy(update=update)})


def _plate(rig: Rig, **update: Any) -> Rig:
    assert rig.physics is not None
    return _phys(rig, plate=rig.physics.plate.model_copy(update=update))


def _friction(rig: Rig, **update: Any) -> Rig:
    assert rig.physics is not None
    return _phys(rig, friction=rig.physics.friction.model_copy(update=update))


def _yaw(rig: Rig, face_error_mrad: float) -> Rig:
    assert rig.physics is not None
    yaw = rig.physics.yaw.model_copy(update={"enabled": True, "face_error_mrad": face_error_mrad})
    return _phys(rig, yaw=yaw, plate=rig.physics.plate.model_copy(update={"rotation": False}))


def _steps(rig: Rig, doc: dict[str, Any], seed: int | None = None) -> list[list[float]]:
    _, _, m = play_on_plant(rig, doc, seed=seed)
    return m["steps_um"]  # type: ignore[return-value]


def _dy(rig: Rig, holding_a: float, seed: int | None = None, driving_a: float = 3.0) -> float:
    _, _, m = play_on_plant(rig, seq("x", driving_a, holding_a, repeat=6), seed=seed)
    return abs(float(m["displacement_um"][1]))  # type: ignore[index]


# ---- test_physics_plant.py ---------------------------------------------------------------------


def plant_steps(daa: Rig) -> Numbers:
    """2 A steps, the monotonic 2→6 A series, 6 A + 1 A holding (must-shows 1, 2, 4)."""
    out: Numbers = {}
    for ax in ("x", "y"):
        for i in (2.0, 2.5, 3.0, 4.0, 5.0, 6.0):
            out[f"step_{ax}_{i:g}A_um"] = _steps(daa, seq(ax, i))[0]
    out["step_x_6A_held_1A_um"] = _steps(daa, seq("x", 6.0, 1.0))[0]
    return out


def _switches(rig: Rig, current_a: float) -> tuple[bool, float]:
    doc = {
        "pulse_ms": 20,
        "items": [
            {"type": "pulse", "coils": [f"{a}.x" for a in rig.actuator_ids], "current_a": current_a},
            {"type": "wait", "ms": 20},
        ],
    }
    plant, _, m = play_on_plant(rig, doc)
    moved = float(np.hypot(*m["displacement_um"]))  # type: ignore[misc]
    return all(c.startswith("x+") for c in plant.corners().values()), moved


def plant_threshold(daa: Rig) -> Numbers:
    """The bisection of the x switching threshold and the motion just below it (must-show 3)."""
    lo, hi = 0.5, 3.0
    while hi - lo > 0.02:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _switches(daa, mid)[0] else (mid, hi)
    switched, moved = _switches(daa, lo - 0.1)
    return {"threshold_hi_a": hi, "threshold_lo_a": lo, "below_switched": float(switched), "below_moved_um": moved}


def plant_holding_xfail(daa: Rig) -> Numbers:
    """The strict xfail: six +x steps, 5 mrad tilt, |dy| free and held at 3, 4, 6 A."""
    tilted = _plate(daa, tilt_mrad=(0.0, 5.0))
    out: Numbers = {}
    for i in (3.0, 4.0, 6.0):
        out[f"six_steps_dy_{i:g}A_free_um"] = _dy(tilted, 0.0, driving_a=i)
        out[f"six_steps_dy_{i:g}A_held_um"] = _dy(tilted, 1.0, driving_a=i)
    return out


def plant_yaw(daa: Rig) -> Numbers:
    """The experimental yaw's three tests."""
    out: Numbers = {}
    square = _yaw(daa, 0.0)
    assert square.physics is not None and daa.physics is not None
    plain = _phys(square, yaw=daa.physics.yaw)
    out["yaw_square_plain_steps_um"] = _steps(plain, seq("x", 3.0, repeat=2))
    out["yaw_square_steps_um"] = _steps(square, seq("x", 3.0, repeat=2))
    rig = _yaw(daa, 4.0)
    compiled = compile_sequence(rig, parse_sequence(seq("x", 3.0)))
    volts = compiled.volts()
    whole = ArrayPlant(rig)
    whole.on_played(0.0, compiled.sample_rate_hz, compiled.channels, volts)
    pieces = ArrayPlant(rig)
    for a, b in itertools.pairwise([0, 3, 2000, 2001, 5555, volts.shape[1]]):
        pieces.on_played(a / compiled.sample_rate_hz, compiled.sample_rate_hz, compiled.channels, volts[:, a:b])
    y = whole.mpm_history()["mpm_um"][:, :, 1]
    out["yaw_4mrad_whole_um"] = list(whole.plate_position_um())
    out["yaw_4mrad_pieces_um"] = list(pieces.plate_position_um())
    out["yaw_4mrad_mpm_y_min_um"] = float(y.min())
    out["yaw_4mrad_mpm_y_max_um"] = float(y.max())
    tilted = _plate(_yaw(daa, 4.0), tilt_mrad=(0.0, 5.0))
    out["yaw_drift_free_um"] = [_dy(tilted, 0.0, s) for s in range(12)]
    out["yaw_drift_held_um"] = [_dy(tilted, 1.0, s) for s in range(12)]
    return out


def _end_of_driving(plant: ArrayPlant, compiled: Any, k: int) -> float:
    seg = next(s for s in compiled.segments() if s.kind == "driving")
    t, x, y = plant.history()
    return float(np.interp((seg.start + seg.n) / compiled.sample_rate_hz, t, x if k == 0 else y))


def plant_return_phase(daa: Rig) -> Numbers:
    """Return phase < 10 % of the step (must-show 6), the uneven load's backward return, the jump."""
    out: Numbers = {}
    for ax, i, h in (("x", 2.0, 0.0), ("y", 3.0, 0.0), ("x", 6.0, 1.0)):
        plant, compiled, m = play_on_plant(daa, seq(ax, i, h))
        k = 0 if ax == "x" else 1
        out[f"return_{ax}_{i:g}A_{h:g}A_end_of_driving_um"] = _end_of_driving(plant, compiled, k)
        out[f"return_{ax}_{i:g}A_{h:g}A_step_um"] = m["steps_um"][0][k]  # type: ignore[index]
    uneven = _plate(_friction(daa, spread=0.3), start_center_mm=(8.0, 7.0))
    plant, compiled, m = play_on_plant(uneven, seq("x", 4.0))
    out["uneven_end_of_driving_um"] = _end_of_driving(plant, compiled, 0)
    out["uneven_step_um"] = m["steps_um"][0][0]  # type: ignore[index]
    data = daa.model_dump()
    for conv in data["converters"]:
        conv["lag_ms"] = 0.0
    fast = Rig.model_validate(data)
    for ret in (6.0, 10.0):
        plant, _, _ = play_on_plant(fast, seq("x", 3.0, return_a=ret))
        out[f"jump_min_glass_normal_{ret:g}A_n"] = float(np.nanmin(plant.mpm_history()["glass_normal_n"][:, 0]))
    return out


def plant_conveyor(conveyor: Rig) -> Numbers:
    """conveyor-8 at 5, 6, 7 A ([Conveyor8] Fig. 9)."""
    return {f"conveyor_step_{i:g}A_um": _steps(conveyor, seq("x", i, return_a=i))[0][0] for i in (5.0, 6.0, 7.0)}


def conveyor_long_range(conveyor: Rig) -> Numbers:
    """[Conveyor8]'s long-range run: 400 sequences at 5 A (test_conveyor8_stops_at_the_array_edge)."""
    _, _, m = play_on_plant(conveyor, seq("x", 5.0, return_a=5.0, repeat=400))
    s = np.array(m["steps_um"])[:, 0]
    stable = float(s[:100].mean())
    first_zero = int(np.argmax(np.abs(s) < 0.05 * stable))
    return {
        "long_range_steps_um": s.tolist(),
        "long_range_first_100_mean_um": stable,
        "long_range_last_100_mean_abs_um": float(np.abs(s[-100:]).mean()),
        "long_range_total_um": float(s.sum()),
        "long_range_first_zero_index": float(first_zero),
        "long_range_before_first_zero_um": float(s[:first_zero].sum()),
        "long_range_final_position_um": m["final_position_um"],
    }


def plant_misc(daa: Rig) -> Numbers:
    """Seeds, bit-identity, chunking, camera, converters, plate_motion, other friction models."""
    out: Numbers = {}
    varied = _friction(daa, spread=0.2)
    out["seed1_spread_steps_um"] = _steps(varied, seq("x", 3.0), seed=1)
    out["seed2_spread_steps_um"] = _steps(varied, seq("x", 3.0), seed=2)
    for s in (1, 2):
        p, _, _ = play_on_plant(daa, seq("x", 3.0), seed=s)
        out[f"seed{s}_position_um"] = list(p.plate_position_um())
        out[f"seed{s}_camera_um"] = [list(p.camera_position_um()) for _ in range(5)]
    a, _, ma = play_on_plant(daa, seq("y", 2.5, 1.0, repeat=2), seed=7)
    out["seed7_y_held_steps_um"] = ma["steps_um"]
    out["seed7_y_held_displacement_um"] = ma["displacement_um"]
    out["seed7_y_held_rotation_mrad"] = ma["final_rotation_mrad"]
    out["seed7_y_held_camera_um"] = ma["camera_position_um"]
    out["seed7_y_held_mpm_final_um"] = a.mpm_history()["mpm_um"][-1].tolist()
    compiled = compile_sequence(daa, parse_sequence(seq("x", 3.0)))
    volts = compiled.volts()
    whole = ArrayPlant(daa)
    whole.on_played(0.0, compiled.sample_rate_hz, compiled.channels, volts)
    pieces = ArrayPlant(daa)
    for lo, hi in itertools.pairwise([0, 1, 7, 1000, 1001, 4321, volts.shape[1]]):
        pieces.on_played(lo / compiled.sample_rate_hz, compiled.sample_rate_hz, compiled.channels, volts[:, lo:hi])
    out["chunk_whole_um"] = list(whole.plate_position_um())
    out["chunk_pieces_um"] = list(pieces.plate_position_um())
    out["chunk_whole_rotation_mrad"] = whole.plate_rotation_mrad()
    out["chunk_pieces_rotation_mrad"] = pieces.plate_rotation_mrad()
    p3, _, _ = play_on_plant(daa, seq("x", 3.0), seed=3)
    out["seed3_camera_um"] = list(p3.camera_position_um())
    out["seed3_position_um"] = list(p3.plate_position_um())
    plant = ArrayPlant(daa)
    ch = tuple(daa.daq.channels)
    rate = daa.daq.sample_rate_hz
    v = np.zeros((len(ch), int(rate * 0.01)))
    v[ch.index("ao0")] = 10.0
    plant.on_played(0.0, rate, ch, v)
    cur = plant.mpm_history()["coil_a"][:, 0, 0]
    out["lag_coil_current_a"] = cur[::10].tolist()
    d = SimDaq(record=False)
    d.open()
    ap = attach_plant(d, daa)
    assert ap is not None
    c3 = compile_sequence(daa, parse_sequence(seq("x", 3.0, repeat=3)))
    d.configure(Timing(c3.channels, c3.sample_rate_hz, c3.samples_per_channel, streamed=True))
    d.start()
    for chunk in c3.chunks():
        d.write(chunk.volts)
    d.wait(timeout_s=c3.summary.duration_s + 1.0)
    m3 = plate_motion(ap, c3)
    out["plate_motion_steps_um"] = m3["steps_um"]
    out["plate_motion_displacement_um"] = m3["displacement_um"]
    for model in ("coulomb", "lugre"):
        out[f"model_{model}_step_um"] = _steps(_friction(daa, model=model), seq("x", 3.0))[0]
    return out


# ---- test_physics_rotation.py -------------------------------------------------------------------


def _push(coils: list[str]) -> dict[str, Any]:
    return {"pulse_ms": 20, "items": [{"type": "pulse", "coils": coils, "current_a": 3.0}, {"type": "wait", "ms": 20}]}


def rotation(daa: Rig) -> Numbers:
    """The turning plate's tests."""
    out: Numbers = {}
    centred = (4.85, 4.85)
    turning, _, mt = play_on_plant(_plate(daa, start_center_mm=centred, rotation=True), seq("x", 3.0))
    _, _, mf = play_on_plant(_plate(daa, start_center_mm=centred, rotation=False), seq("x", 3.0))
    out["centred_turn_mrad"] = turning.plate_rotation_mrad()
    out["centred_turning_step_um"] = mt["steps_um"][0]  # type: ignore[index]
    out["centred_flat_step_um"] = mf["steps_um"][0]  # type: ignore[index]
    for name, row in (("y0_row", ["A1.x", "A2.x"]), ("y9_row", ["A3.x", "A4.x"])):
        for dt_us in (10.0, 5.0):
            plant, _, m = play_on_plant(_phys(daa, integrator_dt_us=dt_us), _push(row))
            out[f"push_{name}_{dt_us:g}us_turn_mrad"] = plant.plate_rotation_mrad()
            out[f"push_{name}_{dt_us:g}us_displacement_um"] = m["displacement_um"]
    plant, _, m = play_on_plant(daa, _push(["A1.x", "A3.x"]))
    out["push_column_displacement_um"] = m["displacement_um"]
    out["push_column_turn_mrad"] = plant.plate_rotation_mrad()
    for dt_us in (10.0, 5.0):
        _, _, m = play_on_plant(_phys(daa, integrator_dt_us=dt_us), seq("x", 3.0, repeat=6))
        out[f"six_steps_{dt_us:g}us_displacement_um"] = m["displacement_um"]
    mm = 1e-3
    sx = np.array([-4.0, -4.0, 4.0]) * mm
    sy = np.array([-3.0, 3.0, -3.0]) * mm
    ok = np.ones(3, dtype=np.bool_)
    for name, hw, hh, c, s in (("turned", 10.0, 5.0, math.cos(math.pi / 2), 1.0), ("plain", 5.0, 10.0, 1.0, 0.0)):
        mpm = np.zeros(3)
        struct = np.zeros(4)
        solve_support(3.0 * mm, 6.0 * mm, hw * mm, hh * mm, 4e-3, sx, sy, ok, 1e6, 2e-4, mpm, struct, c, s)
        out[f"support_{name}_mpm_n"] = mpm.tolist()
        out[f"support_{name}_struct_n"] = np.sort(struct).tolist()
    return out


# ---- docs/calibration (tools/calibrate.py --report) ----------------------------------------------


def calibration(daa: Rig) -> Numbers:
    """The report's curves (1–6 A by 0.25 A, x and y, 0 and 1 A holding), its eight points and RMSEs."""
    assert daa.physics is not None
    r = calibrate.with_friction(daa, daa.physics.friction)
    out: Numbers = {}
    currents = np.round(np.arange(1.0, 6.01, 0.25), 2)
    for ax in ("x", "y"):
        for hold in (0.0, 1.0):
            out[f"calibration_curve_{ax}_{hold:g}A_um"] = [calibrate.step_um(r, ax, float(i), hold) for i in currents]
    res = calibrate.residuals(r)
    out["calibration_points_um"] = [float(s + p[3]) for s, p in zip(res, calibrate.PUBLISHED, strict=True)]
    groups: dict[tuple[str, float], list[float]] = {}
    for (ax, hold, _, _), d in zip(calibrate.PUBLISHED, res, strict=True):
        groups.setdefault((ax, hold), []).append(float(d))
    for (ax, hold), rr in groups.items():
        out[f"calibration_rmse_{ax}_{hold:g}A_um"] = math.sqrt(float(np.mean(np.square(rr))))
    out["calibration_rmse_all_um"] = math.sqrt(float(np.mean(res * res)))
    return out


GROUPS: dict[str, tuple[str, Callable[[Rig], Numbers]]] = {
    "plant_steps": ("daa", plant_steps),
    "plant_threshold": ("daa", plant_threshold),
    "plant_holding_xfail": ("daa", plant_holding_xfail),
    "plant_yaw": ("daa", plant_yaw),
    "plant_return_phase": ("daa", plant_return_phase),
    "plant_conveyor": ("conveyor", plant_conveyor),
    "conveyor_long_range": ("conveyor", conveyor_long_range),
    "plant_misc": ("daa", plant_misc),
    "rotation": ("daa", rotation),
    "calibration": ("daa", calibration),
}


def _flat(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).ravel()


def compute(only: list[str] | None = None) -> dict[str, Numbers]:
    """Every group's numbers (or only some groups), with the wall time each took."""
    rigs = {"daa": load_rig(RIGS / "daa-2x2.toml"), "conveyor": load_rig(RIGS / "conveyor-8.toml")}
    out: dict[str, Numbers] = {}
    for name, (rig, fn) in GROUPS.items():
        if only and name not in only:
            continue
        t = time.perf_counter()
        out[name] = fn(rigs[rig])
        print(f"{name}: {len(out[name])} entries in {time.perf_counter() - t:.1f} s", flush=True)
    return out


def compare(record: dict[str, Numbers], now: dict[str, Numbers]) -> bool:
    """Print, per group, whether it is bit-identical to the record, else each entry's max |Δ|."""
    within = True
    for group, nums in now.items():
        old = record[group]
        diffs = {k: float(np.max(np.abs(_flat(v) - _flat(old[k])), initial=0.0)) for k, v in nums.items()}
        identical = all(np.array_equal(_flat(v), _flat(old[k]), equal_nan=True) for k, v in nums.items())
        if identical:
            print(f"{group}: bit-identical ({len(nums)} entries)")
            continue
        print(f"{group}: changed")
        for k, d in diffs.items():
            if d > 0.0:
                unit = k.rsplit("_", 1)[-1]
                flag = "" if unit != "um" or d <= TOL_UM else f"  > {TOL_UM} µm"
                within &= not flag
                print(f"  {k}: max |Δ| = {d:.3g} {unit}{flag}")
    return within


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help=f"write {RECORD.relative_to(ROOT)}")
    ap.add_argument("--only", nargs="*", choices=sorted(GROUPS), help="some groups only")
    args = ap.parse_args(argv)
    now = compute(args.only)
    if args.record:
        RECORD.parent.mkdir(parents=True, exist_ok=True)
        RECORD.write_text(json.dumps(now, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {RECORD}")
        return 0
    record = json.loads(RECORD.read_text(encoding="utf-8"))
    return 0 if compare(record, now) else 1


if __name__ == "__main__":
    raise SystemExit(main())
