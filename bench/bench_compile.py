"""Compile throughput and peak memory of a 10-minute, 8-channel sequence at 100 kS/s; validation cost.

Prints samples/s of the compiler (and of the interlock pass over the same
sequence) as a ratio against a baseline measured in the same process: filling the
same chunks with ``np.zeros`` + one multiply (the memory bandwidth floor of
producing float64 samples at all). Peak memory is traced with tracemalloc and
compared with the size the whole buffer would have.

Then the cost of validating (parse + compile + interlocks + summary), which must
grow with the segments and not with the duration: a 137-byte step
document repeated 35 000 times (3500 s of device time), a single 3599 s wait, and
75 000 one-millisecond waits (1.7 MB), each against a one-step document measured
in the same process.

Run: ``.venv/bin/python bench/bench_compile.py [minutes]``
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from daqctl.rig import load_rig
from daqctl.safety import Interlocks
from daqctl.sequences import compile_sequence, parse_sequence, parse_sequence_json

ROOT = Path(__file__).resolve().parents[1]


def ten_minute_sequence(minutes: float) -> dict[str, object]:
    """[DAA2x2] stepping, forth and back, 1 A holding: 100 ms per step, with waits to keep coils cool."""
    steps = int(minutes * 60 / 0.5)  # one step + 400 ms wait = 0.5 s
    half = steps // 2
    items: list[dict[str, object]] = []
    for direction in ("+", "-"):
        for _ in range(half // 50):
            items.append(
                {
                    "type": "step",
                    "axis": "x",
                    "direction": direction,
                    "driving_a": 3,
                    "holding_a": 1,
                    "return_a": 7,
                    "repeat": 1,
                }
            )
            items.append({"type": "wait", "ms": 400})
    body = items * 50
    return {"pulse_ms": 20, "items": body}


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    rig = load_rig(ROOT / "deploy/rigs/daa-2x2.toml")
    seq = parse_sequence(ten_minute_sequence(minutes))
    t = time.perf_counter()
    compiled = compile_sequence(rig, seq)
    t_expand = time.perf_counter() - t
    n = compiled.samples_per_channel
    nch = len(compiled.channels)
    whole_mib = n * nch * 8 / 2**20

    # Baseline: the cheapest way to produce the same float64 chunks.
    chunk = rig.daq.chunk_samples
    t = time.perf_counter()
    acc = 0.0
    for start in range(0, n, chunk):
        b = np.zeros((nch, min(chunk, n - start)))
        b *= 1.0001
        acc += b[0, 0]
    t_base = time.perf_counter() - t

    tracemalloc.start()
    t = time.perf_counter()
    produced = 0
    for c in compiled.chunks():
        produced += c.volts.shape[1]
    t_compile = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert produced == n

    t = time.perf_counter()
    checked = Interlocks(rig).check(compiled, 0.0)
    t_check = time.perf_counter() - t

    rate_base = n * nch / t_base
    rate_compile = n * nch / t_compile
    rate_check = n * nch / t_check
    print(
        f"sequence: {n / compiled.sample_rate_hz / 60:.2f} min of device time, {n} samples/channel x {nch} channels, "
        f"{compiled.summary.pulse_count} pulses"
    )
    print(f"expansion + wiring pass (no samples): {t_expand:.3f} s")
    print(f"baseline  (np.zeros fill):  {rate_base / 1e6:9.1f} Msamples/s")
    print(
        f"compile   (chunks):         {rate_compile / 1e6:9.1f} Msamples/s   "
        f"ratio to baseline {rate_compile / rate_base:.3f}"
    )
    print(
        f"interlocks (check):         {rate_check / 1e6:9.1f} Msamples/s   "
        f"ratio to baseline {rate_check / rate_base:.3f}"
    )
    print(
        f"peak traced memory while compiling: {peak / 2**20:.1f} MiB "
        f"(whole buffer would be {whole_mib:.0f} MiB; ratio {peak / 2**20 / whole_mib:.4f})"
    )
    print(f"lowest I2t headroom: {min(checked.i2t_headroom.values()):.1%}")
    validation(rig)


def _validate_s(controller: object, text: str, runs: int) -> float:
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        controller.validate(parse_sequence_json(text))  # type: ignore[attr-defined]
        best = min(best, time.perf_counter() - t)
    return best


def validation(rig: object) -> None:
    """Validation time of long documents against a one-step document (best of a few runs)."""
    from daqctl.backends import build_simulator

    controller = build_simulator(rig, physics=False)  # type: ignore[arg-type]
    step = '{"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "holding_a": 1, "return_a": 7'
    one = '{"items": [' + step + ', "repeat": 1}]}'
    long_steps = '{"items": [' + step + ', "repeat": 35000}], "name": "h"}'
    long_wait = '{"items": [{"type": "wait", "ms": 3599000}]}'
    many = '{"items": [' + ", ".join(['{"type": "wait", "ms": 1}'] * 75_000) + "]}"
    controller.validate(parse_sequence_json(one))  # compile the scan once (numba)
    base = _validate_s(controller, one, 20)
    print(f"validate, one step (0.1 s of device time):  {base * 1e3:8.2f} ms   baseline")
    for label, text, runs in (
        (f"{len(long_steps)}-byte step x 35000 (3500 s)", long_steps, 3),
        ("one 3599 s wait", long_wait, 5),
        (f"75 000 waits of 1 ms ({len(many) / 1e6:.1f} MB)", many, 2),
    ):
        t = _validate_s(controller, text, runs)
        print(f"validate, {label:<32} {t * 1e3:8.2f} ms   ratio to baseline {t / base:8.1f}")


if __name__ == "__main__":
    main()
