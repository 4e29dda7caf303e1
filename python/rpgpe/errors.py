"""Errors of the rpgpe SDK.

Every error a call to the coordinator returns is raised as an RpgpeError
carrying the gRPC status code (`code`) and the coordinator's message
(`message`); str(error) is "CODE: message", the text the `rpgpe` CLI prints
(e.g. "NOT_FOUND: job 'j-404' not found"). The common codes have their own
subclasses, so that callers can catch exactly what they can act on:

    try:
        client.submit(env="lq", samples=0)
    except rpgpe.InvalidArgumentError as e:
        print(e.message)   # "samples: must be in [1, ...], got 0" (the coordinator's words)

As in the CLI (client/coordinator_client.h), a coordinator that cannot be
reached (UNAVAILABLE, or DEADLINE_EXCEEDED on a call) is an UnavailableError
whose message is "cannot reach coordinator at ADDRESS (CODE: details)"; a
coordinator that answers it cannot serve the call now (its job store cannot
take writes, it is shutting down) is an UnavailableError with its own message,
which starts with SERVER_UNAVAILABLE_PREFIX.
"""

from __future__ import annotations

from typing import Dict, Type

import grpc


class RpgpeError(Exception):
    """An error from the coordinator (or from the SDK's own argument checks).

    Attributes:
        code: the gRPC status code (grpc.StatusCode).
        message: the message alone, without the code.
    """

    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code: grpc.StatusCode = code
        self.message: str = message


class InvalidArgumentError(RpgpeError, ValueError):
    """INVALID_ARGUMENT: a field of the request is out of range; the message names it."""


class NotFoundError(RpgpeError, LookupError):
    """NOT_FOUND: no such job (or environment, or quarantined identity)."""


class FailedPreconditionError(RpgpeError):
    """FAILED_PRECONDITION: e.g. result() of a job that has not succeeded."""


class AlreadyExistsError(RpgpeError):
    """ALREADY_EXISTS."""


class ResourceExhaustedError(RpgpeError):
    """RESOURCE_EXHAUSTED: a limit of the coordinator (jobs, memory, message size)."""


class UnauthenticatedError(RpgpeError):
    """UNAUTHENTICATED: a missing or wrong bearer token."""


class PermissionDeniedError(RpgpeError):
    """PERMISSION_DENIED."""


class UnavailableError(RpgpeError, ConnectionError):
    """UNAVAILABLE: the coordinator cannot be reached (or is shutting down)."""


class CancelledError(RpgpeError):
    """CANCELLED: the call was cancelled."""


_BY_CODE: Dict[grpc.StatusCode, Type[RpgpeError]] = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgumentError,
    grpc.StatusCode.NOT_FOUND: NotFoundError,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPreconditionError,
    grpc.StatusCode.ALREADY_EXISTS: AlreadyExistsError,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhaustedError,
    grpc.StatusCode.UNAUTHENTICATED: UnauthenticatedError,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDeniedError,
    grpc.StatusCode.UNAVAILABLE: UnavailableError,
    grpc.StatusCode.CANCELLED: CancelledError,
}


# The prefix of the coordinator's own UNAVAILABLE messages
# (proto/grpc_status.h: kServerUnavailablePrefix), which tells them from a
# coordinator that cannot be reached.
SERVER_UNAVAILABLE_PREFIX = "the coordinator cannot serve this now: "


def error_for(code: grpc.StatusCode, message: str) -> RpgpeError:
    """The RpgpeError subclass for `code` (RpgpeError itself for the others)."""
    return _BY_CODE.get(code, RpgpeError)(code, message)


def from_rpc_error(error: grpc.RpcError, address: str) -> RpgpeError:
    """Maps a failed call as the CLI does (client/coordinator_client.cc: CallError)."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = (error.details() if hasattr(error, "details") else None) or ""
    if code == grpc.StatusCode.UNAVAILABLE and details.startswith(SERVER_UNAVAILABLE_PREFIX):
        # The coordinator answered that it cannot serve this now (its job
        # store cannot take writes, or it is shutting down): its own words.
        return UnavailableError(code, details)
    if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
        return UnavailableError(
            grpc.StatusCode.UNAVAILABLE,
            f"cannot reach coordinator at {address} ({code.name}: {details})",
        )
    return error_for(code, details)
