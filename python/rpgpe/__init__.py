"""rpgpe: the Python SDK of the rpgpe policy-search service (docs/python.md).

  * rpgpe.Client: submit, watch and inspect jobs on a coordinator
    (rpgpe/client.py; the values it returns in rpgpe/_jobs.py, submit()'s
    keywords in rpgpe/_spec.py);
  * rpgpe.serve / rpgpe.Worker / rpgpe.Environment / rpgpe.Parameter: a
    rollout worker for environments written in Python (rpgpe/_worker.py),
    imported on first use so that the client does not pay for (or depend
    on) the worker's machinery;
  * the errors every call raises (rpgpe/errors.py).
"""

from __future__ import annotations

from typing import Any

from rpgpe.client import (FINAL_STATES, Client, EnvironmentDescriptor, EnvironmentOffer,
                          EnvironmentParameter, History, IterationRecord, Job, JobResult,
                          JobSummary, QuarantineInfo, TlsOptions, WorkerInfo, build_spec)
from rpgpe.errors import (AlreadyExistsError, CancelledError, FailedPreconditionError,
                          InvalidArgumentError, NotFoundError, PermissionDeniedError,
                          ResourceExhaustedError, RpgpeError, UnauthenticatedError,
                          UnavailableError)

__version__ = "0.1.0"

# Names served by rpgpe._worker, imported when first asked for.
_WORKER_NAMES = ("serve", "Worker", "Environment", "Parameter")

__all__ = [
    "Client", "TlsOptions", "build_spec", "FINAL_STATES",
    "Job", "JobSummary", "JobResult", "IterationRecord", "History", "WorkerInfo",
    "QuarantineInfo", "EnvironmentParameter", "EnvironmentDescriptor", "EnvironmentOffer",
    "RpgpeError", "InvalidArgumentError", "NotFoundError", "FailedPreconditionError",
    "AlreadyExistsError", "ResourceExhaustedError", "UnauthenticatedError",
    "PermissionDeniedError", "UnavailableError", "CancelledError",
    *_WORKER_NAMES,
]


def __getattr__(name: str) -> Any:
    if name in _WORKER_NAMES:
        from rpgpe import _worker  # the rollout worker (numpy port of the sampler and policies)

        value = getattr(_worker, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rpgpe' has no attribute '{name}'")
