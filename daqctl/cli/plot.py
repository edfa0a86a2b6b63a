"""Per-coil current waveform of a compiled sequence, drawn to a PNG (a researcher checks it by eye)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from daqctl.sequences import CompiledSequence

#: Above this many samples per channel the plot shows a min/max envelope per pixel column.
MAX_POINTS = 20_000


def plot_compiled(compiled: CompiledSequence, path: str | Path) -> None:
    """Draw the current in every wired coil that the sequence drives, as the converters deliver it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = compiled.summary
    coils = [c for c, peak in summary.peak_current_a.items() if peak > 0] or list(summary.peak_current_a)
    n = compiled.samples_per_channel
    rate = compiled.sample_rate_hz
    step = max(1, n // MAX_POINTS)
    lo: dict[str, list[np.ndarray]] = {c: [] for c in coils}
    hi: dict[str, list[np.ndarray]] = {c: [] for c in coils}
    for chunk in compiled.chunks(chunk_samples=step * 4096, cut_on_zero=False):
        currents = compiled.coil_currents(chunk.volts)
        for c in coils:
            a = currents[c]
            pad = (-a.shape[0]) % step
            if pad:
                a = np.concatenate([a, np.full(pad, a[-1])])
            blocks = a.reshape(-1, step)
            lo[c].append(blocks.min(axis=1))
            hi[c].append(blocks.max(axis=1))
    fig, axes = plt.subplots(len(coils), 1, sharex=True, figsize=(10, 1.3 + 1.1 * len(coils)), squeeze=False)
    for ax, c in zip(axes[:, 0], coils, strict=True):
        low, high = np.concatenate(lo[c]), np.concatenate(hi[c])
        t_ms = np.arange(low.shape[0]) * step / rate * 1e3
        ax.step(t_ms, high, where="post", lw=0.9, color="C0")
        if step > 1:  # min/max envelope: a column may hold a pulse edge
            ax.step(t_ms, low, where="post", lw=0.9, color="C0")
            ax.fill_between(t_ms, low, high, step="post", color="C0", alpha=0.4, lw=0)
        ax.set_ylabel(f"{c}\nA", rotation=0, ha="right", va="center", fontsize=8)
        ax.axhline(0, color="0.7", lw=0.5)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (ms)")
    title = compiled.sequence.name or "sequence"
    fig.suptitle(f"{title} on {compiled.rig.name}: {summary.pulse_count} pulses, {summary.duration_s * 1e3:.1f} ms")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
