"""The simulator against the papers' published numbers, each with a tolerance argued from the papers.

``test_plant.py`` checks single points of the published curves; this file checks what the
papers measured over many runs ([Conveyor8]'s 400-sequence run and its 30 forth-and-back
repetitions, [DAA2x2]'s 20 repetitions a point), the shapes of the step-versus-current curves,
and properties a result must have whatever the kernel's arithmetic (the integrator step, how
the samples are cut into blocks). The kernel is not expected to reproduce any earlier kernel to
the bit: a test here fails only when a result leaves what the papers allow.

Where the tolerances come from:

* [Conveyor8] §5.1: its own model differs from its measurement by up to 13.7 % (5–7 A). A
  model as good as the paper's passes a 13.7 % band.
* [Conveyor8] §5.3: the step's standard deviation over 30 forth-and-back runs, 3.75 / 3.70 µm,
  camera included. A σ estimated from 30 runs is known only within its χ² interval (29 degrees
  of freedom): the 95 % upper limit is 1.34 σ = 5.04 µm. The camera adds its own spread, so
  the mechanical one can only be smaller.
* [Conveyor8] §4.2: one camera pixel is 10.42 µm; the paper cannot see less ("about 0", "less
  than one pixel").
* docs/physics.md, "Known limits": a result depends on the integrator step by ±10 % near the
  switching threshold (a stick–slip transition is resolved to one step), ±2 % away from it.
  An order or a fall claimed from the papers must exceed that, or it could be a step artefact.

Seeds: both rigs have no friction spread (``spread = 0``), so their seed changes only the
camera noise and one run of a sequence is the whole distribution; where a claim is about
heterogeneous EDAs, the friction spread is drawn with several seeds.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import stats

from daqctl.rig.config import Rig, load_rig
from daqctl.sequences import CompiledSequence
from daqctl.sim_backend.physics import ArrayPlant
from daqctl.sim_backend.physics.run import play_on_plant
from tests.conftest import step_seq
from tools import calibrate  # the repository root is on sys.path (pytest's pythonpath)

RIGS = Path(__file__).resolve().parents[4] / "deploy" / "rigs"

pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")

F64 = NDArray[np.float64]

#: [Conveyor8] §5.1: the largest difference between its model and its measurement (5 A).
C8_MODEL_DIFFERENCE = 0.137
#: [Conveyor8] §4.2: the camera's resolution, µm a pixel.
C8_PIXEL_UM = 10.42
#: [Conveyor8] §5.3: the larger of the two measured step standard deviations (x+ / x−), µm.
C8_STEP_SIGMA_UM = 3.75
#: 95 % upper confidence limit of a σ estimated from [Conveyor8]'s 30 runs (χ², 29 dof): 5.04 µm.
C8_STEP_SIGMA_UPPER_UM = C8_STEP_SIGMA_UM * math.sqrt(29 / stats.chi2.ppf(0.025, 29))
#: docs/physics.md "Known limits": dependence on the integrator step near / away from the threshold.
DT_NEAR_THRESHOLD = 0.10
DT_AWAY = 0.02


@pytest.fixture(scope="module")
def daa() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


@pytest.fixture(scope="module")
def conveyor() -> Rig:
    return load_rig(RIGS / "conveyor-8.toml")


def _long_run_sequence() -> dict[str, object]:
    """[Conveyor8] §5.4: 400 complete sequences (driving pulse, then the eight returns) at 5 A, 20 ms."""
    return step_seq("x", 5.0, return_a=5.0, repeat=400)


@pytest.fixture(scope="module")
def long_run(conveyor: Rig) -> tuple[ArrayPlant, CompiledSequence, F64]:
    """The long run played once for the module: the plant, the compiled sequence, each sequence's x step (µm)."""
    plant, compiled, motion = play_on_plant(conveyor, _long_run_sequence())
    steps = np.array(motion["steps_um"], dtype=np.float64)[:, 0]
    assert steps.size == 400
    return plant, compiled, steps


def stable_zone_end(steps: F64) -> int:
    """Index of the first sequence after the stable zone: the first step below half the mean of the first 100.

    [Conveyor8] §5.4: the transition zone's mean step (11.92 µm) is 32 % of the stable zone's
    (37.44 µm), so a step under half the stable mean is outside the stable zone by the paper's
    own numbers, and the stable zone's steps (σ 3.7 µm) never come near half of it.
    """
    low = np.flatnonzero(steps < 0.5 * steps[:100].mean())
    assert low.size, "the steps never collapse: the plate never reached the array's edge"
    return int(low[0])


def _with_spread(rig: Rig, spread: float) -> Rig:
    assert rig.physics is not None
    friction = rig.physics.friction.model_copy(update={"spread": spread})
    return rig.model_copy(update={"physics": rig.physics.model_copy(update={"friction": friction})})


def _with_dt(rig: Rig, dt_us: float) -> Rig:
    assert rig.physics is not None
    return rig.model_copy(update={"physics": rig.physics.model_copy(update={"integrator_dt_us": dt_us})})


# ---- [Conveyor8]: the 400-sequence run -------------------------------------------------------


def test_conveyor8_stable_zone_mean_step_and_linear_range(long_run: tuple[ArrayPlant, CompiledSequence, F64]) -> None:
    """[Conveyor8] §5.4, Fig. 13: stable zone to sequence 164, mean step 37.44 µm, linear range 0–6.14 mm.

    The mean is a prediction (conveyor-8 keeps the default friction; nothing was fitted to
    it): 13.7 %, the paper's own model's difference. The plate's start was chosen so that the
    stop falls at 6.14 mm (the rig's comments), so the range checks that the plate still stops
    where it was placed to: the paper's 6.14 mm is 164 × 37.44 µm, known to one sequence (where
    Fig. 13's zone is cut, 37.44 µm) plus the random walk of 164 steps of σ 3.75 µm
    (√164 × 3.75 = 48 µm): ±85 µm, 2.3 steps, 1.4 % of the range.
    """
    _, _, steps = long_run
    end = stable_zone_end(steps)
    zone = steps[:end]
    assert zone.mean() == pytest.approx(37.44, rel=C8_MODEL_DIFFERENCE), zone.mean()
    linear_range_um = float(zone.sum())
    tolerance_um = 37.44 + math.sqrt(164) * C8_STEP_SIGMA_UM
    assert abs(linear_range_um - 6140.0) < tolerance_um, (end, linear_range_um)


#: Friction spread of the heterogeneous draws (relative σ of each MPM's coefficients): the papers
#: blame error bars and straightness on friction heterogeneity ([DAA2x2] §5.1) without a number.
DRAW_SPREAD = 0.1


def test_conveyor8_stable_zone_and_linear_range_hold_for_heterogeneous_mpms(conveyor: Rig) -> None:
    """The stable zone's claims hold for an array of unequal EDAs, not only for eight identical ones.

    Four seeded draws of each MPM's friction (10 % spread), the long run each: every draw's
    linear range within the ±85 µm of the paper's 6.14 mm (argued above: it is set by where the
    plate's mass centre passes the leading MPMs, geometry, not friction), and the mean over the
    draws of the stable zone's mean step within 13.7 % of 37.44 µm (a single draw's moves by
    ~10 % with its friction, as a real array's would).
    """
    varied = _with_spread(conveyor, DRAW_SPREAD)
    means, ranges = [], []
    for seed in range(4):
        _, _, motion = play_on_plant(varied, _long_run_sequence(), seed=seed)
        steps = np.array(motion["steps_um"], dtype=np.float64)[:, 0]
        zone = steps[: stable_zone_end(steps)]
        means.append(float(zone.mean()))
        ranges.append(float(zone.sum()))
    tolerance_um = 37.44 + math.sqrt(164) * C8_STEP_SIGMA_UM
    assert all(abs(r - 6140.0) < tolerance_um for r in ranges), ranges
    assert np.mean(means) == pytest.approx(37.44, rel=C8_MODEL_DIFFERENCE), means


def test_conveyor8_stable_zone_steps_repeat_within_the_measured_spread(
    long_run: tuple[ArrayPlant, CompiledSequence, F64],
) -> None:
    """[Conveyor8] §5.3: σ of the step 3.75 / 3.70 µm over 30 runs, camera included.

    The spread compared is the sequence-to-sequence one, the standard deviation of the
    differences of consecutive steps over √2: the paper's 30 runs were made at one place, while
    along the model's stable zone the step also drifts slowly (32 → 48 µm in 20-sequence means;
    the zone's whole σ is 4.9 µm), which the repeatability runs do not contain. Bound: the 95 %
    upper limit of the paper's σ (5.04 µm), since the mechanical spread is at most the measured one.
    """
    _, _, steps = long_run
    zone = steps[: stable_zone_end(steps)]
    step_to_step = float(np.diff(zone).std(ddof=1) / math.sqrt(2))
    assert step_to_step < C8_STEP_SIGMA_UPPER_UM, step_to_step


def _return_phases(compiled: CompiledSequence) -> list[tuple[float, float]]:
    """(end of the driving pulse, start of the next one or the end), device seconds, per sequence."""
    rate = compiled.sample_rate_hz
    starts = [s.start for s in compiled.segments() if s.kind == "driving"]
    ends = [s.start + s.n for s in compiled.segments() if s.kind == "driving"]
    nexts = [*starts[1:], compiled.samples_per_channel]
    return [(e / rate, n / rate) for e, n in zip(ends, nexts, strict=True)]


def test_conveyor8_returns_leave_the_plate_within_a_pixel(long_run: tuple[ArrayPlant, CompiledSequence, F64]) -> None:
    """[Conveyor8] §5.2, Fig. 10: while the eight MPMs return one by one, the plate moves less than one pixel.

    Checked over every return phase of the stable zone (the paper showed four sequences): the
    largest excursion of the plate from where the driving pulse left it, against the 10.42 µm
    pixel the paper states it as, a quarter of the step.
    """
    plant, compiled, steps = long_run
    t, x, _ = plant.history()
    worst = 0.0
    for start_s, end_s in _return_phases(compiled)[: stable_zone_end(steps)]:
        inside = (t > start_s) & (t < end_s)
        at_ends = np.interp([start_s, end_s], t, x)
        excursion = np.abs(np.concatenate([x[inside], at_ends[1:]]) - at_ends[0])
        worst = max(worst, float(excursion.max()))
    assert worst < C8_PIXEL_UM, worst


def test_conveyor8_steps_collapse_at_the_array_edge_and_the_plate_stops(
    long_run: tuple[ArrayPlant, CompiledSequence, F64],
) -> None:
    """[Conveyor8] §5.4: past the stable zone the step falls; from sequence ~220 the plate is at rest.

    The fall: the 54 sequences after the stable zone (the paper's transition zone, 164–218)
    average under half the stable step (measured: 11.92 µm, 32 %). The stop: from sequence 220
    (the paper's point q) the plate stays within one pixel of where it was, what "about 0" means
    at the camera's resolution.
    """
    _, _, steps = long_run
    end = stable_zone_end(steps)
    stable = steps[:end].mean()
    assert end + 54 <= 220
    assert steps[end : end + 54].mean() < 0.5 * stable
    position_from_q = np.cumsum(steps[220:])
    assert np.abs(position_from_q).max() < C8_PIXEL_UM, position_from_q


@pytest.mark.xfail(
    strict=True,
    reason=(
        "the model's stop at the edge is abrupt (docs/physics.md, 'Known limits'): the leading MPMs, "
        "carrying the whole plate, can no longer be returned at 5 A. Measured: the 54 sequences after "
        "the stable zone average 0.2 µm (paper 11.92 µm), maximum range 6.135 mm (paper 6.88 mm)"
    ),
)
def test_conveyor8_transition_zone_and_maximum_range_as_measured(
    long_run: tuple[ArrayPlant, CompiledSequence, F64],
) -> None:
    """[Conveyor8] §5.4: transition zone 164–218 with a mean step of 11.92 µm; maximum range 6.88 mm.

    Tolerances as for the stable zone: 13.7 % on a mean step, and on a range one stable step plus
    the random walk of the steps before it (√218 × 3.75 µm).
    """
    _, _, steps = long_run
    end = stable_zone_end(steps)
    assert steps[end : end + 54].mean() == pytest.approx(11.92, rel=C8_MODEL_DIFFERENCE)
    assert abs(steps.sum() - 6880.0) < 37.44 + math.sqrt(218) * C8_STEP_SIGMA_UM


# ---- [Conveyor8]: single steps and the forth-and-back runs ------------------------------------


def _conveyor8_step_um(rig: Rig, current_a: float) -> float:
    _, _, motion = play_on_plant(rig, step_seq("x", current_a, return_a=current_a))
    return float(motion["steps_um"][0][0])  # type: ignore[index]


def test_conveyor8_step_falls_from_5_to_7_a_in_the_measured_proportion(conveyor: Rig) -> None:
    """[Conveyor8] §5.1, Fig. 9a: the step falls with the driving current, 40.88 µm (5 A) → 21.61 µm (7 A).

    ``test_plant.py`` checks the two ends against the measurement; here the shape: the fall at
    every 0.5 A (each by more than the ±2 % integrator-step dependence away from the threshold,
    so not an artefact of it), and the ratio of the ends, 0.529 measured, within the paper's
    13.7 % (its own model, 35.96 → 21.46 µm, gives 0.597: inside the band, 12.9 % off).
    """
    steps = [_conveyor8_step_um(conveyor, i) for i in (5.0, 5.5, 6.0, 6.5, 7.0)]
    for a, b in itertools.pairwise(steps):
        assert b < (1 - DT_AWAY) * a, steps
    assert steps[-1] / steps[0] == pytest.approx(21.61 / 40.88, rel=C8_MODEL_DIFFERENCE), steps


def _forth_and_back(rig: Rig, runs: int) -> tuple[F64, F64]:
    """[Conveyor8] §5.3: all eight MPMs switched +x then −x at 5 A, ``runs`` times, no returns: each step, µm."""
    coils = [f"{a}.x" for a in rig.actuator_ids]
    items: list[dict[str, object]] = []
    for _ in range(runs):
        for current_a in (5.0, -5.0):
            items += [{"type": "pulse", "coils": coils, "current_a": current_a}, {"type": "wait", "ms": 20}]
    plant, compiled, _ = play_on_plant(rig, {"pulse_ms": 20, "items": items})
    rate = compiled.sample_rate_hz
    # read each position once the wait after its pulse is over (the plate at rest by then)
    ends = np.array([(s.start + s.n) / rate + 0.02 for s in compiled.segments() if s.kind == "pulse"])
    x, _ = plant.positions_at_um(ends)
    dx = np.diff(np.concatenate([[0.0], x]))
    return dx[0::2], dx[1::2]


def test_conveyor8_forth_and_back_steps_repeat_and_agree_in_both_directions(conveyor: Rig) -> None:
    """[Conveyor8] §5.3: 30 forth-and-back runs at 5 A: mean 41.80 / 41.92 µm, σ 3.75 / 3.70 µm.

    Spread: each direction's σ at most the 95 % upper limit of the measured one (5.04 µm; the
    camera is in the measured σ). Symmetry: the paper's two means differ by 0.12 µm, well within
    the standard error of a difference of two 30-run means (3.75 µm × √(2/30) = 0.97 µm); the
    model's must too, within twice that.
    """
    forth, back = _forth_and_back(conveyor, 30)
    assert forth.size == back.size == 30
    assert np.all(forth > 0) and np.all(back < 0)
    assert forth.std(ddof=1) < C8_STEP_SIGMA_UPPER_UM
    assert back.std(ddof=1) < C8_STEP_SIGMA_UPPER_UM
    assert abs(forth.mean() + back.mean()) < 2 * C8_STEP_SIGMA_UM * math.sqrt(2 / 30), (forth.mean(), back.mean())


@pytest.mark.xfail(
    strict=True,
    reason=(
        "at the start position the model's 5 A step is ~20 % short (measured 33.15 µm single step, 33.0 / "
        "33.8 µm forth and back) and its 7 A step 18.5 % (17.62 µm); the shape of the fall is right (ratio "
        "0.532 against 0.529) and the stable zone's mean matches (37.8 µm against 37.44), because the "
        "model's step grows along the zone, where the paper's first step (40.88 µm) is above its zone mean"
    ),
)
def test_conveyor8_steps_at_the_start_within_the_papers_model_difference(conveyor: Rig) -> None:
    """[Conveyor8] §5.1 and §5.3: 40.88 µm (5 A), 21.61 µm (7 A), 41.80 / 41.92 µm forth and back, within 13.7 %."""
    assert _conveyor8_step_um(conveyor, 5.0) == pytest.approx(40.88, rel=C8_MODEL_DIFFERENCE)
    assert _conveyor8_step_um(conveyor, 7.0) == pytest.approx(21.61, rel=C8_MODEL_DIFFERENCE)
    forth, back = _forth_and_back(conveyor, 30)
    assert forth.mean() == pytest.approx(41.80, rel=C8_MODEL_DIFFERENCE)
    assert -back.mean() == pytest.approx(41.92, rel=C8_MODEL_DIFFERENCE)


# ---- [DAA2x2] Fig. 9: the step-versus-current curves -------------------------------------------


def _step_um(rig: Rig, axis: str, driving_a: float, holding_a: float = 0.0, seed: int | None = None) -> float:
    _, _, motion = play_on_plant(rig, step_seq(axis, driving_a, holding_a), seed=seed)
    return float(motion["steps_um"][0][0 if axis == "x" else 1])  # type: ignore[index]


#: [DAA2x2] §5.1: the smallest driving currents that moved the object, A, by (axis, holding current).
DAA_MINIMUM_A = {("x", 0.0): 1.5, ("y", 0.0): 1.75, ("x", 1.0): 2.5, ("y", 1.0): 2.75}
#: The currents the paper prints (1.5, 1.75, 2, 2.5, 2.75, 6 A) lie on a 0.25 A grid and it gives no
#: finer resolution for its minimum currents: each is taken as the first point of that grid that
#: moved, so the true one is up to 0.25 A lower.
DAA_GRID_A = 0.25


def _daa_minimum_current_a(rig: Rig, axis: str, holding_a: float) -> float:
    """The smallest driving current (to 0.01 A) whose step moves the plate by more than one camera pixel."""
    assert rig.physics is not None
    pixel = rig.physics.camera.resolution_um
    lo, hi = 0.5, 5.0
    assert _step_um(rig, axis, lo, holding_a) < pixel < _step_um(rig, axis, hi, holding_a)
    while hi - lo > 0.01:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _step_um(rig, axis, mid, holding_a) > pixel else (mid, hi)
    return hi


@pytest.mark.parametrize(
    ("holding_a", "currents_a"), [(0.0, (2.0, 2.5, 3.0, 4.0, 5.0, 6.0)), (1.0, (2.5, 2.75, 3.0, 4.0))]
)
def test_daa2x2_x_step_below_the_y_step_at_equal_current(
    daa: Rig, holding_a: float, currents_a: tuple[float, ...]
) -> None:
    """[DAA2x2] §5.1: "for the same driving current value, the obtained displacement is lower along x".

    Cause: the x wires are nearer the MPM (d2 = 0.185 < d3 = 0.253 mm), a stronger force, a
    faster switch. The gap must exceed the integrator-step dependence: 10 % within 0.5 A of the
    y axis' published minimum current, 2 % beyond. Not at 6 A with holding: there the paper's own
    points are x 26.86 > y 26.29 µm (equal within their 2–3 µm straightness errors).
    """
    for current_a in currents_a:
        x = _step_um(daa, "x", current_a, holding_a)
        y = _step_um(daa, "y", current_a, holding_a)
        near = current_a - DAA_MINIMUM_A[("y", holding_a)] <= 0.5
        margin = DT_NEAR_THRESHOLD if near else DT_AWAY
        assert x < (1 - margin) * y, (current_a, x, y)


#: Seeds of the friction draws on daa-2x2 (eight: a σ from them is known to a factor F(7, 7)).
DRAWS = range(8)


def test_daa2x2_x_below_y_holds_over_friction_draws(daa: Rig) -> None:
    """The x < y order comes from the wires' depths, not from the friction: it survives heterogeneous EDAs.

    Eight seeded draws of each MPM's friction (10 % spread), no holding: at each current the
    mean relative gap (y − x)/y over the draws exceeds the 2 % integrator-step dependence, and
    no draw reverses the order.
    """
    varied = _with_spread(daa, DRAW_SPREAD)
    for current_a in (2.0, 3.0, 4.0, 6.0):
        x = np.array([_step_um(varied, "x", current_a, seed=s) for s in DRAWS])
        y = np.array([_step_um(varied, "y", current_a, seed=s) for s in DRAWS])
        assert np.all(x < y), (current_a, x, y)
        assert ((y - x) / y).mean() > DT_AWAY, (current_a, x, y)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_daa2x2_step_spread_over_friction_draws_falls_with_current(daa: Rig, axis: str) -> None:
    """[DAA2x2] §5.1: "the error bars decreased as the driving current increased" (friction matters less).

    σ of the step over eight friction draws at 2 A and at 6 A: the ratio must be significant,
    above the 97.5 % point of F(7, 7) under the square root (2.23), i.e. not a chance of
    eight draws.
    """
    varied = _with_spread(daa, DRAW_SPREAD)
    low = np.array([_step_um(varied, axis, 2.0, seed=s) for s in DRAWS])
    high = np.array([_step_um(varied, axis, 6.0, seed=s) for s in DRAWS])
    bound = math.sqrt(stats.f.ppf(0.975, len(DRAWS) - 1, len(DRAWS) - 1))
    assert low.std(ddof=1) > bound * high.std(ddof=1), (low, high)


@pytest.mark.parametrize(("axis", "holding_a"), list(DAA_MINIMUM_A))
def test_daa2x2_step_is_largest_at_the_minimum_current_and_falls_above_it(
    daa: Rig, axis: str, holding_a: float
) -> None:
    """[DAA2x2] §5.1, Fig. 9: the displacement decreases as the driving current increases, from the minimum up.

    ``test_plant.py`` checks the fall from 2 to 6 A without holding; this one starts just above
    the model's own minimum current (+0.05 A), where the step is largest, and covers holding.
    Each point 0.5 A on is lower by more than the 10 % near-threshold integrator-step dependence.
    """
    minimum_a = _daa_minimum_current_a(daa, axis, holding_a)
    steps = [_step_um(daa, axis, minimum_a + d, holding_a) for d in (0.05, 0.5, 1.0, 1.5)]
    for a, b in itertools.pairwise(steps):
        assert b < (1 - DT_NEAR_THRESHOLD) * a, (minimum_a, steps)


def test_daa2x2_minimum_currents_are_ordered_as_published(daa: Rig) -> None:
    """[DAA2x2] §5.1: minimum currents x 1.5 / y 1.75 A free, 2.5 / 2.75 A with 1 A holding.

    y needs more than x (its wires are farther), and holding shifts both up by 1.0 A ("the
    increased friction force generated by the holding current"). Each published minimum is
    uncertain by one grid step of Fig. 9 (0.25 A), so the shift by 0.5 A: it must be within
    1.0 ± 0.5 A. The y-above-x gaps (0.1–0.25 A here) are far above the bisection's 0.01 A.
    Without holding the minima are within one grid step of the published ones.
    """
    minimum = {key: _daa_minimum_current_a(daa, *key) for key in DAA_MINIMUM_A}
    for holding_a in (0.0, 1.0):
        assert minimum[("y", holding_a)] > minimum[("x", holding_a)] + 0.05, minimum
    for axis in ("x", "y"):
        shift = minimum[(axis, 1.0)] - minimum[(axis, 0.0)]
        assert abs(shift - 1.0) <= 2 * DAA_GRID_A, (axis, minimum)
        published = DAA_MINIMUM_A[(axis, 0.0)]
        assert published - DAA_GRID_A - 0.01 <= minimum[(axis, 0.0)] <= published + 0.01, (axis, minimum)


@pytest.mark.xfail(
    strict=True,
    reason=(
        "with 1 A holding the model moves from 2.19 A (x) and 2.42 A (y), 0.06 / 0.08 A below the grid "
        "step under the published 2.5 / 2.75 A: holding shifts its minimum currents by 0.69 / 0.80 A, "
        "not 1.0 A (the friction was fitted to the steps, not to the minimum currents)"
    ),
)
def test_daa2x2_minimum_currents_with_holding_within_a_grid_step(daa: Rig) -> None:
    """[DAA2x2] §5.1: with 1 A holding the smallest moving currents are 2.5 A (x) and 2.75 A (y), to 0.25 A."""
    for axis in ("x", "y"):
        published = DAA_MINIMUM_A[(axis, 1.0)]
        found = _daa_minimum_current_a(daa, axis, 1.0)
        assert published - DAA_GRID_A - 0.01 <= found <= published + 0.01, (axis, found)


#: [DAA2x2] Fig. 9 points printed in the text (axis, holding A, driving A, µm) and §5.1's RMSE of
#: the paper's own model over its points, by (axis, holding): the calibration tool's, one list.
DAA_FIG9 = calibrate.PUBLISHED
DAA_PAPER_MODEL_RMSE_UM = calibrate.PAPER_RMSE


def test_daa2x2_published_points_within_the_papers_own_model_error(daa: Rig) -> None:
    """[DAA2x2] §5.1: the simulator is at least as close to Fig. 9 as the paper's model was (its RMSE).

    Over the eight points the paper prints (the paper's RMSE is over all its points), by axis
    and holding current: the tolerance is the paper's own judgement of an adequate model.
    """
    for key, paper_rmse in DAA_PAPER_MODEL_RMSE_UM.items():
        points = [(i, um) for axis, h, i, um in DAA_FIG9 if (axis, h) == key]
        residuals = [_step_um(daa, key[0], i, key[1]) - um for i, um in points]
        rmse = math.sqrt(sum(r * r for r in residuals) / len(residuals))
        assert rmse <= paper_rmse, (key, residuals)


# ---- [DAA2x2] §5.3: six +x steps ---------------------------------------------------------------


def _six_x_steps(rig: Rig) -> tuple[float, float, F64]:
    """Six +x steps at 3 A without holding: x travel, y drift (µm) and each step's y component."""
    _, _, motion = play_on_plant(rig, step_seq("x", 3.0, repeat=6))
    travel, drift = np.array(motion["displacement_um"], dtype=np.float64)
    return float(travel), float(drift), np.array(motion["steps_um"], dtype=np.float64)[:, 1]


def test_daa2x2_six_x_steps_drift_towards_minus_y_in_proportion_to_travel(daa: Rig) -> None:
    """Six +x steps at 3 A: what the model claims of its y drift, at 10 µs (the rig) and 5 µs.

    [DAA2x2] §5.3 measured 37.8 µm, dominant towards +y, without holding. The model does not
    reproduce that (docs/physics.md, "Holding current and straightness"); its drift comes from
    the turning plate ("Plate rotation"): the MPMs sit on their y− walls, the first step leaves
    the loads uneven, and from then on each step drifts towards −y, ≈ 1.8 % of the x travel
    (3 A). Checked: no drift in the first step (under 0.1 µm, a seventh of the camera pixel and
    an eighth of a later step's), every later step towards −y, the drift 1.8 % of the travel
    within 10 %, and the 10 µs and 5 µs drifts within 10 % of each other: the drift is the sum of
    stick–slip transitions each resolved to one integrator step, the near-threshold class.
    """
    drifts = {}
    for dt_us in (10.0, 5.0):
        travel, drift, per_step = _six_x_steps(_with_dt(daa, dt_us))
        assert abs(per_step[0]) < 0.1, (dt_us, per_step)
        assert np.all(per_step[1:] < 0), (dt_us, per_step)
        assert -drift / travel == pytest.approx(0.018, rel=DT_NEAR_THRESHOLD), (dt_us, travel, drift)
        drifts[dt_us] = drift
    assert drifts[10.0] == pytest.approx(drifts[5.0], rel=DT_NEAR_THRESHOLD), drifts


def test_daa2x2_six_x_step_drift_keeps_its_sign_and_size_over_friction_draws(daa: Rig) -> None:
    """The −y drift is the mechanism's (MPMs on their y− walls, the turning plate), not one friction table's.

    Eight seeded draws of each MPM's friction (10 % spread), six +x steps at 3 A: every draw
    drifts towards −y, and the mean over the draws of drift / travel is 1.8 % within the same
    10 % (its standard error over eight draws is ~5 % of it).
    """
    ratios = []
    for seed in DRAWS:
        _, _, motion = play_on_plant(_with_spread(daa, DRAW_SPREAD), step_seq("x", 3.0, repeat=6), seed=seed)
        travel, drift = np.array(motion["displacement_um"], dtype=np.float64)
        assert drift < 0, (seed, travel, drift)
        ratios.append(-drift / travel)
    assert np.mean(ratios) == pytest.approx(0.018, rel=DT_NEAR_THRESHOLD), ratios


# ---- block independence ---------------------------------------------------------------------


def test_conveyor8_long_run_is_the_same_in_one_block_and_in_10_ms_blocks(
    conveyor: Rig, long_run: tuple[ArrayPlant, CompiledSequence, F64]
) -> None:
    """The plant's result does not depend on how the card's samples are cut into blocks.

    The long run (72 s, 7.2 M samples a channel) played in one block and in 10 ms blocks; the
    streamed run of the module's fixture is a third cut. The state carried between blocks is
    the whole state, so the cuts may differ by round-off at most; this run amplifies round-off
    (on the kernel before this one, one expression rounded differently moved its per-step values
    by up to 10.7 µm near the stop and its range by 0.023 µm), so the final positions must agree
    to 0.1 µm: 4× that amplified round-off, 1 % of a camera pixel, 0.3 % of a step. Measured:
    equal to the bit.
    """
    _, compiled, _ = long_run
    volts = compiled.volts()
    rate = compiled.sample_rate_hz
    whole = ArrayPlant(conveyor)
    whole.on_played(0.0, rate, compiled.channels, volts)
    blocks = ArrayPlant(conveyor)
    n = round(rate * 0.010)
    for a in range(0, volts.shape[1], n):
        blocks.on_played(a / rate, rate, compiled.channels, volts[:, a : a + n])
    del volts
    streamed = long_run[0].plate_position_um()
    for plant in (whole, blocks):
        assert np.allclose(plant.plate_position_um(), streamed, rtol=0.0, atol=0.1), (
            plant.plate_position_um(),
            streamed,
        )
    assert whole.plate_position_um()[0] > 5000.0  # the run did go to the edge
