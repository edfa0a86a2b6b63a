"""Fit the daa-2x2 friction parameters to the published displacement steps ([DAA2x2] Fig. 9).

The papers print no friction coefficients, so they are fitted here: the simulated
step (driving pulse + the four returns, as played by the simulated card) against the
published points, x and y, without and with a 1 A holding current. Geometry, magnets
and masses stay as printed (``deploy/rigs/daa-2x2.toml``); only ``[physics.friction]``
is searched (Nelder–Mead on the RMSE over all eight points).

The same report predicts the [Conveyor8] device from its own rig file (``conveyor-8.toml``,
never fitted): the step at 5, 6 and 7 A, and the 400-sequence run's stable zone and ranges.

Usage::

    python tools/calibrate.py              # fit; write docs/calibration/ (report.md, *.png, fitted.toml)
    python tools/calibrate.py --report     # only re-simulate the rig file's values and redraw the report
    python tools/calibrate.py --conveyor8  # only print the [Conveyor8] prediction

The fit is the best of ``--starts`` Nelder–Mead runs (the first from the rig file's table) and,
unless ``--total-only``, keeps each of the four groups' RMSE (x, y; without, with holding) no worse
than the rig file's table: a lower total that trades one group for another is printed, not chosen.

A progress bar shows on a terminal (``--progress``: anywhere).

Copy the printed ``[physics.friction]`` table into ``deploy/rigs/daa-2x2.toml``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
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


#: The four groups scored apart, as the paper scores its model (axis, holding A), in PUBLISHED's order.
GROUPS: list[tuple[str, float]] = [("x", 0.0), ("y", 0.0), ("x", 1.0), ("y", 1.0)]


@dataclass(frozen=True)
class Score:
    """One friction table scored on the published points: RMSE over all eight, and over each group's two."""

    friction: FrictionConfig
    total_um: float
    groups_um: dict[tuple[str, float], float]

    def no_worse_than(self, other: Score) -> bool:
        """Whether no group's RMSE exceeds ``other``'s (a better total must not hide a worse group)."""
        return all(self.groups_um[g] <= other.groups_um[g] for g in GROUPS)


def score(rig: Rig, fr: FrictionConfig) -> Score:
    """Play the eight published steps with ``fr`` (identical EDAs) and score them."""
    r = residuals(with_friction(rig, fr))
    groups = {}
    for g in GROUPS:
        rr = np.array([x for x, (ax, h, _, _) in zip(r, PUBLISHED, strict=True) if (ax, h) == g])
        groups[g] = math.sqrt(float(np.mean(rr * rr)))
    return Score(fr, math.sqrt(float(np.mean(r * r))), groups)


#: Most cost evaluations of one Nelder–Mead run (each plays the eight published steps on the simulated plant).
MAX_EVALUATIONS = 220
#: Cost of a group RMSE above the start's, per µm of excess (while keeping groups): large against the
#: total's own slope (a group's RMSE moves the total by at most 1/√2 µm per µm), so the search turns back.
GROUP_PENALTY = 10.0
#: Spread of the later starts around the rig's table, in units of the first simplex's steps.
START_SPREAD = 1.0


@dataclass(frozen=True)
class FitResult:
    """What a fit found: the rig's table, the best total, the best keeping every group, the choice."""

    start: Score
    best_total: Score
    best_kept: Score
    chosen: Score
    starts: int
    evaluations: int

    def markdown(self) -> list[str]:
        """The report's lines on the fit."""
        trade = [g for g in GROUPS if self.best_total.groups_um[g] > self.start.groups_um[g]]
        how = "each of the four RMSEs no worse than the start's" if self.chosen is self.best_kept else "the best total"
        md = [
            f"Last fit: {self.starts} Nelder–Mead runs, {self.evaluations} evaluations; chosen: {how}.",
            "",
            "| | total RMSE (µm) | x free | y free | x held | y held |",
            "|---|---|---|---|---|---|",
        ]
        for name, sc in (
            ("start (the rig file's table)", self.start),
            ("best total found", self.best_total),
            ("best with no group worse than the start", self.best_kept),
        ):
            md.append(f"| {name} | {sc.total_um:.2f} | " + " | ".join(f"{sc.groups_um[g]:.2f}" for g in GROUPS) + " |")
        md.append("")
        if trade:
            worse = ", ".join(f"{ax} {'held' if h else 'free'}" for ax, h in trade)
            md.append(
                f"The best total found is worse than the start in: {worse}. Its table: {_inline(self.best_total)}."
            )
        if self.best_kept is self.start:
            md.append("No table evaluated lowers the total without raising one of the four: the start is kept.")
        md.append("")
        return md


def fit(
    rig: Rig,
    progress: Callable[[int, int], None] | None = None,
    *,
    starts: int = 1,
    keep_groups: bool = True,
    seed: int = 0,
) -> FrictionConfig:
    """The friction table :func:`search` chooses."""
    return search(rig, progress, starts=starts, keep_groups=keep_groups, seed=seed).chosen.friction


def search(
    rig: Rig,
    progress: Callable[[int, int], None] | None = None,
    *,
    starts: int = 1,
    keep_groups: bool = True,
    seed: int = 0,
) -> FitResult:
    """Nelder–Mead on the RMSE over the eight published points, best of ``starts`` runs.

    The cost is flat in places and steps where an MPM's switching threshold crosses a published
    current (the 1.5 A x point sits on it), so one run can end worse than it began: every
    evaluation is kept and the best one is chosen, the rig's own table (evaluated first) included.
    The first run starts from the rig's table (a refit after a model change starts where the last
    fit ended), the others from seeded draws around it.

    Args:
        rig: The rig whose ``[physics.friction]`` is the starting point.
        progress: Called with (evaluations done, most evaluations) after each one, and (done, done) at the end.
        starts: Nelder–Mead runs.
        keep_groups: Choose only among tables whose four group RMSEs are each no worse than the
            rig's table (and penalise excess in the search); otherwise the best total wins.
        seed: Draws the later starts.
    """
    from scipy.optimize import minimize

    assert rig.physics is not None
    base = rig.physics.friction
    pl = base.plate
    x0 = np.array(
        [
            pl.mu_k,
            max(1.0, pl.mu_s / pl.mu_k) if pl.mu_k > 0 else 1.15,
            base.wall.mu_k,
            base.glass.mu_k,
            math.log(base.stribeck.zeta_s_per_mm),
        ]
    )
    most = 1 + starts * MAX_EVALUATIONS
    seen: list[Score] = []

    def evaluate(fr: FrictionConfig) -> Score:
        s = score(rig, fr)
        seen.append(s)
        if progress is not None:
            progress(len(seen), max(len(seen), most))
        return s

    start = evaluate(friction_from(x0, base))

    def cost(v: np.ndarray) -> float:
        s = evaluate(friction_from(v, base))
        if not keep_groups:
            return s.total_um
        excess = sum(max(0.0, s.groups_um[g] - start.groups_um[g]) for g in GROUPS)
        return s.total_um + GROUP_PENALTY * excess

    rng = np.random.default_rng(seed)
    t = time.perf_counter()
    for k in range(starts):
        xk = x0 if k == 0 else x0 + rng.normal(0.0, START_SPREAD, x0.size) * SIMPLEX_STEPS
        minimize(
            cost,
            xk,
            method="Nelder-Mead",
            options={"maxfev": MAX_EVALUATIONS, "xatol": 1e-3, "fatol": 0.05, "initial_simplex": _simplex(xk)},
        )
    if progress is not None:
        progress(len(seen), len(seen))  # the search ended (converged, or out of evaluations)
    overall = min(seen, key=lambda s: s.total_um)
    kept = min((s for s in seen if s.no_worse_than(start)), key=lambda s: s.total_um)
    print(
        f"fit: {starts} start(s), {len(seen)} evaluations in {time.perf_counter() - t:.1f} s; RMSE (µm) "
        f"start {_scores(start)}; best total {_scores(overall)}; best with no group worse {_scores(kept)}",
        flush=True,
    )
    return FitResult(start, overall, kept, kept if keep_groups else overall, starts, len(seen))


def _inline(s: Score) -> str:
    fr = s.friction
    return (
        f"plate μ_s/μ_k {fr.plate.mu_s}/{fr.plate.mu_k}, glass {fr.glass.mu_s}/{fr.glass.mu_k}, "
        f"wall {fr.wall.mu_s}/{fr.wall.mu_k}, Stribeck ζ {fr.stribeck.zeta_s_per_mm} /mm"
    )


def _scores(s: Score) -> str:
    groups = " / ".join(f"{s.groups_um[g]:.2f}" for g in GROUPS)
    return f"{s.total_um:.2f} (x, y free; x, y held: {groups})"


#: First simplex's steps: plate μ_k, μ_s/μ_k, wall μ, glass μ, log ζ.
SIMPLEX_STEPS = np.array([0.25, 0.15, 0.2, 0.08, 1.0])


def _simplex(x0: np.ndarray) -> np.ndarray:
    return np.vstack([x0] + [x0 + np.eye(len(x0))[i] * SIMPLEX_STEPS[i] for i in range(len(x0))])


def toml_table(fr: FrictionConfig) -> str:
    """The ``[physics.friction]`` table for the rig file."""
    lines = ["[physics.friction]", f'model = "{fr.model}"']
    for name in ("plate", "glass", "wall"):
        c: ContactFriction = getattr(fr, name)
        lines.append(f"{name} = {{ mu_s = {c.mu_s}, mu_k = {c.mu_k} }}")
    s = fr.stribeck
    lines.append(f"stribeck = {{ v0_mm_s = {s.v0_mm_s}, zeta_s_per_mm = {s.zeta_s_per_mm} }}")
    return "\n".join(lines) + "\n"


def report(
    rig: Rig,
    fr: FrictionConfig,
    progress: Callable[[int, int], None] | None = None,
    conveyor8: Conveyor8Prediction | None = None,
    fitted: FitResult | None = None,
) -> None:
    """Simulate the curves, write report.png, report.md and fitted.toml (and conveyor8.png).

    Args:
        rig: The rig.
        fr: The friction table to report on.
        progress: Called with (curve points simulated, curve points) after each one.
        conveyor8: The [Conveyor8] prediction, reported in its own section.
        fitted: The fit that chose ``fr``, if one ran.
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
        md.append(f"| {ax} | {hold:g} | {math.sqrt(float(np.mean(a * a))):.2f} | {PAPER_RMSE[(ax, hold)]:g} |")
    allr = np.array([sim - s for *_, s, sim in rows])
    md += [
        "",
        f"Overall RMSE over the {len(rows)} points: {math.sqrt(float(np.mean(allr * allr))):.2f} µm.",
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
    md += fitted.markdown() if fitted is not None else ["Reported without a fit (`--report`).", ""]
    if conveyor8 is not None:
        md += conveyor8_markdown(conveyor8)
        conveyor8_figure(conveyor8, OUT / "conveyor8.png")
    (OUT / "report.md").write_text("\n".join(md), encoding="utf-8")
    (OUT / "fitted.toml").write_text(toml_table(fr), encoding="utf-8")
    print("\n".join(md))


# ---- [Conveyor8]: the device predicted from its own geometry (never fitted) -----------------------

CONVEYOR8_RIG = ROOT / "deploy" / "rigs" / "conveyor-8.toml"
#: [Conveyor8] Fig. 9a: the step at 5 and 7 A (driving = return current), µm: (measured, the paper's model).
#: The paper prints only the two ends of its curves (and its model's largest gap to them, 13.7 %).
CONVEYOR8_STEPS: dict[float, tuple[float, float]] = {5.0: (40.88, 35.96), 7.0: (21.61, 21.46)}
CONVEYOR8_CURRENTS = (5.0, 6.0, 7.0)
#: Steps averaged at each current: all in the stable zone (it lasts ~160 sequences at 5 A).
CONVEYOR8_REPEATS = 30
#: [Conveyor8] §5.4, Fig. 13 at 5 A: sequences, the stable zone's end, its mean step (µm), the linear
#: and the maximum range (mm), the transition zone's mean step (µm).
CONVEYOR8_LONG_SEQUENCES = 400
CONVEYOR8_STABLE_END = 164
CONVEYOR8_STABLE_MEAN_UM = 37.44
CONVEYOR8_LINEAR_RANGE_MM = 6.14
CONVEYOR8_MAX_RANGE_MM = 6.88
CONVEYOR8_TRANSITION_MEAN_UM = 11.92
#: The stable zone ends at the first step below this fraction of the median of the run's first
#: CONVEYOR8_REPEATS steps: the plate reaching the array's edge (the step falls several-fold within
#: one or two sequences there, against a few % between neighbouring steps before it).
EDGE_FRACTION = 0.5


def conveyor8_steps_um(rig: Rig, current_a: float, repeat: int) -> np.ndarray:
    """x steps of ``repeat`` sequences as [Conveyor8]'s runs play them: one driving pulse, the eight returns."""
    seq = {
        "pulse_ms": 20,
        "items": [
            {
                "type": "step",
                "axis": "x",
                "direction": "+",
                "driving_a": current_a,
                "return_a": current_a,
                "repeat": repeat,
            }
        ],
    }
    _, _, motion = play_on_plant(rig, seq)
    steps = motion["steps_um"]
    assert isinstance(steps, list)
    return np.array([s[0] for s in steps], dtype=float)


@dataclass(frozen=True)
class LongRun:
    """[Conveyor8]'s 400-sequence run at 5 A, cut into its zones."""

    steps_um: np.ndarray
    #: Sequences in the stable zone (from the first): the steps before the edge drop.
    stable_sequences: int

    @property
    def linear_range_mm(self) -> float:
        """The plate's travel over the stable zone."""
        return float(self.steps_um[: self.stable_sequences].sum()) / 1000

    @property
    def max_range_mm(self) -> float:
        """The plate's travel over the whole run."""
        return float(self.steps_um.sum()) / 1000

    @property
    def stable_mean_um(self) -> float:
        return float(self.steps_um[: self.stable_sequences].mean())

    @property
    def stable_std_um(self) -> float:
        return float(self.steps_um[: self.stable_sequences].std())


def long_run(steps_um: np.ndarray) -> LongRun:
    """Cut a long run at the edge drop (:data:`EDGE_FRACTION`); the whole run if it never drops."""
    typical = float(np.median(steps_um[:CONVEYOR8_REPEATS]))
    low = np.flatnonzero(steps_um < EDGE_FRACTION * typical)
    return LongRun(steps_um, int(low[0]) if low.size else steps_um.size)


@dataclass(frozen=True)
class Conveyor8Prediction:
    """The simulated [Conveyor8] device against the paper's measurements."""

    #: current (A) → the x steps of CONVEYOR8_REPEATS sequences from the rig's start, µm.
    steps_um: dict[float, np.ndarray]
    long: LongRun


def predict_conveyor8(rig: Rig) -> Conveyor8Prediction:
    """Simulate [Conveyor8]'s step-vs-current runs and its 400-sequence run on its own rig file."""
    steps = {i: conveyor8_steps_um(rig, i, CONVEYOR8_REPEATS) for i in CONVEYOR8_CURRENTS}
    return Conveyor8Prediction(steps, long_run(conveyor8_steps_um(rig, 5.0, CONVEYOR8_LONG_SEQUENCES)))


def conveyor8_markdown(p: Conveyor8Prediction) -> list[str]:
    """The report's [Conveyor8] section."""
    lr = p.long
    s = lr.steps_um
    n = lr.stable_sequences
    zone = s[:n]
    after = s[n:]
    # how far the trajectory strays from the straight line through its stable zone's ends
    line = np.linspace(0.0, zone.sum(), n + 1)[1:]
    bow_um = float(np.max(np.abs(np.cumsum(zone) - line))) if n else 0.0
    md = [
        "## [Conveyor8]: the device predicted from its own geometry",
        "",
        "Simulated on `deploy/rigs/conveyor-8.toml` ([Conveyor8] Table 1, Coulomb friction with the",
        "simulator's default coefficients): nothing here is fitted, neither to [Conveyor8] nor by the",
        "daa-2x2 fit above. Each sequence is one driving pulse and the eight returns at the same current",
        f"(20 ms pulses), as the paper runs them; {CONVEYOR8_REPEATS} sequences a current from the rig's start,",
        "all in the stable zone (mean ± standard deviation over them).",
        "",
        "![simulated conveyor-8](conveyor8.png)",
        "",
        "| current (A) | simulated step (µm) | measured, [Conveyor8] Fig. 9a (µm) | the paper's model (µm) |",
        "|---|---|---|---|",
    ]
    for i, st in p.steps_um.items():
        measured, model = CONVEYOR8_STEPS.get(i, (math.nan, math.nan))
        m = f"{measured:g}" if not math.isnan(measured) else "not printed"
        mm = f"{model:g}" if not math.isnan(model) else "not printed"
        md.append(f"| {i:g} | {st.mean():.2f} ± {st.std():.2f} | {m} | {mm} |")
    md += [
        "",
        "The 400-sequence run at 5 A ([Conveyor8] Fig. 13). Criterion: the stable zone runs from the first",
        f"sequence to the last before the first step under {EDGE_FRACTION:g} × the median of the first",
        f"{CONVEYOR8_REPEATS} steps (the plate at the array's edge: the step falls several-fold within a",
        "sequence or two there); the linear range is the plate's travel over it, as the paper's",
        "6.14 mm is (164 × 37.44 µm).",
        "",
        "| | simulated | [Conveyor8] |",
        "|---|---|---|",
        f"| stable zone (sequences) | 0–{n} | 0–{CONVEYOR8_STABLE_END} |",
        f"| mean step in it (µm) | {lr.stable_mean_um:.2f} ± {lr.stable_std_um:.2f} | {CONVEYOR8_STABLE_MEAN_UM:g} |",
        f"| linear range (mm) | {lr.linear_range_mm:.3f} | {CONVEYOR8_LINEAR_RANGE_MM:g} |",
        f"| maximum range (mm) | {lr.max_range_mm:.3f} | {CONVEYOR8_MAX_RANGE_MM:g} |",
        f"| travel after the stable zone (mm) | {float(after.sum()) / 1000:.3f} | "
        f"{CONVEYOR8_MAX_RANGE_MM - CONVEYOR8_LINEAR_RANGE_MM:.2f} |",
        "",
        "The plate's size and start are not printed; the rig's start was chosen so that the plate's mass",
        "centre reaches the leading MPMs after the published linear range (comment in the rig file), so",
        "the linear range, and the stable zone's length, are set by that choice, not predicted; the",
        "steps, and their mean over the zone, are (the steps grow as the plate advances, so where it",
        "starts weighs on the mean too).",
        "",
        f"In the stable zone the simulated step is not flat: {zone.min():.1f} to {zone.max():.1f} µm "
        f"(first ten {zone[:10].mean():.1f} µm, last ten {zone[-10:].mean():.1f} µm);",
        f"the trajectory strays at most {bow_um:.0f} µm from the straight line through the zone's ends.",
        f"The paper's mean is {100 * (CONVEYOR8_STABLE_MEAN_UM / CONVEYOR8_STEPS[5.0][0] - 1):+.1f} % from its "
        "first step (its measure of the zone's flatness);",
        f"the simulated mean is {100 * (lr.stable_mean_um / float(s[0]) - 1):+.1f} % from its first "
        f"({float(s[0]):.2f} µm). Past the zone the simulated plate stops within a few sequences: no",
        f"transition zone (the paper's: sequences {CONVEYOR8_STABLE_END}–218, mean "
        f"{CONVEYOR8_TRANSITION_MEAN_UM:g} µm, which its own model does not reproduce either).",
        "",
    ]
    return md


def conveyor8_figure(p: Conveyor8Prediction, path: Path) -> None:
    """conveyor8.png: the step against current, and the 400-sequence run's trajectory and steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    cur = list(p.steps_um)
    a.errorbar(
        cur, [p.steps_um[i].mean() for i in cur], [p.steps_um[i].std() for i in cur], fmt="o-", label="simulated"
    )
    pub = sorted(CONVEYOR8_STEPS)
    a.plot(pub, [CONVEYOR8_STEPS[i][0] for i in pub], "s", mfc="none", ms=8, label="measured ([Conveyor8] Fig. 9a)")
    a.plot(pub, [CONVEYOR8_STEPS[i][1] for i in pub], "^", mfc="none", ms=8, label="the paper's model")
    a.set_xlabel("driving = return current (A)")
    a.set_ylabel("displacement step (µm)")
    a.set_title(f"step vs current ({CONVEYOR8_REPEATS} sequences each)")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    s = p.long.steps_um
    seqs = np.arange(1, s.size + 1)
    b.plot(seqs, np.cumsum(s) / 1000, "-", label="simulated travel (mm)")
    b.axvline(p.long.stable_sequences, color="tab:blue", ls=":", label="simulated stable zone's end")
    b.axvline(CONVEYOR8_STABLE_END, color="tab:red", ls=":", label="[Conveyor8] stable zone's end")
    b.axhline(CONVEYOR8_LINEAR_RANGE_MM, color="tab:red", ls="--", lw=0.8, label="[Conveyor8] linear range")
    b.axhline(CONVEYOR8_MAX_RANGE_MM, color="tab:red", ls="-.", lw=0.8, label="[Conveyor8] maximum range")
    b.set_xlabel("sequence")
    b.set_ylabel("travel (mm)")
    b.set_title("400 sequences at 5 A (Fig. 13)")
    b.grid(alpha=0.3)
    b2 = b.twinx()
    b2.plot(seqs, s, ".", color="0.5", ms=2)
    b2.set_ylabel("step (µm, grey)")
    b.legend(fontsize=7, loc="center right")
    fig.suptitle("conveyor-8 predicted from its own geometry (nothing fitted)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default=str(ROOT / "deploy" / "rigs" / "daa-2x2.toml"))
    ap.add_argument("--report", action="store_true", help="do not fit: report the rig file's friction")
    ap.add_argument("--progress", action="store_true", help="show progress even when stderr is not a terminal")
    ap.add_argument("--conveyor8-rig", default=str(CONVEYOR8_RIG), help="the [Conveyor8] rig predicted")
    ap.add_argument(
        "--conveyor8", action="store_true", help="only print the [Conveyor8] prediction (no fit, no files written)"
    )
    ap.add_argument("--starts", type=int, default=8, help="Nelder-Mead runs, the best kept (default 8)")
    ap.add_argument("--seed", type=int, default=0, help="draws the later starts (default 0)")
    ap.add_argument(
        "--total-only",
        action="store_true",
        help="choose the best total RMSE even if one of the four groups gets worse than the rig's table",
    )
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    assert rig.physics is not None, "the rig needs a [physics] table"
    conveyor8 = predict_conveyor8(load_rig(args.conveyor8_rig))
    if args.conveyor8:
        print("\n".join(conveyor8_markdown(conveyor8)))
        return 0
    with cli_display(json=False, forced=args.progress) as display:
        fitting = display.counter("calibration fit", "evaluations") if display.enabled else None
        found = (
            None
            if args.report
            else search(rig, fitting, starts=args.starts, keep_groups=not args.total_only, seed=args.seed)
        )
        fr = rig.physics.friction if found is None else found.chosen.friction
        print(toml_table(fr))
        curves = display.counter("report curves", "points") if display.enabled else None
        report(rig, fr, curves, conveyor8, found)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
