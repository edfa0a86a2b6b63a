"""One rig, one e-stop, over HTTP: the service driving daa-4x4's four simulated cards as one card set.

The server runs in this process under real uvicorn on 127.0.0.1; the e-stop comes while a job
plays on all four cards, and one card's zero is made to fail as a card that stopped answering would.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
import pytest

from daqctl.sim_backend.simcards import SimCard
from tests.conftest import ROOT
from tests.integration.conftest import InProcessServer, wait_until

Start = Callable[..., InProcessServer]
RIG_4X4 = ROOT / "deploy" / "rigs" / "daa-4x4.toml"
DEVICES = ["Dev1", "Dev2", "Dev3", "Dev4"]


def four_card_job(repeat: int) -> dict[str, Any]:
    """A pulse on one coil of every card (A1 on Dev1 … A13 on Dev4), then a pause, ``repeat`` times."""
    items: list[dict[str, Any]] = []
    for _ in range(repeat):
        items.append({"type": "pulse", "coils": ["A1.x", "A5.x", "A9.x", "A13.x"], "current_a": 1.0, "width_ms": 90})
        items.append({"type": "wait", "ms": 200})  # duty 31 %: under the 60 % of 1 s
    return {"name": "four cards", "pulse_ms": 20, "items": items}


def every_card_driven(h: httpx.Client, job_id: str) -> bool:
    st = h.get("/api/v1/status").json()
    if st["running_job"] != job_id:
        return False
    levels = st["outputs_v"]
    return all(any(levels[f"{dev}/ao{ch}"] != 0.0 for ch in range(8)) for dev in DEVICES)


@pytest.mark.timeout(120)
def test_an_estop_during_a_four_card_job_zeroes_every_card_and_says_zero_only_when_all_are(
    inprocess_server: Start,
) -> None:
    srv = inprocess_server(sim_speed=1.0, rig=RIG_4X4)
    cards = srv.cards
    assert [c.device for c in cards if isinstance(c, SimCard)] == DEVICES
    with srv.http() as h:
        st = h.get("/api/v1/status").json()
        assert [(c["device"], c["role"]) for c in st["cards"]] == list(
            zip(DEVICES, ["master", "slave", "slave", "slave"], strict=True)
        )

        # 1. every card takes 0 V: the answer and /status say zero, for the rig and for each card
        job = h.post("/api/v1/jobs", json={"sequence": four_card_job(10)}).json()["id"]
        wait_until(lambda: every_card_driven(h, job), 20, "the job to play on every card")
        r = h.post("/api/v1/estop", json={"reason": "door open"})
        assert r.status_code == 200, r.text
        answer = r.json()
        assert answer["outputs"] == "zero" and answer["zero_error"] is None
        st = h.get("/api/v1/status").json()
        assert st["estop_latched"] and st["outputs"] == "zero"
        assert [c["outputs"] for c in st["cards"]] == ["zero"] * 4
        assert all(v == 0.0 for v in st["outputs_v"].values()) and len(st["outputs_v"]) == 32
        assert all(card.all_zero() for card in cards)
        wait_until(lambda: h.get(f"/api/v1/jobs/{job}").json()["state"] == "failed", 10, "the job to end")
        ok = h.post("/api/v1/estop/reset")
        assert ok.status_code == 200, ok.text

        # 2. Dev3's zero fails: the outputs are unknown, naming Dev3; the other three are at 0 V
        job = h.post("/api/v1/jobs", json={"sequence": four_card_job(10)}).json()["id"]
        wait_until(lambda: every_card_driven(h, job), 20, "the job to play on every card")
        cards[2].fail_zeros(True)
        answer = h.post("/api/v1/estop", json={"reason": "converter smoking"}).json()
        assert answer["latched"] is True and answer["outputs"] == "unknown"
        assert "Dev3" in answer["zero_error"] and "Dev1" not in answer["zero_error"]
        st = h.get("/api/v1/status").json()
        assert st["estop_latched"] and st["outputs"] == "unknown"
        assert {c["device"]: c["outputs"] for c in st["cards"]} == {
            "Dev1": "zero",
            "Dev2": "zero",
            "Dev3": "unknown",
            "Dev4": "zero",
        }
        assert [card.all_zero() for card in cards] == [True, True, False, True]  # Dev3 holds its pulse
        refused = h.post("/api/v1/estop/reset")
        assert refused.status_code == 409 and refused.json()["error"]["code"] == "estop.outputs_unknown"

        cards[2].fail_zeros(False)
        ok = h.post("/api/v1/estop/reset")
        assert ok.status_code == 200, ok.text
        assert ok.json()["outputs"] == "zero" and all(card.all_zero() for card in cards)
