"""Named factories: the one place that chooses a backend.

``build_simulator`` gives the simulated DAQ (with the physics of the array and
plate attached when the rig describes it); ``build_nidaqmx`` gives the NI
driver, local or over NI's gRPC device server. Nothing else in daqctl imports a
concrete backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

from daqctl.control import PlateReporter, RigController
from daqctl.drivers.card_state import CardState
from daqctl.drivers.nidaqmx import GrpcLink
from daqctl.drivers.ownership import OwnerJournal
from daqctl.errors import ConfigError
from daqctl.rig import Rig

Backend = Literal["sim", "nidaqmx"]


def _plate_reporter(
    plant: Any, t0_of: Callable[[float], float | None], *, release: Callable[[float], None] | None = None
) -> PlateReporter:
    """Report a run's plate motion from ``plant``; ``t0_of`` maps the driver's start time to the plant's clock.

    ``release``: called with the device time the run was to end once its report is made (the
    in-process plant's :meth:`~daqctl.sim_backend.physics.ArrayPlant.forget_before`), so that a
    service playing jobs for weeks keeps one run's history, not every run's.
    """
    from daqctl.sim_backend.physics import plate_motion

    def reporter(compiled: Any, start_s: float) -> dict[str, Any]:
        t0 = t0_of(start_s)
        motion: dict[str, Any] = plate_motion(plant, compiled, t0_s=t0)
        if release is not None and t0 is not None:
            release(t0 + compiled.samples_per_channel / compiled.sample_rate_hz)
        return motion

    return reporter


def build_simulator(
    rig: Rig, *, speed: float = math.inf, physics: bool = True, record: bool = False, seed: int | None = None
) -> RigController:
    """A controller on the simulated PCI-6733 (or, for a rig of several, a card set of simulated PCI-6733 on one
    simulated RTSI cable), and the rig's physics if it has any.

    Args:
        rig: The setup.
        speed: ``inf`` for virtual time (tests, CLI); 1.0 plays in real time (the service).
        physics: Attach the simulated actuator array and plate (when ``rig.physics`` is set).
        record: Keep every played sample in memory (tests, plots).
        seed: Noise seed of the simulated camera (default: the rig's).
    """
    from daqctl.sim_backend.physics import attach_plant
    from daqctl.sim_backend.simdaq import SimDaq, simulated_capabilities

    if rig.daq.several_cards:
        return _simulated_card_set(rig, speed=speed, physics=physics, record=record, seed=seed)
    # As many channels as the rig names: the simulated card is not bound to one real card's eight.
    daq = SimDaq(simulated_capabilities(rig.daq), speed=speed, record=record)
    plant = attach_plant(daq, rig, seed=seed) if physics else None
    # The plant listens to this very card: the driver's start time is the plant's.
    reporter = (
        _plate_reporter(plant, lambda start_s: start_s, release=plant.forget_before) if plant is not None else None
    )
    return RigController(rig, daq, plant=plant, plate_reporter=reporter, speed=speed if math.isfinite(speed) else 1e9)


def _simulated_card_set(rig: Rig, *, speed: float, physics: bool, record: bool, seed: int | None) -> RigController:
    """A :class:`~daqctl.drivers.card_set.CardSet` of one simulated card per ``[[daq.cards]]``, on one RTSI cable.

    The plant listens to the cable, which hands it every card's rows of the same samples
    together; its clock is the master's, the set's own.
    """
    from daqctl.drivers.card_set import CardSet
    from daqctl.sim_backend.physics import ArrayPlant
    from daqctl.sim_backend.simcards import RtsiBus, SimCard
    from daqctl.sim_backend.simdaq import pci6733_capabilities

    bus = RtsiBus()
    card = pci6733_capabilities(rig.daq)
    cards = CardSet(rig.daq, lambda role: SimCard(role, bus, card, speed=speed, record=record))
    plant = ArrayPlant(rig, seed=seed) if physics and rig.physics is not None else None
    reporter = None
    if plant is not None:
        bus.add_listener(plant.on_played)
        reporter = _plate_reporter(plant, lambda start_s: start_s, release=plant.forget_before)
    return RigController(rig, cards, plant=plant, plate_reporter=reporter, speed=speed if math.isfinite(speed) else 1e9)


def build_nidaqmx(
    rig: Rig,
    *,
    grpc: str | None = None,
    link: GrpcLink | None = None,
    program: str = "daqctl",
    take_over: bool = False,
    owner_journal: OwnerJournal | None = None,
    watchdog: str | None = None,
) -> RigController:
    """A controller on a real PCI-6733 through nidaqmx (local C library, or an NI gRPC device server).

    Guarded by a dead-man watchdog (:mod:`daqctl.watchdog`): the controller refuses to play
    without a live one.

    Args:
        rig: The setup.
        grpc: ``host:port`` of the device server (a plain link); see ``link``.
        link: The gRPC link in full (TLS files, deadlines); overrides ``grpc``.
        program: Who drives the card, for its owner record (``daqctl run``, ``daqctl serve``).
        take_over: Take the card from an owner that cannot be proven gone (logged).
        owner_journal: Where the service keeps the owner id it used, to reclaim its own sessions after a crash.
        watchdog: ``spawn`` (a child process), or a standalone watchdog's ``host:port``; default
            ``$DAQCTL_WATCHDOG``, else ``spawn``.
    """
    try:
        from daqctl.drivers.nidaqmx import NidaqmxDriver, nidaqmx_cards
    except ImportError as e:
        raise ConfigError(f"the nidaqmx backend is not available: {e}", code="config.backend") from None
    if link is None and grpc is not None:
        link = GrpcLink(grpc)
    driver: Any
    if rig.daq.several_cards:
        # One NI driver per card (each judged on its own channels first), played as one by the card
        # set: slaves armed first, the master last; every card's lock taken together.
        from daqctl.drivers.card_set import CardSet

        drivers = nidaqmx_cards(
            rig.daq, link=link, program=program, rig_name=rig.name, take_over=take_over, owner_journal=owner_journal
        )
        driver = CardSet(rig.daq, lambda role: drivers[role.device])
        device_key = drivers[rig.daq.master_device].device_key  # the rig's coils' state beside the master's lock
    else:
        driver = NidaqmxDriver(
            rig.daq, link=link, program=program, rig_name=rig.name, take_over=take_over, owner_journal=owner_journal
        )
        device_key = driver.device_key
    plant = None
    reporter = None
    if link is not None and rig.physics is not None:
        # A simulated device server also answers for its plant; a real one does not (None).
        from daqctl.sim_backend.plant_service import RemotePlant

        channel, _ = link.open_channel()
        plant = RemotePlant.connect(channel, where=link.address)
        if plant is None:
            channel.close()
        else:
            remote = plant  # the server's clock: its own record of when the generation started
            reporter = _plate_reporter(remote, lambda _start_s: remote.generation_start_s, release=remote.forget_before)
    # The card's own state (heat, e-stop latch, corners) beside its lock: one file per card, whatever the link.
    controller = RigController(rig, driver, plant=plant, plate_reporter=reporter, card=CardState(device_key))
    from daqctl.watchdog.guard import start_watchdog

    # Started now, while the driver opens: it imports nidaqmx in parallel, and is armed after the open.
    controller.attach_watchdog(start_watchdog(watchdog))
    return controller


def build_controller(
    rig: Rig,
    backend: Backend,
    *,
    grpc: str | None = None,
    link: GrpcLink | None = None,
    speed: float = math.inf,
    record: bool = False,
    program: str = "daqctl",
    take_over: bool = False,
    owner_journal: OwnerJournal | None = None,
) -> RigController:
    """Pick a backend by name (CLI ``--backend``, service config)."""
    if backend == "sim":
        return build_simulator(rig, speed=speed, record=record)
    if backend == "nidaqmx":
        return build_nidaqmx(
            rig, grpc=grpc, link=link, program=program, take_over=take_over, owner_journal=owner_journal
        )
    raise ConfigError(f"unknown backend {backend!r} (sim | nidaqmx)", code="config.backend")
