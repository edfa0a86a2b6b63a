"""Fit the daa-2x2 friction parameters to the published displacement steps ([DAA2x2] Fig. 9).

The papers print no friction coefficients, so they are fitted here: the simulated
step (driving pulse + the four returns, as played by the simulated card) against the
published points, x and y, without and with a 1 A holding current. Geometry, magnets
and masses stay as printed (``deploy/rigs/daa-2x2.toml``); only ``[physics.friction]``
is searched (Nelder–Mead on the RMSE over all eight points).

Usage::

    python tools/calibrate.py            # fit, write docs/calibration/{report.md,report.png,fitted.toml}
    python tools/calibrate.py --report   # only re-simulate the rig file's values and redraw the report

A progress bar shows on a terminal (``--progress``: anywhere).

Copy the printed ``[physics.friction]`` table into ``deploy/rigs/daa-2x2.toml``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daqctl.rig import ContactFriction, FrictionConfig, Rig, StribeckConfig, load_rig  # noqa: E402  # noqa: E402
from daqctl.sim_backend.physics.run import play_on_plant  # noqa: E402
from daqctl.terminal import cli_display  # noqa: E402

#: Published points ([DAA2x2] §5.1, docs/references.md): (axis, holding A, driving A, step µm).
PUBLISHED: list[tuple[str, float, float, float]] = [
    ("x", 0.0, 1.5, 179.0),
    ("x", 0.0, 2.0, 151.0),
    ("y", 0.0, 1.75, 205.0),
    ("y", 0.0, 2.0, 192.3),
    ("x", 1.0, 2.5, 189.0),
    ("x", 1.0, 6.0, 26.86),
    ("y", 1.0, 2.75, 177.0),
    ("y", 1.0, 6.0, 26.29),
]
#: The paper's own model-vs-experiment RMSE, µm (axis, holding A) → RMSE.
PAPER_RMSE = {("x", 0.0): 29.9, ("y", 0.0): 19.0, ("x", 1.0): 38.6, ("y", 1.0): 49.3}
RETURN_A = 7.0
OUT = ROOT / "docs" / "calibration"


def step_um(rig: Rig, axis: str, driving_a: float, holding_a: float) -> float:
    """Simulated displacement step along ``axis`` (driving pulse and its return phase)."""
    seq = {
        "pulse_ms": 20,
        "items": [
            {
                "type": "step",
                "axis": axis,
                "direction": "+",
                "driving_a": driving_a,
                "holding_a": holding_a,
                "return_a": RETURN_A,
            }
        ],
    }
    _, _, motion = play_on_plant(rig, seq)
    steps = motion["steps_um"]
    assert isinstance(steps, list)
    return float(steps[0][0 if axis == "x" else 1])


def friction_from(v: np.ndarray, base: FrictionConfig) -> FrictionConfig:
    """Parameter vector → friction table: plate μ_k, plate μ_s/μ_k, wall μ, glass μ, Stribeck ζ (log)."""
    pk, ratio, wall, glass, log_zeta = (float(x) for x in v)
    pk, wall, glass = abs(pk), abs(wall), abs(glass)
    ratio = max(1.0, ratio)
    return base.model_copy(
        update={
            "model": "stribeck",
            "plate": ContactFriction(mu_s=round(pk * ratio, 4), mu_k=round(pk, 4)),
            "wall": ContactFriction(mu_s=round(wall * ratio, 4), mu_k=round(wall, 4)),
            "glass": ContactFriction(mu_s=round(glass * ratio, 4), mu_k=round(glass, 4)),
            "stribeck": StribeckConfig(v0_mm_s=base.stribeck.v0_mm_s, zeta_s_per_mm=round(math.exp(log_zeta), 5)),
        }
    )


def with_friction(rig: Rig, fr: FrictionConfig) -> Rig:
    """The rig with another friction table (and identical EDAs: no heterogeneity while fitting)."""
    assert rig.physics is not None
    fr = fr.model_copy(update={"spread": 0.0})
    return rig.model_copy(update={"physics": rig.physics.model_copy(update={"friction": fr})})


def residuals(rig: Rig) -> np.ndarray:
    """Simulated minus published step at each published point, µm."""
    return np.array([step_um(rig, ax, i, h) - s for ax, h, i, s in PUBLISHED])


#: Most cost evaluations of a fit (each plays the eight published steps on the simulated plant).
MAX_EVALUATIONS = 220


def fit(rig: Rig, progress: Callable[[int, int], None] | None = None) -> FrictionConfig:
    """Nelder–Mead on the RMSE over the eight published points.

    Args:
        rig: The rig whose ``[physics.friction]`` is the starting point.
        progress: Called with (evaluations done, most evaluations) after each one, and (done, done) at the end.
    """
    from scipy.optimize import minimize

    assert rig.physics is not None
    base = rig.physics.friction
    # start from the rig file's table (a refit after a model change starts where the last fit ended)
    pl = base.plate
    x0 = np.array(
        [
            pl.mu_k,
            max(1.0, pl.mu_s / pl.mu_k) if pl.mu_k > 0 else 1.15,
            base.wall.mu_k,
            max(base.glass.mu_k, 0.02),
            math.log(base.stribeck.zeta_s_per_mm),
        ]
    )
    calls = [0]

    def cost(v: np.ndarray) -> float:
        r = residuals(with_friction(rig, friction_from(v, base)))
        calls[0] += 1
        if progress is not None:
            progress(calls[0], max(calls[0], MAX_EVALUATIONS))
        return float(np.sqrt(np.mean(r * r)))

    t = time.perf_counter()
    res = minimize(
        cost,
        x0,
        method="Nelder-Mead",
        options={"maxfev": MAX_EVALUATIONS, "xatol": 1e-3, "fatol": 0.05, "initial_simplex": _simplex(x0)},
    )
    if progress is not None:
        progress(calls[0], calls[0])  # the search ended (converged, or out of evaluations)
    print(f"fit: {calls[0]} evaluations in {time.perf_counter() - t:.1f} s, RMSE {res.fun:.2f} µm", flush=True)
    return friction_from(res.x, base)


def _simplex(x0: np.ndarray) -> np.ndarray:
    steps = np.array([0.25, 0.15, 0.2, 0.08, 1.0])
    return np.vstack([x0] + [x0 + np.eye(len(x0))[i] * steps[i] for i in range(len(x0))])


def toml_table(fr: FrictionConfig) -> str:
    """The ``[physics.friction]`` table for the rig file."""
    lines = ["[physics.friction]", f'model = "{fr.model}"']
    for name in ("plate", "glass", "wall"):
        c: ContactFriction = getattr(fr, name)
        lines.append(f"{name} = {{ mu_s = {c.mu_s}, mu_k = {c.mu_k} }}")
    s = fr.stribeck
    lines.append(f"stribeck = {{ v0_mm_s = {s.v0_mm_s}, zeta_s_per_mm = {s.zeta_s_per_mm} }}")
    return "\n".join(lines) + "\n"


def report(rig: Rig, fr: FrictionConfig, progress: Callable[[int, int], None] | None = None) -> None:
    """Simulate the curves, write report.png, report.md and fitted.toml.

    Args:
        rig: The rig.
        fr: The friction table to report on.
        progress: Called with (curve points simulated, curve points) after each one.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = with_friction(rig, fr)
    OUT.mkdir(parents=True, exist_ok=True)
    currents = np.round(np.arange(1.0, 6.01, 0.25), 2)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    rows = []
    done, points = 0, 4 * len(currents)  # two axes, two holding currents
    for k, ax in enumerate(("x", "y")):
        a = axes[k]
        for hold, colour in ((0.0, "tab:blue"), (1.0, "tab:red")):
            sim = []
            for i in currents:
                sim.append(step_um(r, ax, float(i), hold))
                done += 1
                if progress is not None:
                    progress(done, points)
            a.plot(currents, sim, "-", color=colour, label=f"simulated, {hold:g} A holding")
            pts = [(i, s) for axx, h, i, s in PUBLISHED if axx == ax and h == hold]
            a.plot(
                [p[0] for p in pts],
                [p[1] for p in pts],
                "o",
                color=colour,
                mfc="none",
                ms=8,
                label=f"published (Fig. 9), {hold:g} A holding",
            )
        a.set_title(f"{ax} axis")
        a.set_xlabel("driving current (A)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    axes[0].set_ylabel("displacement step (µm)")
    fig.suptitle("daa-2x2: simulated step vs driving current against [DAA2x2] Fig. 9 (return 7 A)")
    fig.tight_layout()
    fig.savefig(OUT / "report.png", dpi=110)
    res = {}
    for ax, hold, i, s in PUBLISHED:
        sim = step_um(r, ax, i, hold)
        rows.append((ax, hold, i, s, sim))
        res.setdefault((ax, hold), []).append(sim - s)
    md = [
        "# Calibration of the daa-2x2 simulator against [DAA2x2] Fig. 9",
        "",
        "Generated by `tools/calibrate.py`; simulated steps are one driving pulse plus the four 7 A",
        "returns played through the simulated PCI-6733, converters and plant (`daqctl.sim_backend.physics`).",
        "Only the friction table is fitted; geometry, magnets and masses are as printed",
        "(see the comments in `deploy/rigs/daa-2x2.toml` for the two values the paper does not give).",
        "",
        "![simulated vs published](report.png)",
        "",
        "| axis | holding (A) | driving (A) | published (µm) | simulated (µm) | residual (µm) |",
        "|---|---|---|---|---|---|",
    ]
    for ax, hold, i, s, sim in rows:
        md.append(f"| {ax} | {hold:g} | {i:g} | {s:g} | {sim:.1f} | {sim - s:+.1f} |")
    md += [
        "",
        "| axis | holding (A) | RMSE here (µm, over the published points above) | paper's model RMSE (µm) |",
        "|---|---|---|---|",
    ]
    for (ax, hold), rr in res.items():
        a = np.array(rr)
        md.append(f"| {ax} | {hold:g} | {math.sqrt(float(np.mean(a * a))):.1f} | {PAPER_RMSE[(ax, hold)]:g} |")
    allr = np.array([sim - s for *_, s, sim in rows])
    md += [
        "",
        f"Overall RMSE over the {len(rows)} points: {math.sqrt(float(np.mean(allr * allr))):.1f} µm.",
        "The paper's RMSE is over all its Fig. 9 points; only these eight are printed, so the two are",
        "not over the same set.",
        "",
        "Fitted table:",
        "",
        "```toml",
        toml_table(fr).rstrip(),
        "```",
        "",
    ]
    (OUT / "report.md").write_text("\n".join(md), encoding="utf-8")
    (OUT / "fitted.toml").write_text(toml_table(fr), encoding="utf-8")
    print("\n".join(md))


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default=str(ROOT / "deploy" / "rigs" / "daa-2x2.toml"))
    ap.add_argument("--report", action="store_true", help="do not fit: report the rig file's friction")
    ap.add_argument("--progress", action="store_true", help="show progress even when stderr is not a terminal")
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    assert rig.physics is not None, "the rig needs a [physics] table"
    with cli_display(json=False, forced=args.progress) as display:
        fitting = display.counter("calibration fit", "evaluations") if display.enabled else None
        fr = rig.physics.friction if args.report else fit(rig, fitting)
        print(toml_table(fr))
        curves = display.counter("report curves", "points") if display.enabled else None
        report(rig, fr, curves)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
