"""rpgpe.Client: the coordinator's API from Python (what the `rpgpe` CLI does).

    import rpgpe
    with rpgpe.Client("127.0.0.1:50051") as client:
        job_id = client.submit(env="lq", samples=20, iterations=30, seed=7)
        for record in client.watch(job_id):
            print(record.iteration, record.mean_return)
        history = client.history(job_id)      # numpy arrays, one row per iteration
        print(client.result(job_id).test_return)

Connection (client/coordinator_client.h, net/transport.h):
  * address: "HOST:PORT"; default $RPGPE_COORDINATOR, else 127.0.0.1:50051.
  * token: a bearer token sent on every call as the metadata
    "authorization: Bearer TOKEN"; default $RPGPE_AUTH_TOKEN (or token_file,
    a file holding it; surrounding whitespace trimmed). As in the CLI, a token
    is never sent in plaintext beyond loopback: without TLS the address must
    be 127.0.0.0/8, ::1 or localhost.
  * tls: a TlsOptions (PEM files: ca that signs the coordinator's
    certificate, None for the system roots; cert and key for mutual TLS;
    server_name to expect in the coordinator's certificate), or None for
    plaintext.
  * timeout: the deadline of each call in seconds (not of watch()); calls
    wait for the channel to connect within it, so a coordinator that is
    starting up is not reported unreachable.

Errors: every failed call raises an rpgpe.RpgpeError subclass with the gRPC
code and the coordinator's message (rpgpe/errors.py). The client checks only
what the coordinator cannot: its own connection arguments, and that keyword
arguments of submit() exist and fit their protobuf fields. Everything else
(ranges, names, dimensions) is validated by the coordinator, whose
INVALID_ARGUMENT message names the field.

Thread safety: a Client may be used by several threads at once (gRPC
channels are); a watch() generator belongs to the thread iterating it.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import time
from typing import (Any, Callable, Dict, Generator, Iterator, List, Mapping, Optional, Sequence,
                    Tuple, TypeVar, Union)

import grpc
import numpy as np
from google.protobuf import json_format

from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2_grpc as pb_grpc
from rpgpe.errors import InvalidArgumentError, RpgpeError, from_rpc_error

DEFAULT_ADDRESS = "127.0.0.1:50051"
MAX_MESSAGE_BYTES = 64 << 20  # as the C++ transport (net/transport.h)
FINAL_STATES = ("succeeded", "failed", "cancelled")

__all__ = [
    "Client",
    "TlsOptions",
    "Job",
    "JobSummary",
    "JobResult",
    "IterationRecord",
    "History",
    "WorkerInfo",
    "QuarantineInfo",
    "EnvironmentParameter",
    "EnvironmentDescriptor",
    "EnvironmentOffer",
    "FINAL_STATES",
    "state_name",
]

# ------------------------------------------------------------------ records


def state_name(state: int) -> str:
    """A JobState as the CLI prints it: JOB_STATE_WAITING_FOR_WORKERS -> "waiting_for_workers"."""
    return pb.JobState.Name(state)[len("JOB_STATE_"):].lower()


def _vector(values: Sequence[float]) -> np.ndarray:
    return np.array(values, dtype=np.float64)


@dataclasses.dataclass(frozen=True)
class IterationRecord:
    """One iteration of a job (proto IterationRecord); vectors are float64 arrays.

    eta/tau: the distribution sampled from (d entries each); eta_next/tau_next:
    after the step; returns: the N returns in sample-index order; direction:
    2d entries, eta part first, before normalisation. In Job.latest the
    d-sized vectors are empty (the coordinator omits them there).
    """

    iteration: int
    mean_return: float
    lambda_: float
    baseline: float
    v_hat: float
    grad_j_norm: float
    direction_norm: float
    total_steps: int
    eta: np.ndarray
    tau: np.ndarray
    eta_next: np.ndarray
    tau_next: np.ndarray
    returns: np.ndarray
    direction: np.ndarray
    test_return: Optional[float]
    seconds: float  # wall time; not deterministic

    @staticmethod
    def from_proto(r: "pb.IterationRecord") -> "IterationRecord":
        return IterationRecord(
            iteration=int(r.iteration),
            mean_return=r.mean_return,
            lambda_=r.__getattribute__("lambda"),
            baseline=r.baseline,
            v_hat=r.v_hat,
            grad_j_norm=r.grad_j_norm,
            direction_norm=r.direction_norm,
            total_steps=int(r.total_steps),
            eta=_vector(r.eta),
            tau=_vector(r.tau),
            eta_next=_vector(r.eta_next),
            tau_next=_vector(r.tau_next),
            returns=_vector(r.returns),
            direction=_vector(r.direction),
            test_return=r.test_return if r.HasField("test_return") else None,
            seconds=r.seconds,
        )


@dataclasses.dataclass(frozen=True)
class JobResult:
    """A succeeded job's final distribution and test return (proto JobResult)."""

    eta: np.ndarray
    tau: np.ndarray
    test_return: float
    iterations: int

    @staticmethod
    def from_proto(r: "pb.JobResult") -> "JobResult":
        return JobResult(eta=_vector(r.eta), tau=_vector(r.tau), test_return=r.test_return,
                         iterations=int(r.iterations))


@dataclasses.dataclass(frozen=True)
class Job:
    """A job's status (proto Job), without its history.

    state: "pending", "waiting_for_workers", "running", "succeeded", "failed"
    or "cancelled". iteration: completed iterations, of `iterations`.
    eta/tau/lambda_: the current distribution (empty before it is resolved).
    spec: the job spec as the coordinator resolved it, in protobuf's JSON
    mapping with the proto's field names (e.g. spec["env"]["name"]).
    reason: why it is not running yet; error: why it failed.
    forked_from: the parent's id for a fork (fork()), else ""; first_iteration:
    where a fork's history starts (the parent's iterations), else 0.
    """

    id: str
    name: str
    state: str
    iteration: int
    iterations: int
    eta: np.ndarray
    tau: np.ndarray
    lambda_: float
    latest: Optional[IterationRecord]
    error: str
    reason: str
    result: Optional[JobResult]
    spec: Dict[str, Any]
    created_unix_ms: int
    updated_unix_ms: int
    forked_from: str = ""
    first_iteration: int = 0

    @property
    def done(self) -> bool:
        """True in a final state (succeeded, failed or cancelled)."""
        return self.state in FINAL_STATES

    @staticmethod
    def from_proto(j: "pb.Job") -> "Job":
        return Job(
            id=j.id,
            name=j.spec.name,
            state=state_name(j.state),
            iteration=int(j.iteration),
            iterations=int(j.spec.iterations),
            eta=_vector(j.eta),
            tau=_vector(j.tau),
            lambda_=j.__getattribute__("lambda"),
            latest=IterationRecord.from_proto(j.latest) if j.HasField("latest") else None,
            error=j.error,
            reason=j.reason,
            result=JobResult.from_proto(j.result) if j.HasField("result") else None,
            spec=json_format.MessageToDict(j.spec, preserving_proto_field_name=True),
            created_unix_ms=int(j.created_unix_ms),
            updated_unix_ms=int(j.updated_unix_ms),
            forked_from=j.forked_from,
            first_iteration=int(j.first_iteration),
        )


@dataclasses.dataclass(frozen=True)
class JobSummary:
    """One line of list() (proto JobSummary); mean_return is None before the first iteration."""

    id: str
    name: str
    state: str
    iteration: int
    iterations: int
    env: str
    method: str
    mean_return: Optional[float]
    error: str

    @staticmethod
    def from_proto(s: "pb.JobSummary") -> "JobSummary":
        return JobSummary(id=s.id, name=s.name, state=state_name(s.state),
                          iteration=int(s.iteration), iterations=int(s.iterations), env=s.env,
                          method=s.method,
                          mean_return=s.mean_return if s.HasField("mean_return") else None,
                          error=s.error)


@dataclasses.dataclass(frozen=True)
class History:
    """A job's history as arrays, one row per iteration (K iterations, d parameters).

    iteration, total_steps: (K,) int64. mean_return, lambda_, baseline, v_hat,
    grad_j_norm, direction_norm, seconds: (K,) float64. test_return: (K,)
    float64, NaN where the iteration was not tested. eta, tau, eta_next,
    tau_next: (K, d); direction: (K, 2d), with NaN rows for the iterations
    whose vectors were not recorded (the job's record_vectors policy) and
    width 0 when none was (or they were not asked for); returns: (K, N) in
    sample-index order, or None when the records carry no returns. records:
    the records themselves.
    """

    iteration: np.ndarray
    mean_return: np.ndarray
    lambda_: np.ndarray
    baseline: np.ndarray
    v_hat: np.ndarray
    grad_j_norm: np.ndarray
    direction_norm: np.ndarray
    total_steps: np.ndarray
    test_return: np.ndarray
    seconds: np.ndarray
    eta: np.ndarray
    tau: np.ndarray
    eta_next: np.ndarray
    tau_next: np.ndarray
    direction: np.ndarray
    returns: Optional[np.ndarray]
    records: Tuple[IterationRecord, ...]

    def __len__(self) -> int:
        return len(self.records)

    @staticmethod
    def from_records(records: Sequence[IterationRecord]) -> "History":
        def scalars(name: str, dtype: Any = np.float64) -> np.ndarray:
            return np.array([getattr(r, name) for r in records], dtype=dtype)

        def matrix(name: str) -> np.ndarray:
            rows = [getattr(r, name) for r in records]
            widths = {len(row) for row in rows if len(row) > 0}
            if len(widths) > 1:
                raise RpgpeError(grpc.StatusCode.INTERNAL,
                                 f"history: records have {name} of sizes {sorted(widths)}")
            width = widths.pop() if widths else 0
            out = np.full((len(rows), width), np.nan, dtype=np.float64)
            for k, row in enumerate(rows):
                if len(row) > 0:
                    out[k] = row
            return out

        returns = matrix("returns")
        return History(
            iteration=scalars("iteration", np.int64),
            mean_return=scalars("mean_return"),
            lambda_=scalars("lambda_"),
            baseline=scalars("baseline"),
            v_hat=scalars("v_hat"),
            grad_j_norm=scalars("grad_j_norm"),
            direction_norm=scalars("direction_norm"),
            total_steps=scalars("total_steps", np.int64),
            test_return=np.array(
                [np.nan if r.test_return is None else r.test_return for r in records],
                dtype=np.float64),
            seconds=scalars("seconds"),
            eta=matrix("eta"),
            tau=matrix("tau"),
            eta_next=matrix("eta_next"),
            tau_next=matrix("tau_next"),
            direction=matrix("direction"),
            returns=returns if returns.size > 0 else None,
            records=tuple(records),
        )


@dataclasses.dataclass(frozen=True)
class WorkerInfo:
    """A live worker (proto WorkerInfo); environments are "name@version"."""

    worker_id: str
    address: str
    threads: int
    name: str
    version: str
    identity: str
    environments: Tuple[str, ...]
    last_heartbeat_unix_ms: int
    chunks_done: int
    chunks_failed: int
    rollouts_done: int
    quarantined: bool
    quarantine_reason: str
    quarantined_until_unix_ms: int
    consecutive_failures: int

    @staticmethod
    def from_proto(w: "pb.WorkerInfo") -> "WorkerInfo":
        return WorkerInfo(
            worker_id=w.worker_id, address=w.address, threads=int(w.threads), name=w.name,
            version=w.version, identity=w.identity, environments=tuple(w.environments),
            last_heartbeat_unix_ms=int(w.last_heartbeat_unix_ms),
            chunks_done=int(w.chunks_done), chunks_failed=int(w.chunks_failed),
            rollouts_done=int(w.rollouts_done), quarantined=w.quarantined,
            quarantine_reason=w.quarantine_reason,
            quarantined_until_unix_ms=int(w.quarantined_until_unix_ms),
            consecutive_failures=int(w.consecutive_failures))


@dataclasses.dataclass(frozen=True)
class QuarantineInfo:
    """A quarantined identity (proto QuarantineInfo)."""

    identity: str
    reason: str
    until_unix_ms: int

    @staticmethod
    def from_proto(q: "pb.QuarantineInfo") -> "QuarantineInfo":
        return QuarantineInfo(identity=q.identity, reason=q.reason,
                              until_unix_ms=int(q.until_unix_ms))


@dataclasses.dataclass(frozen=True)
class EnvironmentParameter:
    """One numeric parameter of an environment; bounds inclusive unless *_exclusive, an
    infinite bound is no bound."""

    name: str
    default: float
    min: float
    max: float
    min_exclusive: bool
    max_exclusive: bool
    doc: str


@dataclasses.dataclass(frozen=True)
class EnvironmentDescriptor:
    """What an environment is (proto EnvironmentDescriptor)."""

    name: str
    version: str
    description: str
    params: Tuple[EnvironmentParameter, ...]
    state_dim: int
    action_dim: int
    default_horizon: int
    default_discount: float
    default_features: str
    default_bias: bool
    default_rbf_centers: Tuple[np.ndarray, ...]  # per state dimension
    observation_low: np.ndarray
    observation_high: np.ndarray
    fingerprint: str

    @staticmethod
    def from_proto(e: "pb.EnvironmentDescriptor") -> "EnvironmentDescriptor":
        return EnvironmentDescriptor(
            name=e.name, version=e.version, description=e.description,
            params=tuple(
                EnvironmentParameter(name=p.name, default=p.default_value, min=p.min, max=p.max,
                                     min_exclusive=p.min_exclusive, max_exclusive=p.max_exclusive,
                                     doc=p.doc) for p in e.params),
            state_dim=int(e.state_dim), action_dim=int(e.action_dim),
            default_horizon=int(e.default_horizon), default_discount=e.default_discount,
            default_features=e.default_features, default_bias=e.default_bias,
            default_rbf_centers=tuple(_vector(c.values) for c in e.default_rbf_centers),
            observation_low=_vector(e.observation_low),
            observation_high=_vector(e.observation_high), fingerprint=e.fingerprint)


@dataclasses.dataclass(frozen=True)
class EnvironmentOffer:
    """One environment as live workers offer it (same version and fingerprint)."""

    environment: EnvironmentDescriptor
    worker_ids: Tuple[str, ...]
    worker_names: Tuple[str, ...]

    @staticmethod
    def from_proto(o: "pb.EnvironmentOffer") -> "EnvironmentOffer":
        return EnvironmentOffer(environment=EnvironmentDescriptor.from_proto(o.environment),
                                worker_ids=tuple(o.worker_ids),
                                worker_names=tuple(o.worker_names))


# ------------------------------------------------------------------ connection


@dataclasses.dataclass(frozen=True)
class TlsOptions:
    """TLS to the coordinator (the CLI's --tls-ca, --tls-cert, --tls-key, --tls-server-name).

    ca: PEM file of the CA(s) that sign the coordinator's certificate (None:
    the system's roots). cert, key: PEM files of this client's certificate
    chain and key, for a coordinator that requires mutual TLS (both or
    neither). server_name: the name expected in the coordinator's
    certificate, when it is not the address's host.
    """

    ca: Optional[str] = None
    cert: Optional[str] = None
    key: Optional[str] = None
    server_name: Optional[str] = None


def _read_pem(field: str, path: Optional[str]) -> Optional[bytes]:
    if path is None:
        return None
    try:
        with open(path, "rb") as f:
            text = f.read()
    except OSError as e:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"{field}: cannot read '{path}' ({e.strerror})") from None
    if b"-----BEGIN " not in text:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"{field}: '{path}' is not PEM")
    return text


def _invalid(message: str) -> InvalidArgumentError:
    return InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT, message)


def _check_host_port(address: str) -> None:
    """net/transport.cc ValidateHostPort: HOST:PORT with a port in [1, 65535]."""
    host, sep, port = address.rpartition(":")
    ok = (bool(sep) and bool(host) and port.isdigit() and len(port) <= 5 and
          1 <= int(port) <= 65535 and len(address) <= 512)
    if not ok:
        raise _invalid(
            f"address: must be HOST:PORT with a port in [1, 65535], got '{address[:128]}'")


def _is_loopback(address: str) -> bool:
    """net/transport.cc IsLoopbackHost: 127.0.0.0/8, ::1 or localhost."""
    host = address
    if host.startswith("["):
        host = host[1:host.find("]")]
    elif ":" in host:
        host = host.rpartition(":")[0]
    if host in ("localhost", "::1"):
        return True
    try:
        return ipaddress.IPv4Address(host) in ipaddress.IPv4Network("127.0.0.0/8")
    except ValueError:
        return False


def _resolve_token(token: Optional[str], token_file: Optional[str]) -> str:
    """The bearer token: `token`, else `token_file`'s contents, else $RPGPE_AUTH_TOKEN."""
    if token is not None and token_file is not None:
        raise _invalid("token and token_file: give one or neither")
    if token_file is not None:
        try:
            with open(token_file, encoding="utf-8") as f:
                token = f.read().strip()
        except OSError as e:
            raise _invalid(f"token_file: cannot read '{token_file}' ({e.strerror})") from None
        if not token:
            raise _invalid(f"token_file: '{token_file}' holds an empty token")
    elif token is None:
        token = os.environ.get("RPGPE_AUTH_TOKEN", "").strip()
    if any(not 0x21 <= ord(c) <= 0x7E for c in token):
        raise _invalid("token: must be printable ASCII without spaces (it travels in a header)")
    return token


# ------------------------------------------------------------------ submit keywords

_Setter = Callable[["pb.JobSpec", Any], None]


def _set_env(spec: "pb.JobSpec", name: str) -> None:
    if name != spec.env.name:  # as --env: parameters belong to the environment they were for
        spec.env.ClearField("params")
    spec.env.name = name


def _set_env_params(spec: "pb.JobSpec", params: Mapping[str, float]) -> None:
    if not isinstance(params, Mapping):
        raise TypeError(f"must be a mapping from parameter name to number, got "
                        f"{type(params).__name__}")
    for key, value in params.items():
        spec.env.params[key] = value


def _set_max_force(spec: "pb.JobSpec", value: float) -> None:
    spec.env.params["max_force"] = value


def _set_policy(spec: "pb.JobSpec", value: Union[str, Mapping[str, Any]]) -> None:
    if isinstance(value, Mapping):  # a whole PolicySpec in the JSON mapping
        spec.ClearField("policy")
        json_format.ParseDict(dict(value), spec.policy)
        return
    spec.policy.kind = value
    if value == "linear":  # as --policy linear: drop the mlp fields
        spec.policy.ClearField("hidden")
        spec.policy.ClearField("output_tanh_scale")


def _set_repeated(message: Any, field: str, values: Sequence[Any]) -> None:
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise TypeError(f"must be a sequence, got {type(values).__name__}")
    message.ClearField(field)
    getattr(message, field).extend(list(values))


def _set_rbf_centers(spec: "pb.JobSpec", centers: Sequence[Sequence[float]]) -> None:
    spec.policy.ClearField("rbf_centers")
    for row in centers:
        _set_repeated(spec.policy.rbf_centers.add(), "values", row)


def _set_eta_init(spec: "pb.JobSpec", kind: str) -> None:
    spec.eta_init = kind
    spec.ClearField("initial_eta")  # as --eta-init


def _set_initial_tau(spec: "pb.JobSpec", value: Union[float, Sequence[float]]) -> None:
    # A number sets every tau_i; a sequence sets the vector (as --initial-tau X or V1,V2,...).
    spec.ClearField("initial_tau_vector")
    spec.ClearField("initial_tau")
    if isinstance(value, (int, float, np.floating, np.integer)):
        spec.initial_tau = value
    else:
        _set_repeated(spec, "initial_tau_vector", value)


def _set_message(field: str) -> _Setter:
    """A whole sub-message (step, lambda) in the JSON mapping, or its kind as a string."""

    def setter(spec: "pb.JobSpec", value: Union[str, Mapping[str, Any]]) -> None:
        message = getattr(spec, field)
        if isinstance(value, Mapping):
            spec.ClearField(field)
            json_format.ParseDict(dict(value), getattr(spec, field))
        else:
            message.kind = value

    return setter


_INTEGER_RANGES = {
    "TYPE_INT32": (-(2**31), 2**31 - 1),
    "TYPE_INT64": (-(2**63), 2**63 - 1),
    "TYPE_UINT64": (0, 2**64 - 1),
}


def _check_integer_range(message: Any, field: str, value: Any) -> None:
    """A message naming the range when an integer does not fit its field (protobuf itself
    says only "Value out of range")."""
    if not isinstance(value, int) or isinstance(value, bool):
        return
    descriptor = message.DESCRIPTOR.fields_by_name[field]
    kind = descriptor.type
    for type_name, (low, high) in _INTEGER_RANGES.items():
        if kind == getattr(descriptor, type_name) and not low <= value <= high:
            raise ValueError(f"must be an integer in [{low}, {high}], got {value}")


def _field(*path: str) -> _Setter:
    """Sets the scalar spec.path[0]...path[-1] (protobuf checks the type and range)."""

    def setter(spec: "pb.JobSpec", value: Any) -> None:
        message = spec
        for part in path[:-1]:
            message = getattr(message, part)
        if isinstance(value, np.generic):
            value = value.item()
        _check_integer_range(message, path[-1], value)
        setattr(message, path[-1], value)

    return setter


def _repeated(*path: str) -> _Setter:
    def setter(spec: "pb.JobSpec", values: Sequence[Any]) -> None:
        message = spec
        for part in path[:-1]:
            message = getattr(message, part)
        _set_repeated(message, path[-1], [v.item() if isinstance(v, np.generic) else v
                                          for v in values])

    return setter


# Keyword arguments of submit(): the CLI's job flags (--env-param -> env_params,
# --lambda-schedule -> lambda_schedule, ...) and the proto JobSpec's other fields.
_SUBMIT_KEYWORDS: Dict[str, _Setter] = {
    "name": _field("name"),
    "env": _set_env,
    "env_params": _set_env_params,
    "env_version": _field("env_version"),
    "wait_for_env": _field("wait_for_env"),
    "max_force": _set_max_force,
    "method": _field("method"),
    "samples": _field("samples"),
    "horizon": _field("horizon"),
    "discount": _field("discount"),
    "iterations": _field("iterations"),
    "seed": _field("seed"),
    "variance_gradient": _field("variance_gradient"),
    "sampling": _field("sampling"),
    "test_episodes": _field("test_episodes"),
    "test_interval": _field("test_interval"),
    "record_vectors": _field("record_vectors"),
    "lambda_": _set_message("lambda"),
    "lambda_schedule": _field("lambda", "kind"),
    "lambda0": _field("lambda", "lambda0"),
    "lambda_min": _field("lambda", "min"),
    "lambda_max": _field("lambda", "max"),
    "lambda_factor": _field("lambda", "factor"),
    "step": _set_message("step"),
    "alpha": _field("step", "alpha"),
    "learning_rate": _field("step", "learning_rate"),
    "beta1": _field("step", "beta1"),
    "beta2": _field("step", "beta2"),
    "epsilon": _field("step", "epsilon"),
    "tau_floor": _field("step", "tau_floor"),
    "momentum": _field("step", "momentum"),
    "max_speed": _field("step", "max_speed"),
    "tau_learning_rate": _field("step", "tau_learning_rate"),
    "tau_max_change": _field("step", "tau_max_change"),
    "fitness_shaping": _field("fitness_shaping"),
    "eta_init": _set_eta_init,
    "initial_eta": _repeated("initial_eta"),
    "initial_tau": _set_initial_tau,
    "initial_tau_vector": _repeated("initial_tau_vector"),
    "policy": _set_policy,
    "features": _field("policy", "features"),
    "bias": _field("policy", "bias"),
    "hidden": _repeated("policy", "hidden"),
    "output_tanh_scale": _field("policy", "output_tanh_scale"),
    "rbf_width": _field("policy", "rbf_width"),
    "rbf_centers": _set_rbf_centers,
}
SUBMIT_KEYWORDS: Tuple[str, ...] = tuple(_SUBMIT_KEYWORDS)


def build_spec(spec: Union[None, Mapping[str, Any], "pb.JobSpec"] = None,
               **kwargs: Any) -> "pb.JobSpec":
    """The JobSpec submit() sends: `spec` (a JobSpec, or a dict in protobuf's JSON mapping,
    as in a --spec file), then each keyword argument applied over it, as the CLI applies
    flags over --spec. Raises TypeError for an unknown keyword, InvalidArgumentError
    (naming the keyword) for a value that does not fit its protobuf field."""
    proto = pb.JobSpec()
    if isinstance(spec, pb.JobSpec):
        proto.CopyFrom(spec)
    elif isinstance(spec, Mapping):
        try:
            json_format.ParseDict(dict(spec), proto)
        except json_format.ParseError as e:
            raise _invalid(f"spec: {e}") from None
    elif spec is not None:
        raise TypeError(f"spec must be a mapping (protobuf JSON) or a JobSpec, got "
                        f"{type(spec).__name__}")
    for key, value in kwargs.items():
        setter = _SUBMIT_KEYWORDS.get(key)
        if setter is None:
            raise TypeError(f"submit() got an unexpected keyword argument '{key}'; accepted: "
                            + ", ".join(SUBMIT_KEYWORDS))
        try:
            setter(proto, value)
        except json_format.ParseError as e:
            raise _invalid(f"{key}: {e}") from None
        except (TypeError, ValueError) as e:
            raise _invalid(f"{key}: {e}") from None
    return proto


# ------------------------------------------------------------------ the client

T = TypeVar("T")


class Client:
    """A connection to an rpgpe coordinator (see the module docstring)."""

    def __init__(self, address: Optional[str] = None, token: Optional[str] = None,
                 tls: Optional[TlsOptions] = None, timeout: float = 10.0,
                 token_file: Optional[str] = None) -> None:
        if address is None:
            address = os.environ.get("RPGPE_COORDINATOR") or DEFAULT_ADDRESS
        _check_host_port(address)
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not (
                0.001 <= timeout <= 86400):
            raise _invalid(f"timeout: must be a number of seconds in [0.001, 86400], got "
                           f"{timeout!r}")
        if tls is not None and not isinstance(tls, TlsOptions):
            raise TypeError(f"tls must be an rpgpe.TlsOptions or None, got {type(tls).__name__}")
        self._address = address
        self._timeout = float(timeout)
        self._token = _resolve_token(token, token_file)
        if self._token and tls is None and not _is_loopback(address):
            raise _invalid(
                f"address: {address} is not a loopback address: a bearer token needs TLS there "
                "(tls=rpgpe.TlsOptions(ca=...)), since a plaintext token can be read off the wire")
        self._metadata: Tuple[Tuple[str, str], ...] = (
            (("authorization", "Bearer " + self._token),) if self._token else ())
        options: List[Tuple[str, Any]] = [
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        ]
        if tls is None:
            self._channel = grpc.insecure_channel(address, options=options)
        else:
            if (tls.cert is None) != (tls.key is None):
                raise _invalid("tls.cert and tls.key: give both or neither")
            credentials = grpc.ssl_channel_credentials(
                root_certificates=_read_pem("tls.ca", tls.ca),
                private_key=_read_pem("tls.key", tls.key),
                certificate_chain=_read_pem("tls.cert", tls.cert))
            if tls.server_name:
                options.append(("grpc.ssl_target_name_override", tls.server_name))
            self._channel = grpc.secure_channel(address, credentials, options=options)
        self._stub = pb_grpc.CoordinatorStub(self._channel)

    # -------------------------------------------------------------- lifetime

    @property
    def address(self) -> str:
        return self._address

    def close(self) -> None:
        """Closes the channel; the client cannot be used afterwards."""
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"rpgpe.Client({self._address!r})"

    # -------------------------------------------------------------- calls

    def _call(self, method: Callable[..., T], request: Any) -> T:
        try:
            return method(request, timeout=self._timeout, metadata=self._metadata,
                          wait_for_ready=True)
        except grpc.RpcError as e:
            raise from_rpc_error(e, self._address) from None

    def submit(self, spec: Union[None, Mapping[str, Any], "pb.JobSpec"] = None,
               **kwargs: Any) -> str:
        """Submits a job; returns its id.

        `spec`: a JobSpec, or a dict in protobuf's JSON mapping (what `rpgpe
        submit --spec FILE` reads); keyword arguments override it, named as
        the CLI's flags with underscores (env, env_params={"noise": 0.1},
        env_version, wait_for_env=True (queue the job until a worker offers
        its environment; otherwise an environment no live worker offers is
        refused), method, samples, iterations, horizon, discount, seed, sampling,
        lambda0, lambda_schedule, lambda_min, lambda_max, lambda_factor,
        variance_gradient, step, alpha, learning_rate, tau_floor, momentum,
        max_speed, tau_learning_rate, tau_max_change (ClipUp), fitness_shaping,
        test_episodes, test_interval, record_vectors ("all", "none" or
        "every:K": which iterations keep their d-sized vectors; default all
        for d <= 16384, none above), eta_init, initial_eta, initial_tau (a
        number or a sequence), features, bias, policy, hidden,
        output_tanh_scale) or as the proto's other fields (rbf_centers,
        rbf_width, beta1, beta2, epsilon, initial_tau_vector, lambda_ as a
        dict). Unset fields take the coordinator's defaults. An invalid spec
        raises InvalidArgumentError with the coordinator's message naming the
        field.
        """
        request = pb.SubmitJobRequest(spec=build_spec(spec, **kwargs))
        return self._call(self._stub.SubmitJob, request).job_id

    def status(self, job_id: str) -> Job:
        """The job's state and progress (NotFoundError for an unknown id)."""
        return Job.from_proto(self._call(self._stub.GetJob, pb.GetJobRequest(job_id=job_id)))

    def list(self) -> List[JobSummary]:
        """Every job the coordinator knows."""
        response = self._call(self._stub.ListJobs, pb.ListJobsRequest())
        return [JobSummary.from_proto(s) for s in response.jobs]

    def cancel(self, job_id: str) -> Job:
        """Cancels an unfinished job; returns it after the cancellation."""
        return Job.from_proto(
            self._call(self._stub.CancelJob, pb.CancelJobRequest(job_id=job_id)))

    def delete(self, job_id: str) -> None:
        """Deletes a finished job (succeeded, failed or cancelled): its spec, history
        and state. FailedPreconditionError for an unfinished job (cancel it
        first); NotFoundError for an unknown or already deleted id."""
        self._call(self._stub.DeleteJob, pb.DeleteJobRequest(job_id=job_id))

    def resume(self, job_id: str) -> Job:
        """Continues a cancelled job from its last committed iteration; returns it.
        Its history ends as an uninterrupted run's would, bit for bit.
        FailedPreconditionError unless the job is cancelled."""
        return Job.from_proto(
            self._call(self._stub.ResumeJob, pb.ResumeJobRequest(job_id=job_id)))

    def fork(self, job_id: str, iterations: int, name: str = "") -> Job:
        """A new job continuing finished job `job_id`'s last state (distribution,
        lambda, optimizer) for `iterations` more iterations; returns the new
        job. Its spec is the parent's with iterations = P + `iterations` (P:
        the parent's iterations) and its history holds iterations P.. of
        that spec's uninterrupted run. `name` "" keeps the parent's."""
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise _invalid(f"iterations: an integer >= 1, got {iterations!r}")
        request = pb.ForkJobRequest(job_id=job_id, iterations=iterations, name=name)
        return Job.from_proto(self._call(self._stub.ForkJob, request))

    def result(self, job_id: str) -> JobResult:
        """A succeeded job's result (FailedPreconditionError until it has succeeded)."""
        return JobResult.from_proto(
            self._call(self._stub.GetResult, pb.GetResultRequest(job_id=job_id)))

    def iter_records(self, job_id: str, fields: Optional[Sequence[str]] = None,
                     from_iteration: int = 0,
                     page_size: int = 0) -> Iterator[IterationRecord]:
        """The job's committed records from `from_iteration` on, in order, read page by page
        (GetHistory with page tokens) as the iteration goes. `fields`: the IterationRecord
        fields to fetch (e.g. ["mean_return", "test_return"]; iteration always comes); the
        others are zero/empty/None in the records. None: every field. `page_size`: records
        per page (0: the coordinator's default)."""
        request = pb.GetHistoryRequest(job_id=job_id, from_iteration=from_iteration,
                                       page_size=page_size)
        if fields is not None:
            if isinstance(fields, str):
                raise TypeError("fields must be a sequence of field names, not a string")
            request.read_mask.paths.extend(list(fields))
            if not request.read_mask.paths:
                raise _invalid("fields: at least one IterationRecord field name (or None for all)")
        while True:
            response = self._call(self._stub.GetHistory, request)
            for r in response.records:
                yield IterationRecord.from_proto(r)
            if not response.next_page_token:
                return
            request.page_token = response.next_page_token

    def records(self, job_id: str,
                fields: Optional[Sequence[str]] = None) -> List[IterationRecord]:
        """Every iteration record of the job so far, in order (every page; see
        iter_records for `fields`)."""
        return list(self.iter_records(job_id, fields=fields))

    def history(self, job_id: str, fields: Optional[Sequence[str]] = None) -> History:
        """The job's history so far as numpy arrays (see History); `fields` as in
        iter_records (e.g. ["mean_return"] for a learning curve without the d-sized
        vectors)."""
        return History.from_records(self.records(job_id, fields=fields))

    def workers(self) -> List[WorkerInfo]:
        """The live workers."""
        response = self._call(self._stub.ListWorkers, pb.ListWorkersRequest())
        return [WorkerInfo.from_proto(w) for w in response.workers]

    def quarantined(self) -> List[QuarantineInfo]:
        """The quarantined identities, including those with no live worker."""
        response = self._call(self._stub.ListWorkers, pb.ListWorkersRequest())
        return [QuarantineInfo.from_proto(q) for q in response.quarantined]

    def release(self, identity_or_worker_id: str) -> List[str]:
        """Lifts a quarantine; the identities released (NotFoundError when none was)."""
        response = self._call(self._stub.ReleaseWorker,
                              pb.ReleaseWorkerRequest(identity=identity_or_worker_id))
        return list(response.released)

    def envs(self) -> List[EnvironmentOffer]:
        """The catalog: what the live workers offer, by name, version, fingerprint."""
        response = self._call(self._stub.ListEnvironments, pb.ListEnvironmentsRequest())
        return [EnvironmentOffer.from_proto(o) for o in response.offers]

    def watch(self, job_id: str, from_iteration: int = 0, *, tail: Optional[int] = None,
              max_seconds: float = 86400,
              reconnect_seconds: float = 30) -> Generator[IterationRecord, None, Job]:
        """Yields the job's iteration records from `from_iteration` on as they arrive, until
        the job reaches a final state; the generator's return value (StopIteration.value)
        is the job then. With `tail` (>= 0), the watch starts at the later of
        `from_iteration` and the last `tail` records published (`rpgpe watch` starts with
        tail=1). Like `rpgpe watch`: when the coordinator goes away (a restart),
        it reconnects for up to `reconnect_seconds` and resumes from the next record
        (UnavailableError after that); the whole watch gives up after `max_seconds`
        (RpgpeError with code DEADLINE_EXCEEDED).
        A failed or cancelled job ends the generator normally: check the state.
        """
        next_iteration = int(from_iteration)
        if tail is not None and int(tail) < 0:
            raise _invalid(f"tail: must be >= 0, got {tail}")
        start_tail: Optional[int] = None if tail is None else int(tail)
        last_job: Optional[Job] = None
        unavailable_since: Optional[float] = None
        deadline = time.monotonic() + max_seconds
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RpgpeError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                 f"watch of {job_id}: not final after {max_seconds} s "
                                 "(max_seconds)")
            request = pb.WatchJobRequest(job_id=job_id, from_iteration=next_iteration)
            if start_tail is not None:
                request.tail = start_tail
            call = self._stub.WatchJob(request, timeout=remaining, metadata=self._metadata,
                                       wait_for_ready=False)
            try:
                for event in call:
                    unavailable_since = None
                    start_tail = None  # a reconnection resumes after the last record seen
                    if event.job.HasField("spec"):  # else a summary (proto WatchJobEvent.job)
                        last_job = Job.from_proto(event.job)
                    if event.HasField("record"):
                        record = IterationRecord.from_proto(event.record)
                        next_iteration = record.iteration + 1
                        yield record
                if last_job is None:  # an empty stream: the job's state now
                    last_job = self.status(job_id)
                return last_job
            except grpc.RpcError as e:
                if last_job is not None and last_job.done:
                    return last_job
                if e.code() == grpc.StatusCode.DEADLINE_EXCEEDED and time.monotonic() >= deadline:
                    raise RpgpeError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                     f"watch of {job_id}: not final after {max_seconds} s "
                                     "(max_seconds)") from None
                error = from_rpc_error(e, self._address)
                if e.code() != grpc.StatusCode.UNAVAILABLE:
                    raise error from None
                now = time.monotonic()
                if unavailable_since is None:
                    unavailable_since = now
                if now - unavailable_since >= reconnect_seconds:
                    raise error from None
                time.sleep(0.25)
            finally:
                call.cancel()

    def wait(self, job_id: str, *, max_seconds: float = 86400) -> Job:
        """Blocks until the job reaches a final state (watching it); returns the job."""
        watch = self.watch(job_id, self.status(job_id).iteration, max_seconds=max_seconds)
        while True:
            try:
                next(watch)
            except StopIteration as stop:
                return stop.value
