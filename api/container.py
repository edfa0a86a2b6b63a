"""What one running service holds, built once at startup from the settings.

Why a container: handlers must not reach a hardware singleton; they get the scheduler, the
tokens and the event bus through :mod:`api.dependencies`, which read them from here, and
tests can swap them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from api.settings import ServiceSettings
from daqctl.backends import build_controller
from daqctl.rig import load_rig
from daqctl.sequences import parse_sequence
from daqctl.service.auth import TokenAuth, load_or_create_token
from daqctl.service.events import EventBus
from daqctl.service.journal import JOURNAL_FILE as JOURNAL_FILE  # the CLI's --state-dir reads it from here
from daqctl.service.journal import Journal
from daqctl.service.retention import RetentionPolicy, RetentionTask
from daqctl.service.scheduler import Scheduler, SchedulerLimits
from daqctl.service.trajectories import TrajectoryService

log = logging.getLogger("daqctl.api")

TOKEN_FILE = "api-token"


@dataclass
class Container:
    """The service's parts."""

    settings: ServiceSettings
    scheduler: Scheduler
    auth: TokenAuth
    bus: EventBus
    trajectories: TrajectoryService
    retention: RetentionTask | None = None

    def begin_shutdown(self) -> None:
        """SIGTERM: abort the running job (outputs to 0 V) and end the event streams so uvicorn can stop."""
        self.scheduler.begin_shutdown()
        self.bus.close()

    async def close(self) -> None:
        """Stop the journal's pruning, then the scheduler (outputs at 0 V, journal marked clean)."""
        if self.retention is not None:
            await self.retention.stop()
        await self.scheduler.stop()


def build_auth(settings: ServiceSettings) -> TokenAuth:
    """The configured tokens; with none configured, an operator token generated into the state directory."""
    triples = settings.token_triples()
    if not triples:
        path = settings.state_dir / TOKEN_FILE
        triples = [("generated", "operator", load_or_create_token(path))]
        log.warning(
            "no API token configured: using the generated operator token in %s",
            path,
            extra={"event": "auth.generated_token", "path": str(path)},
        )
    return TokenAuth(triples)


async def open_container(settings: ServiceSettings) -> Container:
    """Load the rig, build the controller with the backend factory, recover the journal, start the scheduler."""
    rig = load_rig(settings.rig_path)
    settings.state_dir.mkdir(parents=True, exist_ok=True)
    journal = Journal(settings.state_dir / JOURNAL_FILE)
    # The journal keeps the device-server owner id the service used, so after a crash it
    # reclaims its own sessions (and zeros through them) rather than finding the card "in use".
    controller = build_controller(
        rig,
        settings.backend,
        link=settings.grpc_link(),
        speed=settings.sim_speed,
        program="daqctl serve",
        take_over=settings.grpc_take_over,
        owner_journal=journal,
    )
    # Event ids go on from where the last run left them (a Last-Event-ID from before a restart
    # still means "everything after it").
    bus = EventBus(first_id=journal.event_ids_reserved() + 1, reserve=journal.reserve_event_ids)
    trajectories = TrajectoryService.for_rig(
        controller,
        settings.rig_path,
        step_table=settings.step_table,
        position_timeout_s=settings.position_timeout_s,
        posted=settings.positions == "posted",
    )
    scheduler = Scheduler(
        controller,
        journal,
        bus,
        backend=settings.backend,
        # A real card keeps its own state file: every e-stop latch is written there too.
        card_state=controller.card,
        limits=SchedulerLimits(
            max_queue=settings.max_queue,
            max_sequence_s=settings.max_sequence_s,
            max_segments=settings.max_segments,
            cancel_wait_s=settings.cancel_wait_s,
            estop_zero_wait_s=settings.estop_zero_wait_s,
        ),
        trajectories=trajectories,
    )
    auth = build_auth(settings)
    # On the simulator, play 10 ms of 0 A once so its physics is compiled before the first job.
    warm_up = (
        parse_sequence({"name": "warm-up", "items": [{"type": "wait", "ms": 10}]})
        if settings.backend == "sim"
        else None
    )
    await scheduler.start(warm_up=warm_up)
    log.info(
        "service ready",
        extra={
            "event": "service.ready",
            "rig": rig.name,
            "backend": settings.backend,
            "state_dir": str(settings.state_dir),
            "sim_speed": settings.sim_speed,
        },
    )
    trajectories.warm_up()
    # Finished jobs beyond the configured age or count leave the journal on a schedule, on a
    # thread and a connection of their own, in short transactions (daqctl.service.retention).
    retention = RetentionTask(
        journal.path,
        RetentionPolicy(keep_days=settings.journal_keep_days, keep_jobs=settings.journal_keep_jobs),
        every_s=settings.journal_prune_every_s,
    )
    retention.start()
    return Container(
        settings=settings, scheduler=scheduler, auth=auth, bus=bus, trajectories=trajectories, retention=retention
    )
