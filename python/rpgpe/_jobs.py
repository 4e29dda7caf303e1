"""The values rpgpe.Client returns: jobs, their records and history, workers and the
environment catalog (frozen dataclasses made from the proto messages; vectors are float64
numpy arrays). Imported from rpgpe (or rpgpe.client), not from here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Optional, Sequence, Tuple

import grpc
import numpy as np
from google.protobuf import json_format

from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe.errors import RpgpeError

FINAL_STATES = ("succeeded", "failed", "cancelled")


def state_name(state: int) -> str:
    """A JobState as the CLI prints it: JOB_STATE_WAITING_FOR_WORKERS -> "waiting_for_workers"."""
    return pb.JobState.Name(state)[len("JOB_STATE_"):].lower()


def _vector(values: Sequence[float]) -> np.ndarray:
    return np.array(values, dtype=np.float64)


# common/observation_norm.h's floor of a normalizer's standard deviation.
_OBSERVATION_STD_FLOOR = 1e-6


def _normalizer_of(totals: Optional["pb.ObservationSums"]) -> Dict[str, Any]:
    """obs_mean, obs_std and obs_count of running totals, by ObservationNormalizer::FromSums's
    rule (mean = S / C, std = max(sqrt(max(Q / C - mean^2, 0)), 1e-6); each a correctly
    rounded IEEE operation, so numpy gives the C++ bits)."""
    if totals is None or totals.count == 0:
        return {}
    count = float(totals.count)
    mean = np.array(totals.sum, dtype=np.float64) / count
    var = np.maximum(np.array(totals.sum_squares, dtype=np.float64) / count - mean * mean, 0.0)
    std = np.maximum(np.sqrt(var), _OBSERVATION_STD_FLOOR)
    return {"obs_mean": mean, "obs_std": std, "obs_count": int(totals.count)}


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
    # With obs_norm "running": the normalizer this iteration's policy saw states through
    # (state_dim each), kept with the vectors; empty otherwise.
    obs_mean: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    obs_std: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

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
            obs_mean=_vector(r.obs_mean),
            obs_std=_vector(r.obs_std),
        )


@dataclasses.dataclass(frozen=True)
class BestIterate:
    """The best test so far (proto BestIterate): the distribution whose test episodes, run at
    ``iteration`` (record ``iteration``'s test, before that iteration's step, or the final
    test), scored the highest ``test_return``. eta and tau are empty in Job.best (the status);
    JobResult.best has them."""

    iteration: int
    test_return: float
    eta: np.ndarray
    tau: np.ndarray

    @staticmethod
    def from_proto(b: "pb.BestIterate") -> "BestIterate":
        return BestIterate(iteration=int(b.iteration), test_return=b.test_return,
                           eta=_vector(b.eta), tau=_vector(b.tau))


@dataclasses.dataclass(frozen=True)
class JobResult:
    """A succeeded job's final distribution and test return (proto JobResult), and its best
    test (None when it ran none)."""

    eta: np.ndarray
    tau: np.ndarray
    test_return: float
    iterations: int
    best: Optional[BestIterate] = None

    @staticmethod
    def from_proto(r: "pb.JobResult") -> "JobResult":
        return JobResult(eta=_vector(r.eta), tau=_vector(r.tau), test_return=r.test_return,
                         iterations=int(r.iterations),
                         best=BestIterate.from_proto(r.best) if r.HasField("best") else None)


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
    where a fork's history starts (the parent's iterations), else 0. best: the best test so
    far (its iteration and return; None before the first test).
    spec["policy"] is the policy the workers build, with everything the environment
    supplied written out (features, bias, rbf_centers, rbf_widths); spec["environment"] the
    descriptor it was bound to (dimensions, observation bounds, action_low/action_high or
    discrete_actions). obs_mean/obs_std/obs_count: with obs_norm "running", the normalizer the
    next iteration uses and the states it counts (empty, 0 otherwise).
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
    best: Optional[BestIterate] = None
    obs_mean: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    obs_std: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    obs_count: int = 0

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
            best=BestIterate.from_proto(j.best) if j.HasField("best") else None,
            **_normalizer_of(j.obs_totals if j.HasField("obs_totals") else None),
        )


@dataclasses.dataclass(frozen=True)
class JobSummary:
    """One line of list() (proto JobSummary); mean_return is None before the first iteration,
    best_test_return and best_iteration (the best test so far) before the first test."""

    id: str
    name: str
    state: str
    iteration: int
    iterations: int
    env: str
    method: str
    mean_return: Optional[float]
    error: str
    best_test_return: Optional[float] = None
    best_iteration: Optional[int] = None

    @staticmethod
    def from_proto(s: "pb.JobSummary") -> "JobSummary":
        best = s.HasField("best_test_return")
        return JobSummary(id=s.id, name=s.name, state=state_name(s.state),
                          iteration=int(s.iteration), iterations=int(s.iterations), env=s.env,
                          method=s.method,
                          mean_return=s.mean_return if s.HasField("mean_return") else None,
                          error=s.error,
                          best_test_return=s.best_test_return if best else None,
                          best_iteration=int(s.best_iteration) if best else None)


# History's (K,) float64 columns and (K, width) matrices, each an IterationRecord field.
_FLOAT_COLUMNS = ("mean_return", "lambda_", "baseline", "v_hat", "grad_j_norm", "direction_norm",
                  "seconds")
_MATRIX_COLUMNS = ("eta", "tau", "eta_next", "tau_next", "direction")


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
            total_steps=scalars("total_steps", np.int64),
            test_return=np.array(
                [np.nan if r.test_return is None else r.test_return for r in records],
                dtype=np.float64),
            **{name: scalars(name) for name in _FLOAT_COLUMNS},
            **{name: matrix(name) for name in _MATRIX_COLUMNS},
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
    # chunks of its identity still to be verified on another worker (0: in good standing)
    probation_remaining: int = 0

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
            consecutive_failures=int(w.consecutive_failures),
            probation_remaining=int(w.probation_remaining))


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
    # The per-step reward range (-inf / inf: no bound on that side).
    reward_min: float = -math.inf
    reward_max: float = math.inf
    digest: str = ""  # the coordinator's DescriptorDigest ("" outside a catalog)
    # The action space: per action dimension the bounds actions are clipped to (empty: none;
    # -inf / inf: no bound on that side), or discrete_actions = n for Discrete(n).
    action_low: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    action_high: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    discrete_actions: int = 0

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
            observation_high=_vector(e.observation_high), fingerprint=e.fingerprint,
            reward_min=e.reward_min if e.HasField("reward_min") else -math.inf,
            reward_max=e.reward_max if e.HasField("reward_max") else math.inf,
            digest=e.digest, action_low=_vector(e.action_low), action_high=_vector(e.action_high),
            discrete_actions=int(e.discrete_actions))


@dataclasses.dataclass(frozen=True)
class EnvironmentOffer:
    """One build of an environment as live workers offer it (same version,
    fingerprint and descriptor digest), with the distinct identities offering it."""

    environment: EnvironmentDescriptor
    worker_ids: Tuple[str, ...]
    worker_names: Tuple[str, ...]
    identities: Tuple[str, ...] = ()
    identities_in_good_standing: int = 0

    @staticmethod
    def from_proto(o: "pb.EnvironmentOffer") -> "EnvironmentOffer":
        return EnvironmentOffer(environment=EnvironmentDescriptor.from_proto(o.environment),
                                worker_ids=tuple(o.worker_ids),
                                worker_names=tuple(o.worker_names),
                                identities=tuple(o.identities),
                                identities_in_good_standing=int(o.identities_in_good_standing))
