"""Errors of the service layer, under the one daqctl root so the API translates them in one place."""

from __future__ import annotations

from daqctl.errors import DaqctlError, SequenceError


class ServiceError(DaqctlError):
    """Root of the errors the service itself raises (not the controller's)."""


class Unauthenticated(ServiceError):
    """No bearer token, or one that matches no configured token."""


class Forbidden(ServiceError):
    """The token is valid but its role may not do this."""


class JobNotFound(ServiceError):
    """No job has this id."""


class JobNotCancellable(ServiceError):
    """The job has already finished; there is nothing to cancel."""


class IdempotencyConflict(ServiceError):
    """The Idempotency-Key was used before with a different body."""


class QueueFull(ServiceError):
    """The queue holds as many jobs as the service is configured to keep waiting."""


class NotReady(ServiceError):
    """The service is starting or stopping; nothing is accepted for the hardware."""


class SequenceTooLarge(SequenceError):
    """The sequence is longer (or has more segments) than this service accepts.

    Checked on the document before compiling, so a hostile or mistyped repeat count
    cannot keep the compiler or the interlock scan busy for minutes.
    """


class BodyTooLarge(ServiceError):
    """The request body is larger than ``max_body_bytes``."""


class RequestInvalid(SequenceError):
    """A request body that reads as JSON but breaks the schema (422), every problem located."""


class TooManyChecks(ServiceError):
    """The principal already has as many validations or submissions in flight as it may (429)."""


class BadHeader(ServiceError):
    """A request header that does not read one way only (400), e.g. a ``Last-Event-ID`` that is no event id."""


class UnsupportedMediaType(ServiceError):
    """A request body that is not ``application/json`` (415)."""
