"""rpgpe: the Python SDK of the rpgpe policy-search service (docs/python.md).

  * rpgpe.Client: submit, watch and inspect jobs on a coordinator
    (rpgpe/client.py; the values it returns in rpgpe/_jobs.py, submit()'s
    keywords in rpgpe/_spec.py);
  * rpgpe.serve / rpgpe.Worker / rpgpe.Environment / rpgpe.Parameter: a
    rollout worker for environments written in Python (rpgpe/_worker.py),
    imported on first use so that the client does not pay for (or depend
    on) the worker's machinery;
  * rpgpe.train / rpgpe.TrainingRun: a job trained in this process by the C++ trainer,
    its rollouts in a pool of processes (rpgpe/_train.py), imported on first use too;
  * rpgpe.gymnasium_env: the descriptor of a Gymnasium environment (rpgpe/_gymnasium.py);
  * rpgpe.Policy / rpgpe.evaluate: a trained policy from a policy file or a job, run
    anywhere (rpgpe/_policy_file.py; docs/policy-file.md);
  * the errors every call raises (rpgpe/errors.py).
"""

from __future__ import annotations

import os

# gRPC's fork support (on by default in Debian's libgrpc) re-creates gRPC's threads in every
# forked child; a rollout pool forked from a process with live channels (rpgpe.train after a
# Client in a notebook) then hangs. rpgpe's forked processes never use gRPC, so it is turned
# off unless the user chose: read when gRPC initializes, so import rpgpe before opening
# channels of your own (docs/python.md). (Debian's libgrpc 1.51 still stops and restarts its
# event engine's threads around every fork; harmless with glibc's malloc, see below.)
os.environ.setdefault("GRPC_ENABLE_FORK_SUPPORT", "false")


def _guard_forks_under_address_sanitizer() -> None:
    """In a process running AddressSanitizer (the sanitized test suite), loads rpgpe._core now,
    before any gRPC object exists: its import registers a fork handler that must run after
    gRPC's (python/core/fork_guard.h). Elsewhere it does nothing, and the client does not load
    the extension."""
    import ctypes
    import importlib
    try:
        sanitized = hasattr(ctypes.CDLL(None), "__asan_init")
    except OSError:
        return
    if sanitized:
        importlib.import_module("rpgpe._core")


_guard_forks_under_address_sanitizer()

from typing import Any  # noqa: E402

from rpgpe.client import (  # noqa: E402
                          FINAL_STATES, BestIterate, Client, EnvironmentDescriptor,
                          EnvironmentOffer, EnvironmentParameter, History, IterationRecord, Job,
                          JobResult, JobSummary, QuarantineInfo, TlsOptions, WorkerInfo,
                          build_spec)
from rpgpe.errors import (  # noqa: E402
                          AlreadyExistsError, CancelledError, FailedPreconditionError,
                          InvalidArgumentError, NotFoundError, PermissionDeniedError,
                          ResourceExhaustedError, RpgpeError, UnauthenticatedError,
                          UnavailableError)

__version__ = "0.1.0"

# Names served by rpgpe._worker and rpgpe._train, imported when first asked for.
_WORKER_NAMES = ("serve", "Worker", "Environment", "Parameter")
_TRAIN_NAMES = ("train", "TrainingRun")
_GYMNASIUM_NAMES = ("gymnasium_env",)
_POLICY_NAMES = ("Policy", "evaluate")

__all__ = [
    "Client", "TlsOptions", "build_spec", "FINAL_STATES",
    "Job", "JobSummary", "JobResult", "BestIterate", "IterationRecord", "History", "WorkerInfo",
    "QuarantineInfo", "EnvironmentParameter", "EnvironmentDescriptor", "EnvironmentOffer",
    "RpgpeError", "InvalidArgumentError", "NotFoundError", "FailedPreconditionError",
    "AlreadyExistsError", "ResourceExhaustedError", "UnauthenticatedError",
    "PermissionDeniedError", "UnavailableError", "CancelledError",
    *_WORKER_NAMES, *_TRAIN_NAMES, *_GYMNASIUM_NAMES, *_POLICY_NAMES,
]


def __getattr__(name: str) -> Any:
    if name in _WORKER_NAMES:
        from rpgpe import _worker  # the rollout worker (the extension rpgpe._core)

        value = getattr(_worker, name)
        globals()[name] = value
        return value
    if name in _TRAIN_NAMES:
        from rpgpe import _train  # the in-process trainer (the extension rpgpe._core)

        value = getattr(_train, name)
        globals()[name] = value
        return value
    if name in _GYMNASIUM_NAMES:
        from rpgpe import _gymnasium  # imports gymnasium itself only when given an id

        value = getattr(_gymnasium, name)
        globals()[name] = value
        return value
    if name in _POLICY_NAMES:
        from rpgpe import _policy_file  # policy files (the extension rpgpe._core)

        value = getattr(_policy_file, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rpgpe' has no attribute '{name}'")
