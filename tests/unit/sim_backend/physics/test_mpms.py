"""The MPMs' and the camera's seeded draws (``_mpms.py``, ``_plate.py``): one stream each, independent of the others."""

from __future__ import annotations

import numpy as np

from daqctl.rig.config import Rig
from daqctl.sim_backend.physics import ArrayPlant


def _with(rig: Rig, *, spread: float, yaw: bool) -> Rig:
    ph = rig.physics
    assert ph is not None
    ph = ph.model_copy(
        update={
            "friction": ph.friction.model_copy(update={"spread": spread}),
            "yaw": ph.yaw.model_copy(update={"enabled": yaw, "face_error_mrad": 4.0}),
            "plate": ph.plate.model_copy(update={"rotation": not yaw}),
        }
    )
    return rig.model_copy(update={"physics": ph})


def _mpm_record(rig: Rig, seed: int = 7) -> np.ndarray:
    plant = ArrayPlant(rig, seed=seed)
    plant.on_played(0.0, 100_000.0, ("ao0",), np.zeros((1, 0)))
    return plant.records.mpms


def test_switching_yaw_on_leaves_the_friction_draws_as_they_were(rig_2x2: Rig) -> None:
    without, with_yaw = (
        _mpm_record(_with(rig_2x2, spread=0.3, yaw=False)),
        _mpm_record(_with(rig_2x2, spread=0.3, yaw=True)),
    )
    assert np.array_equal(without["mu_s"], with_yaw["mu_s"]) and np.array_equal(without["mu_k"], with_yaw["mu_k"])
    assert np.ptp(without["mu_s"][:, 0]) > 0  # the spread drew a different glass contact for each MPM
    assert not without["face_error"].any() and np.abs(with_yaw["face_error"]).max() > 0


def test_the_camera_noise_is_its_own_stream(rig_2x2: Rig) -> None:
    readings = [
        ArrayPlant(_with(rig_2x2, spread=s, yaw=y), seed=7).camera_position_um()
        for s, y in ((0.0, False), (0.3, False), (0.3, True))
    ]
    assert readings[0] == readings[1] == readings[2]
    assert readings[0] != (0.0, 0.0)  # the plate has not moved: the reading is the noise (0.3 µm)
