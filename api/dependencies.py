"""FastAPI dependencies and their ``XDep`` aliases (STYLE.md §7): the only way a handler reaches the service."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.container import Container
from api.metrics import Metrics
from api.settings import ServiceSettings
from daqctl.service.auth import Principal
from daqctl.service.errors import NotReady
from daqctl.service.events import EventBus
from daqctl.service.scheduler import Scheduler

bearer = HTTPBearer(auto_error=False, description="a viewer or operator token")


def get_container(request: Request) -> Container:
    """The running service's parts (503 while starting)."""
    container: Container | None = getattr(request.app.state, "container", None)
    if container is None:
        raise NotReady("the service is starting", code="service.not_ready")
    return container


ContainerDep = Annotated[Container, Depends(get_container)]


def get_settings(container: ContainerDep) -> ServiceSettings:
    """The settings the service was started with."""
    return container.settings


def get_scheduler(container: ContainerDep) -> Scheduler:
    """The scheduler, the one owner of the DAQ."""
    return container.scheduler


def get_bus(container: ContainerDep) -> EventBus:
    """The live event bus."""
    return container.bus


SettingsDep = Annotated[ServiceSettings, Depends(get_settings)]
SchedulerDep = Annotated[Scheduler, Depends(get_scheduler)]
BusDep = Annotated[EventBus, Depends(get_bus)]


def get_principal(container: ContainerDep,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> Principal:
    """Whoever holds a valid token, whatever its role (viewer reads; e-stop needs no more)."""
    return container.auth.authenticate(credentials.credentials if credentials is not None else None)


PrincipalDep = Annotated[Principal, Depends(get_principal)]
#: Reading needs any valid token: viewer is the lowest role.
ViewerDep = PrincipalDep


def get_operator(principal: PrincipalDep) -> Principal:
    """A token with the operator role (submit, cancel, reset)."""
    principal.require("operator")
    return principal


OperatorDep = Annotated[Principal, Depends(get_operator)]


def get_metrics(request: Request) -> Metrics:
    """The app's metrics registry."""
    metrics: Metrics = request.app.state.metrics
    return metrics


MetricsDep = Annotated[Metrics, Depends(get_metrics)]
