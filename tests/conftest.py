"""Shared fixtures: the shipped rigs, a series-wired rig of our own, a simulated controller; a step document."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from daqctl.backends import build_simulator
from daqctl.control.controller import RigController
from daqctl.rig.config import Rig, load_rig, load_rig_text

ROOT = Path(__file__).resolve().parents[1]
RIGS = ROOT / "deploy" / "rigs"

#: Two actuators whose x coils are wired in series on ao0 (and y coils in series on ao1, one
#: of them reversed), fed by a 0.5 A/V converter: what a lab with fewer converters builds.
SERIES_RIG = """
name = "series-2"
[daq]
channels = ["ao0", "ao1"]
[[converters]]
channel = "ao0"
gain_a_per_v = 0.5
[[converters]]
channel = "ao1"
gain_a_per_v = 1.0
offset_a = 0.002
[array]
pitch_mm = 9.9
[[array.actuators]]
id = "A1"
position_mm = [0.0, 0.0]
[[array.actuators]]
id = "A2"
position_mm = [9.9, 0.0]
[[coils]]
name = "A1.x"
channel = "ao0"
[[coils]]
name = "A2.x"
channel = "ao0"
[[coils]]
name = "A1.y"
channel = "ao1"
[[coils]]
name = "A2.y"
channel = "ao1"
sign = -1
"""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Files with a slow test first (their tests kept together, in their order), the rest as collected.

    Why: ``make test`` hands whole files to its test processes in collection order; a file of
    minutes (the kill tests) handed out last runs alone while the other processes idle.
    """
    slow_files = {item.path for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: each file's order kept


@pytest.fixture(scope="session", autouse=True)
def private_lock_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Card lock files (daqctl.drivers.ownership) of this test run only, never the machine's own."""
    old = os.environ.get("DAQCTL_LOCK_DIR")
    os.environ["DAQCTL_LOCK_DIR"] = str(tmp_path_factory.mktemp("card-locks"))
    yield
    if old is None:
        del os.environ["DAQCTL_LOCK_DIR"]
    else:
        os.environ["DAQCTL_LOCK_DIR"] = old


@pytest.fixture(autouse=True)
def card_state_per_test(private_lock_dir: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Each test its own lock directory, so its own cards' state files (heat, latch, corners).

    Every simulated device server calls its card ``Dev1`` on 127.0.0.1: as one machine's card,
    the heat a test leaves would otherwise be the next test's starting state.
    """
    old = os.environ["DAQCTL_LOCK_DIR"]
    os.environ["DAQCTL_LOCK_DIR"] = str(tmp_path_factory.mktemp("card-locks"))
    yield
    os.environ["DAQCTL_LOCK_DIR"] = old


@pytest.fixture(scope="session", autouse=True)
def compiled_once(private_lock_dir: None) -> None:
    """Compile every numba kernel once (physics, interlock scan, A*) before any test starts a server.

    Numba keeps what it compiles in an on-disk cache beside the sources; every ``daqctl serve``
    or ``sim-grpc-server`` a test starts is a new process that loads it from there. On a fresh
    checkout the first such process would otherwise compile the kernels itself, inside its
    start-up deadline: tens of seconds on a loaded 2-core machine. Warm, this costs ~1 s.
    """
    from daqctl.planner import Planner, Trajectory, plate_start_um
    from daqctl.planner.table import resolve_step_table
    from daqctl.sequences.document import parse_sequence

    warm_up = parse_sequence({"name": "warm-up", "items": [{"type": "wait", "ms": 10}]})
    for name in ("daa-2x2", "conveyor-8"):
        path = RIGS / f"{name}.toml"
        rig = load_rig(path)
        with build_simulator(rig) as controller:
            controller.run(warm_up)
        if name == "daa-2x2":
            start = plate_start_um(rig)
            planner = Planner(resolve_step_table(rig, path), rig)
            planner.plan(Trajectory(start_um=start, targets_um=[start], safety_margin_um=0.0))


@pytest.fixture(scope="session")
def rig_2x2() -> Rig:
    return load_rig(RIGS / "daa-2x2.toml")


@pytest.fixture(scope="session")
def rig_8() -> Rig:
    return load_rig(RIGS / "conveyor-8.toml")


@pytest.fixture(scope="session")
def rig_4x4() -> Rig:
    return load_rig(RIGS / "daa-4x4.toml")


@pytest.fixture(scope="session")
def rig_series() -> Rig:
    return load_rig_text(SERIES_RIG, "series-2")


@pytest.fixture
def sim(rig_2x2: Rig) -> Iterator[RigController]:
    """A controller on the simulated card (virtual time, recording, no physics: hermetic and fast)."""
    c = build_simulator(rig_2x2, physics=False, record=True)
    c.open()
    yield c
    c.close()


@pytest.fixture(scope="module")
def empty_forcemap_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Point the force-map cache at a new empty directory for one module (build them as CI does)."""
    old = os.environ.get("DAQCTL_CACHE_DIR")
    os.environ["DAQCTL_CACHE_DIR"] = str(tmp_path_factory.mktemp("forcemaps"))
    yield
    if old is None:
        del os.environ["DAQCTL_CACHE_DIR"]
    else:
        os.environ["DAQCTL_CACHE_DIR"] = old


def step_seq(
    axis: str, driving_a: float, holding_a: float = 0.0, *, repeat: int = 1, return_a: float = 7.0, direction: str = "+"
) -> dict[str, Any]:
    """A sequence document of ``repeat`` displacement steps (driving + holding, then the returns)."""
    return {
        "pulse_ms": 20,
        "items": [
            {
                "type": "step",
                "axis": axis,
                "direction": direction,
                "driving_a": driving_a,
                "holding_a": holding_a,
                "return_a": return_a,
                "repeat": repeat,
            }
        ],
    }


def descendants(pid: int) -> list[int]:
    """Linux: every process below ``pid`` (a service's check workers, their resource tracker, its watchdog)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children", encoding="ascii") as f:
                kids = [int(k) for k in f.read().split()]
        except OSError:
            continue
        for kid in kids:
            out += [kid, *descendants(kid)]
    return out


def wait_until(cond: Callable[[], object], timeout_s: float, poll_s: float = 0.02) -> bool:
    """Whether ``cond()`` became true within ``timeout_s`` (polled; bounded); its last answer if not."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return bool(cond())
