"""What a play on a real card adds to the disk: the card's state file written before its first sample.

Before each sequence the controller marks the card's corners unknown and stores the heat bound
in the card's state file (two fsync'd SQLite writes, each on a connection of its own: the file is
shared by every process on the PC), and stores the heat again at the start and at the end. This
prints the cost of those writes as a ratio against a baseline measured in the same process: the
same heat document committed to the service's journal (one long-lived WAL connection), which is
what the service paid per save before the card kept its own state.

Run: ``.venv/bin/python bench/bench_card_state.py [repeats]``
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from daqctl.drivers.card_state import CardState
from daqctl.rig import load_rig
from daqctl.safety import Interlocks
from daqctl.safety.heat import CardHeatStore, encode
from daqctl.service.journal import Journal, JournalHeatStore

ROOT = Path(__file__).resolve().parents[1]


def _times_ms(fn: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main(repeats: int = 40) -> None:
    rig = load_rig(ROOT / "deploy" / "rigs" / "daa-2x2.toml")
    doc = encode(Interlocks(rig).heat(), rig, time.time(), monotonic_s=time.monotonic())
    with tempfile.TemporaryDirectory() as tmp:
        journal = Journal(Path(tmp) / "journal.sqlite3")
        try:
            store = JournalHeatStore(journal)
            base = _times_ms(lambda: store.save(doc), repeats)
        finally:
            journal.close()
        card = CardState("bench/Dev1", Path(tmp))
        heat = CardHeatStore(card)
        one = _times_ms(lambda: heat.save(doc), repeats)
        before_play = _times_ms(lambda: (card.set_corners(None), heat.save(doc)), repeats)
    b = statistics.median(base)
    print(f"journal heat save (baseline)     median {b:8.3f} ms  max {max(base):8.3f} ms")
    for name, t in (("card heat save", one), ("card corners + heat (pre-play)", before_play)):
        m = statistics.median(t)
        print(f"{name:<32} median {m:8.3f} ms  max {max(t):8.3f} ms  ratio {m / b:8.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 40)
