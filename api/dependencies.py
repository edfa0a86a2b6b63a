"""FastAPI dependencies and their ``XDep`` aliases (STYLE.md §7): the only way a handler reaches the service."""

from __future__ import annotations

from typing import Annotated

from fastapi import Body, Depends, Request
from fastapi.exceptions import RequestValidationError
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import ValidationError

from api.container import Container
from api.metrics import Metrics
from api.settings import ServiceSettings
from daqctl.jsonio import loads_strict
from daqctl.service.auth import Principal
from daqctl.service.errors import NotReady
from daqctl.service.events import EventBus
from daqctl.service.models import JobRequest, PlanRequest, PositionRequest, SubmitRequest
from daqctl.service.scheduler import Scheduler
from daqctl.service.trajectories import TrajectoryService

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


def get_principal(
    container: ContainerDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> Principal:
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


def get_camera(principal: PrincipalDep) -> Principal:
    """A token that may post positions: the camera role, or an operator."""
    principal.require("camera")
    return principal


CameraDep = Annotated[Principal, Depends(get_camera)]


def get_metrics(request: Request) -> Metrics:
    """The app's metrics registry."""
    metrics: Metrics = request.app.state.metrics
    return metrics


MetricsDep = Annotated[Metrics, Depends(get_metrics)]


async def get_job_request(request: Request, body: Annotated[JobRequest, Body()]) -> JobRequest:
    """The sequence document, validated again in strict mode on the raw JSON.

    Why twice: FastAPI's validation (which also documents the body in the OpenAPI
    schema) is lax — it would take ``"3"`` for 3 A or ``4.0`` repeats. Strict mode
    accepts exactly what the schema says, so input that breaks the schema never
    reaches the scheduler.
    """
    try:
        return JobRequest.model_validate_json(await request.body(), strict=True)
    except ValidationError as e:
        raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in e.errors()]) from None


JobRequestDep = Annotated[JobRequest, Depends(get_job_request)]


async def get_submit_request(request: Request, body: Annotated[SubmitRequest, Body()]) -> SubmitRequest:
    """``POST /jobs``: a sequence or a trajectory document, strictly (as :func:`get_job_request`)."""
    raw = await request.body()
    loads_strict(raw, "request body")  # duplicate keys, NaN/Infinity: refused, located
    try:
        return SubmitRequest.model_validate_json(raw, strict=True)
    except ValidationError as e:
        raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in e.errors()]) from None


SubmitRequestDep = Annotated[SubmitRequest, Depends(get_submit_request)]


def get_trajectories(container: ContainerDep) -> TrajectoryService:
    """Planning and trajectory jobs on this rig (its step table)."""
    return container.trajectories


TrajectoriesDep = Annotated[TrajectoryService, Depends(get_trajectories)]


async def get_plan_request(request: Request, body: Annotated[PlanRequest, Body()]) -> PlanRequest:
    """The trajectory document, validated again in strict mode on the raw JSON (as :func:`get_job_request`)."""
    raw = await request.body()
    loads_strict(raw, "request body")  # duplicate keys, NaN/Infinity: refused, located
    try:
        return PlanRequest.model_validate_json(raw, strict=True)
    except ValidationError as e:
        raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in e.errors()]) from None


PlanRequestDep = Annotated[PlanRequest, Depends(get_plan_request)]


async def get_position_request(request: Request, body: Annotated[PositionRequest, Body()]) -> PositionRequest:
    """``POST /positions``: ``{"position_um": [x, y]}``, strictly."""
    raw = await request.body()
    loads_strict(raw, "request body")
    try:
        return PositionRequest.model_validate_json(raw, strict=True)
    except ValidationError as e:
        raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in e.errors()]) from None


PositionRequestDep = Annotated[PositionRequest, Depends(get_position_request)]
