"""A lab script's round trip through the control service: validate, submit, wait, read the result.

Start the service first (simulator, 2×2 rig)::

    daqctl serve --rig deploy/rigs/daa-2x2.toml --backend sim

then::

    DAQCTL_API_TOKEN=$(cat state/api-token) python examples/lab_script.py

Exit status: 0 when the job succeeded, 1 when it did not, 2 when the sequence was refused.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from daqctl.client import Client
from daqctl.errors import DaqctlError, InterlockTripped, SequenceError

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    """Validate a sequence, run it, and print what the plate did."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sequence", nargs="?", default=str(HERE / "sequences" / "steps-2x2.json"))
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--token", default=None, help="default: $DAQCTL_API_TOKEN")
    p.add_argument("--timeout", type=float, default=120.0)
    args = p.parse_args(argv)

    doc = json.loads(Path(args.sequence).read_text(encoding="utf-8"))
    with Client(args.url, args.token) as daq:
        try:
            summary = daq.validate(doc)
        except (SequenceError, InterlockTripped) as e:  # the same classes as the local checks raise
            print(f"refused: {e}", file=sys.stderr)
            return 2
        print(f"valid: {summary.duration_s:.3f} s, {summary.pulse_count} pulses, {summary.step_count} steps")

        accepted = daq.submit(doc)
        print(f"job {accepted.id} {accepted.state}")
        try:
            job = daq.wait(accepted.id, timeout=args.timeout)
        except DaqctlError as e:
            print(f"wait failed: {e}", file=sys.stderr)
            return 1
        print(f"job {job.id} {job.state} ({job.started_at} → {job.finished_at})")
        if job.error is not None:
            print(f"  {job.error.code}: {job.error.message}")
            for problem in job.error.problems:
                print(f"  {problem.loc}: {problem.message}")
        if job.summary is not None and job.summary.plate is not None:
            dx, dy = job.summary.plate.displacement_um
            print(f"plate moved ({dx:.1f}, {dy:.1f}) µm in {len(job.summary.plate.steps_um)} step(s)")
        print(f"final corners: {job.summary.final_corners if job.summary else daq.status().corners}")
        return 0 if job.state == "succeeded" else 1


if __name__ == "__main__":
    sys.exit(main())
