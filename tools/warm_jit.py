"""Compile the numba code the tests use once, into its on-disk cache, before the test workers start.

Every test worker (and every server a test starts) would otherwise compile the simulator's kernel
and the planner's search cold at the same moment: ~30 s of CPU each on a fresh checkout. ``make
test`` runs this beside the linters, so the workers load the compiled code instead. It plays one
step on the simulated 2×2 rig (the physics kernel, the interlock scan) and plans a trajectory (the
planner's A*, the multi-object search's lattice); nothing is written but the caches.
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daqctl.cli.main import main as daqctl  # noqa: E402

RIGS = ROOT / "deploy" / "rigs"
COMMANDS = [
    ["run", str(ROOT / "examples/sequences/steps-2x2.json"), "--rig", str(RIGS / "daa-2x2.toml"), "--backend", "sim"],
    ["plan", str(ROOT / "examples/trajectories/rectangle-2x2.json"), "--rig", str(RIGS / "daa-2x2.toml")],
    ["plan", str(ROOT / "examples/trajectories/swap-5x5.json"), "--rig", str(RIGS / "daa-5x5.toml")],
]


def warm() -> int:
    """Run each command quietly; the exit code of the first that fails (0: all compiled)."""
    for argv in COMMANDS:
        with contextlib.redirect_stdout(io.StringIO()):
            code = daqctl(argv)
        if code != 0:
            print(f"warm_jit: daqctl {' '.join(argv)} exited {code}", file=sys.stderr)
            return code
    return 0


if __name__ == "__main__":
    raise SystemExit(warm())
