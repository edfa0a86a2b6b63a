"""The simulated array and plate against the published behaviour ([DAA2x2], [Conveyor8]).

Every number comes from playing a compiled sequence on the simulated PCI-6733 with the
plant attached (:func:`~daqctl.sim_backend.physics.run.play_on_plant`), on the rig files
in ``deploy/rigs``. Published values: ``../shared/reference/paper-figures.md``.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from daqctl.drivers.base import Timing
from daqctl.rig.config import Rig, load_rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.physics import ArrayPlant, attach_plant, plate_motion
from daqctl.sim_backend.physics.plant import step_boundaries
from daqctl.sim_backend.physics.run import play_on_plant
from daqctl.sim_backend.simdaq import SimDaq
from tests.conftest import step_seq

RIGS = Path(__file__).resolve().parents[4] / "deploy" / "rigs"


# Every physics module builds its force maps from an empty cache, as a fresh CI machine does.
pytestmark = pytest.mark.usefixtures("empty_forcemap_cache")


@pytest.fixture(scope="module")
def daa() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


@pytest.fixture(scope="module")
def conveyor() -> Rig:
    return load_rig(RIGS / "conveyor-8.toml")


def step_um(rig: Rig, axis: str, driving_a: float, holding_a: float = 0.0) -> float:
    _, _, motion = play_on_plant(rig, step_seq(axis, driving_a, holding_a))
    return float(motion["steps_um"][0][0 if axis == "x" else 1])  # type: ignore[index]


@pytest.mark.slow
def test_2a_steps_match_the_daa2x2_paper_and_y_exceeds_x(daa: Rig) -> None:
    x = step_um(daa, "x", 2.0)
    y = step_um(daa, "y", 2.0)
    assert x == pytest.approx(151.0, rel=0.20)
    assert y == pytest.approx(192.3, rel=0.20)
    assert y > x


@pytest.mark.slow
@pytest.mark.parametrize("axis", ["x", "y"])
def test_step_falls_monotonically_from_2_to_6_a(daa: Rig, axis: str) -> None:
    steps = [step_um(daa, axis, i) for i in (2.0, 2.5, 3.0, 4.0, 5.0, 6.0)]
    assert all(a > b > 0 for a, b in itertools.pairwise(steps)), steps


def _switches(rig: Rig, current_a: float) -> tuple[bool, float]:
    """Whether a driving pulse on x switches the MPMs, and how far the plate moved, µm."""
    seq = {
        "pulse_ms": 20,
        "items": [
            {"type": "pulse", "coils": [f"{a}.x" for a in rig.actuator_ids], "current_a": current_a},
            {"type": "wait", "ms": 20},
        ],
    }
    plant, _, motion = play_on_plant(rig, seq)
    moved = float(np.hypot(*motion["displacement_um"]))  # type: ignore[misc]
    return all(c.startswith("x+") for c in plant.corners().values()), moved


def test_no_switch_below_a_threshold_near_the_published_minimum(daa: Rig) -> None:
    lo, hi = 0.5, 3.0
    assert not _switches(daa, lo)[0] and _switches(daa, hi)[0]
    while hi - lo > 0.02:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _switches(daa, mid)[0] else (mid, hi)
    # [DAA2x2] Fig. 9: 1.5 A is the smallest driving current that moved the MPMs along x
    assert 1.2 <= hi <= 1.8, hi
    switched, moved = _switches(daa, lo - 0.1)
    assert not switched
    assert moved < 0.5  # below a camera pixel (0.694 µm): the plate stays


def test_6a_with_1a_holding_gives_the_fine_x_step(daa: Rig) -> None:
    assert step_um(daa, "x", 6.0, 1.0) == pytest.approx(26.86, rel=0.30)


def _six_x_steps_y_deviation(rig: Rig, holding_a: float, seed: int | None = None, driving_a: float = 3.0) -> float:
    _, _, motion = play_on_plant(rig, step_seq("x", driving_a, holding_a, repeat=6), seed=seed)
    return abs(float(motion["displacement_um"][1]))  # type: ignore[index]


def _tilted(rig: Rig, tilt_y_mrad: float) -> Rig:
    assert rig.physics is not None
    ph = rig.physics
    plate = ph.plate.model_copy(update={"tilt_mrad": (0.0, tilt_y_mrad)})
    return rig.model_copy(update={"physics": ph.model_copy(update={"plate": plate})})


@pytest.mark.xfail(
    strict=True,
    reason=(
        "not reproduced at every current (measured with the 5 mrad tilt, free/held um: 3 A 2.58/0.99, "
        "4 A 1.98/2.38, 6 A 1.17/1.37): an MPM that only translates never leaves its y wall (the FPMs "
        "hold it with 2.02 mN over the whole x stroke), so the plate's y drift (tilt, and the turning "
        "plate's friction) grows with its x travel, which holding lengthens; of 2.5, 3, 3.5, 4 and 6 A "
        "only 3 A shows a reduction (a narrow window, not the wall guidance the paper describes). "
        "docs/physics.md, 'Holding current and straightness'"
    ),
)
def test_holding_current_reduces_y_deviation_of_six_x_steps(daa: Rig) -> None:
    """[DAA2x2] §5.3: six +x steps, y deviation with and without 1 A holding, array tilted 5 mrad.

    The paper does not say which driving current Fig. 13 used; the claim is general (Fig. 10
    shows straighter single steps with holding at every current), so it must hold at each of a
    low, middle and high current, not at one where two drifts happen to cancel.
    """
    tilted = _tilted(daa, 5.0)
    for driving_a in (3.0, 4.0, 6.0):
        free = _six_x_steps_y_deviation(tilted, 0.0, driving_a=driving_a)
        held = _six_x_steps_y_deviation(tilted, 1.0, driving_a=driving_a)
        assert free > 0.1, driving_a
        assert held < free, (driving_a, free, held)


def _with_yaw(rig: Rig, face_error_mrad: float) -> Rig:
    assert rig.physics is not None
    ph = rig.physics
    yaw = ph.yaw.model_copy(update={"enabled": True, "face_error_mrad": face_error_mrad})
    # the experimental yaw assumes a plate that does not turn (the config refuses both together)
    plate = ph.plate.model_copy(update={"rotation": False})
    return rig.model_copy(update={"physics": ph.model_copy(update={"yaw": yaw, "plate": plate})})


def test_yaw_is_off_by_default_and_a_perfect_square_does_not_yaw(daa: Rig) -> None:
    """Experimental MPM yaw: a square MPM (no face-angle error) behaves as the translating one."""
    assert daa.physics is not None and not daa.physics.yaw.enabled
    seq = step_seq("x", 3.0, repeat=2)
    square_rig = _with_yaw(daa, 0.0)
    assert square_rig.physics is not None
    no_yaw = square_rig.physics.model_copy(update={"yaw": daa.physics.yaw})
    _, _, plain = play_on_plant(square_rig.model_copy(update={"physics": no_yaw}), seq)
    plant, _, square = play_on_plant(square_rig, seq)
    for a, b in zip(plain["steps_um"], square["steps_um"], strict=True):  # type: ignore[call-overload]
        assert b[0] == pytest.approx(a[0], rel=0.03)
        assert abs(b[1]) < 0.05
    assert all(c.startswith("x-y-") for c in plant.corners().values())


def test_yaw_with_face_errors_is_deterministic_and_block_independent(daa: Rig) -> None:
    rig = _with_yaw(daa, 4.0)
    compiled = compile_sequence(rig, parse_sequence(step_seq("x", 3.0)))
    volts = compiled.volts()
    whole = ArrayPlant(rig)
    whole.on_played(0.0, compiled.sample_rate_hz, compiled.channels, volts)
    pieces = ArrayPlant(rig)
    edges = [0, 3, 2000, 2001, 5555, volts.shape[1]]
    for a, b in itertools.pairwise(edges):
        pieces.on_played(a / compiled.sample_rate_hz, compiled.sample_rate_hz, compiled.channels, volts[:, a:b])
    assert whole.plate_position_um() == pieces.plate_position_um()
    np.testing.assert_array_equal(whole.mpm_history()["mpm_um"], pieces.mpm_history()["mpm_um"])
    # the corners keep the MPM in its cavity and its yaw stays far below the cavity's ~0.1 rad
    # (centre ~100 µm off its y wall): ~10 mrad at most here
    # (with a face error the centre may pass ±100 µm by up to half a side times that error)
    y = whole.mpm_history()["mpm_um"][:, :, 1]
    assert np.all(y >= -101.0)
    assert np.all(y + 100.0 < 30.0)
    assert whole.plate_position_um()[0] > 10.0


@pytest.mark.slow
def test_with_yaw_holding_reduces_the_mean_y_drift_over_face_error_draws(daa: Rig) -> None:
    """Experimental MPM yaw: 1 A holding reduces the y drift of six +x steps on average (not per draw).

    Twelve seeded draws of the MPMs' face errors, array tilted 5 mrad about x. Measured
    2026-12-12: mean 5.3 µm free, 2.9 µm held; 8 of 12 draws reduced (docs/physics.md, "MPM yaw").
    """
    tilted = _tilted(_with_yaw(daa, 4.0), 5.0)
    free = np.array([_six_x_steps_y_deviation(tilted, 0.0, seed) for seed in range(12)])
    held = np.array([_six_x_steps_y_deviation(tilted, 1.0, seed) for seed in range(12)])
    assert free.mean() > 1.0
    assert held.mean() < free.mean(), (free, held)


@pytest.mark.parametrize(("axis", "driving_a", "holding_a"), [("x", 2.0, 0.0), ("y", 3.0, 0.0), ("x", 6.0, 1.0)])
def test_return_phase_moves_the_plate_less_than_a_tenth_of_the_step(
    daa: Rig, axis: str, driving_a: float, holding_a: float
) -> None:
    plant, compiled, motion = play_on_plant(daa, step_seq(axis, driving_a, holding_a))
    k = 0 if axis == "x" else 1
    seg = next(s for s in compiled.segments() if s.kind == "driving")
    t, x, y = plant.history()
    along = x if k == 0 else y
    end_of_driving = float(np.interp((seg.start + seg.n) / compiled.sample_rate_hz, t, along))
    step = float(motion["steps_um"][0][k])  # type: ignore[index]
    returned = step - end_of_driving
    assert end_of_driving > 10.0
    assert abs(returned) < 0.1 * end_of_driving, (end_of_driving, returned)


def test_uneven_load_gives_a_small_backward_return_displacement(daa: Rig) -> None:
    """[DAA2x2] §5.2: a return step appears with an uneven load and heterogeneous friction."""
    assert daa.physics is not None
    ph = daa.physics
    uneven = daa.model_copy(
        update={
            "physics": ph.model_copy(
                update={
                    "friction": ph.friction.model_copy(update={"spread": 0.3}),
                    "plate": ph.plate.model_copy(update={"start_center_mm": (8.0, 7.0)}),
                }
            )
        }
    )
    plant, compiled, motion = play_on_plant(uneven, step_seq("x", 4.0))
    seg = next(s for s in compiled.segments() if s.kind == "driving")
    t, x, _ = plant.history()
    end_of_driving = float(np.interp((seg.start + seg.n) / compiled.sample_rate_hz, t, x))
    returned = float(motion["steps_um"][0][0]) - end_of_driving  # type: ignore[index]
    assert -0.1 * end_of_driving < returned < -0.1  # backwards, and small


def test_return_current_above_8a_makes_the_mpm_jump(daa: Rig) -> None:
    """[DAA2x2] §5.2: above ~7–9 A the Lorentz z force lifts the returning MPM off the glass.

    With a fast current source: through the rig's 0.5 ms converter lag the MPM has left the
    corner (where the lift is) before the current is that high.
    """
    data = daa.model_dump()
    for conv in data["converters"]:
        conv["lag_ms"] = 0.0
    fast = Rig.model_validate(data)  # (model_copy would keep the cached converter look-ups)

    def min_glass_normal(return_a: float) -> float:
        plant, _, _ = play_on_plant(fast, step_seq("x", 3.0, return_a=return_a))
        return float(np.nanmin(plant.mpm_history()["glass_normal_n"][:, 0]))

    assert min_glass_normal(6.0) > 0.0
    assert min_glass_normal(10.0) == 0.0


@pytest.mark.slow
def test_conveyor8_stops_at_the_array_edge(conveyor: Rig) -> None:
    """[Conveyor8] Fig. 13: a linear zone, then the step falls towards zero near the edge."""
    _, _, motion = play_on_plant(conveyor, step_seq("x", 5.0, return_a=5.0, repeat=400))
    s = np.array(motion["steps_um"])[:, 0]
    assert s.size == 400
    stable = s[:100].mean()
    assert 20.0 < stable < 60.0  # [Conveyor8]: 37.44 µm mean in the stable zone (40.88 µm at 5 A)
    assert abs(s[-100:]).mean() < 0.1 * stable
    total_mm = s.sum() / 1000
    assert 3.0 < total_mm < 12.0  # [Conveyor8]: maximum range 6.88 mm
    # the plate stopped where its mass centre left the supporting MPMs, not before
    first_zero = int(np.argmax(np.abs(s) < 0.05 * stable))
    assert s[:first_zero].sum() / 1000 > 3.0


@pytest.mark.slow
def test_conveyor8_step_falls_from_5_to_7_a_as_in_conveyor8_fig9(conveyor: Rig) -> None:
    steps = []
    for current in (5.0, 6.0, 7.0):
        _, _, motion = play_on_plant(conveyor, step_seq("x", current, return_a=current))
        steps.append(float(motion["steps_um"][0][0]))  # type: ignore[index]
    assert steps[0] == pytest.approx(40.88, rel=0.25)  # measured 40.88 µm, the paper's model 35.96 µm
    assert steps[2] == pytest.approx(21.61, rel=0.30)  # measured 21.61 µm, the paper's model 21.46 µm
    assert steps[0] > steps[1] > steps[2]


def test_the_seed_draws_the_friction_heterogeneity_and_the_camera_noise(daa: Rig) -> None:
    assert daa.physics is not None
    ph = daa.physics
    varied = daa.model_copy(
        update={"physics": ph.model_copy(update={"friction": ph.friction.model_copy(update={"spread": 0.2})})}
    )
    _, _, ma = play_on_plant(varied, step_seq("x", 3.0), seed=1)
    _, _, mb = play_on_plant(varied, step_seq("x", 3.0), seed=2)
    assert ma["steps_um"] != mb["steps_um"]
    plain_a, _, _ = play_on_plant(daa, step_seq("x", 3.0), seed=1)
    plain_b, _, _ = play_on_plant(daa, step_seq("x", 3.0), seed=2)
    assert plain_a.plate_position_um() == plain_b.plate_position_um()  # spread 0: identical EDAs
    reads_a = [plain_a.camera_position_um() for _ in range(5)]
    reads_b = [plain_b.camera_position_um() for _ in range(5)]
    assert reads_a != reads_b  # seeded camera noise (0.3 µm on this rig)


def test_same_sequence_rig_and_seed_are_bit_identical(daa: Rig) -> None:
    seq = step_seq("y", 2.5, 1.0, repeat=2)
    a, _, ma = play_on_plant(daa, seq, seed=7)
    b, _, mb = play_on_plant(daa, seq, seed=7)
    assert ma == mb
    assert ma["final_rotation_mrad"] != 0.0  # the rig's plate turns; the turn is reproduced too
    for key, arr in a.mpm_history().items():
        np.testing.assert_array_equal(arr, b.mpm_history()[key])


def test_chunking_does_not_change_the_result(daa: Rig) -> None:
    compiled = compile_sequence(daa, parse_sequence(step_seq("x", 3.0)))
    volts = compiled.volts()
    whole = ArrayPlant(daa)
    whole.on_played(0.0, compiled.sample_rate_hz, compiled.channels, volts)
    pieces = ArrayPlant(daa)
    edges = [0, 1, 7, 1000, 1001, 4321, volts.shape[1]]
    for a, b in itertools.pairwise(edges):
        pieces.on_played(a / compiled.sample_rate_hz, compiled.sample_rate_hz, compiled.channels, volts[:, a:b])
    assert whole.plate_position_um() == pieces.plate_position_um()
    assert whole.plate_rotation_mrad() == pieces.plate_rotation_mrad() != 0.0
    np.testing.assert_array_equal(whole.history()[1], pieces.history()[1])


def test_camera_quantises_and_its_noise_is_seeded(daa: Rig) -> None:
    plant, _, _ = play_on_plant(daa, step_seq("x", 3.0), seed=3)
    res = daa.physics.camera.resolution_um if daa.physics else 0.0
    cam = plant.camera_position_um()
    for v in cam:
        assert abs(v / res - round(v / res)) < 1e-9
    noise = daa.physics.camera.noise_um if daa.physics else 0.0
    assert abs(cam[0] - plant.plate_position_um()[0]) < 3 * res + 5 * noise
    again, _, _ = play_on_plant(daa, step_seq("x", 3.0), seed=3)
    assert again.camera_position_um() == cam


def test_converter_lag_and_current_limit(daa: Rig) -> None:
    """The coil sees gain·V + offset, clipped to ±10 A, through a first-order lag of lag_ms."""
    plant = ArrayPlant(daa)
    ch = tuple(daa.daq.channels)
    rate = daa.daq.sample_rate_hz
    v = np.zeros((len(ch), int(rate * 0.01)))
    v[ch.index("ao0")] = 10.0  # 10 A asked of A1.x
    plant.on_played(0.0, rate, ch, v)
    h = plant.mpm_history()
    cur = h["coil_a"][:, 0, 0]
    tau_s = daa.converter_by_channel["ao0"].lag_ms * 1e-3
    t = h["t_s"]
    i_tau = int(np.argmin(np.abs(t - tau_s)))
    assert cur[i_tau] == pytest.approx(10.0 * (1 - np.exp(-t[i_tau] / tau_s)), rel=0.05)
    assert cur.max() <= 10.0
    assert cur[-1] == pytest.approx(10.0, abs=1e-6)


def test_plate_motion_reports_each_step_and_the_total(daa: Rig) -> None:
    d = SimDaq(record=False)
    d.open()
    plant = attach_plant(d, daa)
    assert plant is not None
    compiled = compile_sequence(daa, parse_sequence(step_seq("x", 3.0, repeat=3)))
    d.configure(Timing(compiled.channels, compiled.sample_rate_hz, compiled.samples_per_channel, streamed=True))
    d.start()
    for chunk in compiled.chunks():
        d.write(chunk.volts)
    d.wait(timeout_s=compiled.summary.duration_s + 1.0)
    motion = plate_motion(plant, compiled)
    steps = np.array(motion["steps_um"])
    assert steps.shape == (3, 2)
    np.testing.assert_allclose(steps.sum(axis=0), motion["displacement_um"], atol=1e-9)
    np.testing.assert_allclose(motion["final_position_um"], plant.plate_position_um())
    assert all(s[0] > 10 for s in steps)


def test_attach_plant_needs_physics(daa: Rig) -> None:
    bare = daa.model_copy(update={"physics": None})
    assert attach_plant(SimDaq(), bare) is None


@pytest.mark.parametrize("model", ["coulomb", "lugre"])
def test_other_friction_models_also_convey(daa: Rig, model: str) -> None:
    assert daa.physics is not None
    ph = daa.physics
    rig = daa.model_copy(
        update={"physics": ph.model_copy(update={"friction": ph.friction.model_copy(update={"model": model})})}
    )
    plant, _, motion = play_on_plant(rig, step_seq("x", 3.0))
    assert 5.0 < motion["steps_um"][0][0] < 250.0  # type: ignore[index]
    assert all(c.startswith("x-") for c in plant.corners().values())  # the returns brought them back


def test_step_boundaries_are_where_each_steps_first_pulse_begins(daa: Rig) -> None:
    # read off the blocks, repetitions included; here against every segment in time order
    doc = {
        "pulse_ms": 20,
        "settle_ms": 5,
        "items": [
            {"type": "step", "axis": "x", "direction": "+", "driving_a": 3.0, "return_a": 7.0, "repeat": 2},
            {"type": "step", "axis": "x", "direction": "-", "driving_a": 3.0, "return_a": 7.0, "repeat": 2},
            {"type": "home", "corner": "x-y-"},
            {"type": "step", "axis": "y", "direction": "+", "driving_a": 3.0, "return_a": 7.0, "holding_a": 1.0},
            {"type": "wait", "ms": 3},
            {"type": "step", "axis": "y", "direction": "+", "driving_a": 3.0, "return_a": 7.0, "skip_return": True},
        ],
    }
    compiled = compile_sequence(daa, parse_sequence(doc))
    expected: list[int] = []
    pending: int | None = None
    for seg in compiled.segments():
        if seg.kind == "reposition":
            pending = seg.start if pending is None else pending
        elif seg.kind == "driving":
            expected.append(seg.start if pending is None else pending)
            pending = None
        elif seg.kind != "settle":
            pending = None
    kinds = {seg.kind for seg in compiled.segments()}
    assert {"reposition", "settle", "home", "wait"} <= kinds  # every kind the rule looks at
    assert step_boundaries(compiled) == expected and len(expected) == 6
