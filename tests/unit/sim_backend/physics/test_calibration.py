"""The calibration's claims (``tools/calibrate.py``, ``docs/calibration/report.md``).

daa-2x2's friction is fitted to [DAA2x2] Fig. 9's eight printed points; the [Conveyor8] device is
predicted from its own rig file and never fitted. These tests pin what the report says: that the
rig files carry the fitted table, that a refit kept each of the four RMSEs (x, y; without, with
1 A holding) no worse, that the fit cannot hand back a table worse than its start, and the
[Conveyor8] prediction's agreement with the paper, each tolerance argued where it stands.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from daqctl.rig import FrictionConfig, Rig, load_rig
from tools import calibrate  # the repository root is on sys.path (pytest's pythonpath)

ROOT = Path(__file__).resolve().parents[4]
RIGS = ROOT / "deploy" / "rigs"
REPORT = ROOT / "docs" / "calibration"

#: The four RMSEs (µm) the report gave before the refit on today's kernel (old kernel, printed to 0.1 µm).
BEFORE_REFIT_UM = {("x", 0.0): 19.9, ("y", 0.0): 18.8, ("x", 1.0): 4.0, ("y", 1.0): 9.7}
#: Half the last digit those were printed with: a value that printed the same is no worse.
PRINTED_HALF_DIGIT_UM = 0.05


@pytest.fixture(scope="module")
def daa() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


@pytest.fixture(scope="module")
def conveyor8() -> calibrate.Conveyor8Prediction:
    return calibrate.predict_conveyor8(load_rig(RIGS / "conveyor-8.toml"))


def _friction(rig: Rig) -> FrictionConfig:
    assert rig.physics is not None
    return rig.physics.friction


def test_the_rig_files_carry_the_reported_fitted_table(daa: Rig) -> None:
    """fitted.toml is the report's table; daa-2x2 and daa-4x4 (the same EDAs) both use it."""
    fitted = tomllib.loads((REPORT / "fitted.toml").read_text(encoding="utf-8"))["physics"]["friction"]
    fr = _friction(daa)
    assert fr.model == fitted["model"]
    for contact in ("plate", "glass", "wall"):
        c = getattr(fr, contact)
        assert (c.mu_s, c.mu_k) == (fitted[contact]["mu_s"], fitted[contact]["mu_k"]), contact
    assert fr.stribeck.v0_mm_s == fitted["stribeck"]["v0_mm_s"]
    assert fr.stribeck.zeta_s_per_mm == fitted["stribeck"]["zeta_s_per_mm"]
    assert _friction(load_rig(RIGS / "daa-4x4.toml")) == fr


def _reported_group_rmse() -> dict[tuple[str, float], float]:
    """The RMSE table of report.md: (axis, holding A) → µm."""
    text = (REPORT / "report.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| ([xy]) \| ([0-9.]+) \| ([0-9.]+) \| [0-9.]+ \|$", text, re.MULTILINE)
    return {(ax, float(h)): float(v) for ax, h, v in rows}


def test_each_group_rmse_is_no_worse_than_before_the_refit_and_as_reported(daa: Rig) -> None:
    """Simulated now, each of the four RMSEs is no worse than the report gave before the refit.

    The comparison allows half the old report's last printed digit (0.05 µm): its values are
    known only to that. The report's own table (printed to 0.01 µm) must match the simulation
    to 0.05 µm: a kernel change at round-off moves these RMSEs by ~10⁻⁴ µm (the one-step x
    displacement moved 5·10⁻⁵ µm with the kernel's rewrite), while 0.05 µm is 1/14 of the rig's
    camera pixel; a larger move means the report is stale (``python tools/calibrate.py --report``)
    or the friction wants a refit.
    """
    now = calibrate.score(daa, _friction(daa))
    reported = _reported_group_rmse()
    assert set(reported) == set(calibrate.GROUPS)
    for g in calibrate.GROUPS:
        assert now.groups_um[g] <= BEFORE_REFIT_UM[g] + PRINTED_HALF_DIGIT_UM, (g, now.groups_um[g])
        assert now.groups_um[g] == pytest.approx(reported[g], abs=0.05), g


def test_the_fit_never_ends_worse_than_its_start(daa: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """From a table away from the fit, a short fit keeps every group no worse and lowers the total.

    Nelder–Mead alone can end above its start (the cost steps where a switching threshold
    crosses a published current); the tool keeps every evaluation and chooses among them.
    """
    monkeypatch.setattr(calibrate, "MAX_EVALUATIONS", 30)
    fr = _friction(daa)
    away = fr.model_copy(update={"plate": fr.plate.model_copy(update={"mu_s": 0.8, "mu_k": 0.8})})
    assert daa.physics is not None
    rig = daa.model_copy(update={"physics": daa.physics.model_copy(update={"friction": away})})
    start = calibrate.score(rig, away)
    kept = calibrate.score(rig, calibrate.fit(rig, starts=2, keep_groups=True))
    assert kept.no_worse_than(start)
    assert kept.total_um <= start.total_um
    best = calibrate.score(rig, calibrate.fit(rig, starts=2, keep_groups=False))
    assert best.total_um <= kept.total_um


def test_conveyor8_predicted_step_falls_with_current(conveyor8: calibrate.Conveyor8Prediction) -> None:
    """[Conveyor8] Fig. 9a: the step falls from 5 to 7 A, and by about as much as measured.

    Each fall between neighbouring currents must exceed three times the two steps' standard
    deviations added (their spread along the 30 sequences), so it is no drift of the run. The
    fall's size, as the ratio step(7 A) / step(5 A), must be at least as close to the measured
    ratio as the paper's own model's is (21.46 / 35.96 against 21.61 / 40.88): the friction is not
    fitted on this device, the ratio is the prediction least tied to its unknown level.
    """
    st = conveyor8.steps_um
    means = [float(st[i].mean()) for i in calibrate.CONVEYOR8_CURRENTS]
    stds = [float(st[i].std()) for i in calibrate.CONVEYOR8_CURRENTS]
    assert all(s.size == calibrate.CONVEYOR8_REPEATS for s in st.values())
    for k in range(len(means) - 1):
        assert means[k] - means[k + 1] > 3 * (stds[k] + stds[k + 1]), (means, stds)
    (m5, p5), (m7, p7) = calibrate.CONVEYOR8_STEPS[5.0], calibrate.CONVEYOR8_STEPS[7.0]
    measured, papers_model = m7 / m5, p7 / p5
    assert abs(means[-1] / means[0] - measured) <= abs(papers_model - measured), means


def test_conveyor8_long_run_stable_zone_and_linear_range(conveyor8: calibrate.Conveyor8Prediction) -> None:
    """[Conveyor8] Fig. 13 at 5 A: the stable zone's mean step and the linear range.

    The zone ends on a whole sequence, so the linear range is resolved to one step: it must be
    within the largest step of the zone of the published 6.14 mm (the rig's plate start was chosen
    for that range; this pins the choice against kernel changes). The zone's mean step must be
    within 13.7 % of the published 37.44 µm: the largest gap the paper allows its own model
    (§5.1, Fig. 9a), for a device whose friction nobody fitted here.
    """
    lr = conveyor8.long
    zone = lr.steps_um[: lr.stable_sequences]
    assert lr.steps_um.size == calibrate.CONVEYOR8_LONG_SEQUENCES
    assert abs(lr.linear_range_mm - calibrate.CONVEYOR8_LINEAR_RANGE_MM) <= float(zone.max()) / 1000
    assert lr.stable_mean_um == pytest.approx(calibrate.CONVEYOR8_STABLE_MEAN_UM, rel=0.137)
    # every step after the zone stays below the cut: the edge drop is a stop, not one low step
    assert float(np.abs(lr.steps_um[lr.stable_sequences :]).max()) < calibrate.EDGE_FRACTION * float(zone.min())


@pytest.mark.xfail(
    strict=True,
    reason=(
        "no transition zone: the simulated plate stops within a few sequences of the stable zone's end "
        "(0.011 mm further, against the paper's 0.74 mm over sequences 164-218); [Conveyor8] §5.4 says "
        "its own model does not reproduce that zone either (boundary effects). docs/calibration/report.md"
    ),
)
def test_conveyor8_transition_zone_carries_the_plate_on(conveyor8: calibrate.Conveyor8Prediction) -> None:
    """[Conveyor8] Fig. 13: past the stable zone the plate still moves 0.74 mm (6.88 − 6.14 mm).

    Half of that is asked: enough to tell a transition zone from a stop.
    """
    lr = conveyor8.long
    after_mm = lr.max_range_mm - lr.linear_range_mm
    assert after_mm > 0.5 * (calibrate.CONVEYOR8_MAX_RANGE_MM - calibrate.CONVEYOR8_LINEAR_RANGE_MM)
