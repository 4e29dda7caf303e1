"""rpgpe.train: a job trained in this process, without a coordinator or a worker.

The C++ trainer (common/trainer.h, through the extension rpgpe._core.Training) runs in
this process; the job's rollouts run in a pool of rollout processes forked from this one
(rpgpe/_pool.py, as ``rpgpe.serve``'s), each batch split into parts exactly as a Python
worker splits a chunk. The job is resolved against the environment's descriptor as a
coordinator resolves it against the descriptor a worker announces (same name, version and
fingerprint), and every record is the one a coordinator would store: the history is, bit
for bit, the same job's history through a coordinator and workers (C++ or Python), whatever
``processes`` is. Example::

    import rpgpe
    from rpgpe.envs import PENDULUM

    run = rpgpe.train(PENDULUM, features="rbf", samples=20, iterations=50, seed=1)
    print(run.result.test_return, run.history.mean_return[-1])

``job`` takes submit()'s keywords (rpgpe/_spec.py). A keyboard interrupt (Ctrl-C, or a
notebook's stop button) stops the job before its next rollout and raises KeyboardInterrupt;
the records so far are on the exception's ``partial`` attribute (a TrainingRun).
"""

from __future__ import annotations

import multiprocessing
import os
import queue
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Optional

import grpc
import numpy as np
from google.protobuf import json_format

from rpgpe import _core
from rpgpe._budget import SampleTable
from rpgpe._environment import Environment, RolloutError, as_environment
from rpgpe._fingerprint import environment_fingerprint
from rpgpe._jobs import History, IterationRecord, JobResult
from rpgpe._pool import RolloutPool
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe._spec import build_spec
from rpgpe._worker import (SampleOutcome, _init_process, _pool_task, _problem_from_proto,
                           part_bounds)
from rpgpe.errors import FailedPreconditionError, InvalidArgumentError, error_for

if TYPE_CHECKING:
    from rpgpe._policy_file import Policy

__all__ = ["train", "TrainingRun"]

_INTERNAL = 13
# A part whose rollout process died is run again (its results cannot differ: every number is
# a function of the seed); after this many deaths the job fails.
_ATTEMPTS_PER_PART = 3


@dataclass
class TrainingRun:
    """What rpgpe.train gives back: the same objects as the client's.

    history: the History (client.history(job)); result: the JobResult (client.result(job));
    records: the IterationRecords in order; spec: the job as a coordinator resolves it
    (Job.spec: protobuf's JSON mapping with the proto's field names, e.g.
    spec["env"]["name"]); environment: the descriptor trained on."""

    history: History
    result: Optional[JobResult]
    records: list[IterationRecord]
    spec: dict[str, Any]
    environment: Environment
    # The serialized resolved spec, result and records (for policy()).
    _spec_proto: bytes = field(default=b"", repr=False)
    _result_proto: Optional[bytes] = field(default=None, repr=False)
    _record_protos: list[bytes] = field(default_factory=list, repr=False)

    def policy(self, best: bool = False, iteration: Optional[int] = None) -> "Policy":
        """The trained policy as an rpgpe.Policy, by Client.policy's rules (the final one; the
        best test with ``best=True``; the distribution recorded iteration ``iteration`` sampled
        from), with job id "local"."""
        from rpgpe._policy_file import export
        if self._result_proto is None:
            raise FailedPreconditionError(grpc.StatusCode.FAILED_PRECONDITION,
                                          "the run did not finish: it has no result")
        result = pb.JobResult.FromString(self._result_proto)
        job = pb.Job(id="local", spec=pb.JobSpec.FromString(self._spec_proto),
                     state=pb.JOB_STATE_SUCCEEDED, iteration=result.iterations, result=result)
        job.eta.extend(result.eta)
        job.tau.extend(result.tau)
        if result.HasField("best"):
            job.best.iteration = result.best.iteration
            job.best.test_return = result.best.test_return
        if result.HasField("obs_totals"):
            job.obs_totals.CopyFrom(result.obs_totals)
        result_proto = self._result_proto
        return export(job.SerializeToString(), best, iteration, lambda: result_proto,
                      lambda k: self._record_protos[k])


class _PoolEvaluator:
    """Evaluates a batch in the pool, in parts, as a Python worker evaluates a chunk."""

    def __init__(self, env: Environment, processes: int) -> None:
        ctx = multiprocessing.get_context("fork")
        self.cancel = ctx.RawArray("b", 1)
        self.table = SampleTable(ctx, 2 * processes)
        self.processes = processes
        self.pool = RolloutPool(processes, _init_process, ({env.name: env}, self.cancel,
                                                           self.table))
        self.problem: Any = None

    def close(self) -> None:
        self.pool.close()

    def __call__(self, kind: int, iteration: int, begin: int, end: int, eta: np.ndarray,
                 tau: np.ndarray, sampling: int,
                 normalizer: Optional[tuple[np.ndarray, np.ndarray]] = None
                 ) -> list[SampleOutcome]:
        bounds = part_bounds(begin, end, self.processes)  # as a Python worker splits a chunk
        parts = len(bounds) - 1
        answers: "queue.Queue[tuple[int, Any, Optional[str]]]" = queue.Queue()
        self.cancel[0] = 0

        def submit(p: int) -> None:
            lo, hi = bounds[p], bounds[p + 1]
            self.pool.submit(_pool_task, (0, self.problem, eta, tau, sampling, kind == 1,
                                          iteration, lo, hi, normalizer),
                             lambda outcome: answers.put((p, outcome, None)),
                             lambda message: answers.put((p, None, message)))

        for p in range(parts):
            submit(p)
        outcomes: dict[int, Any] = {}
        attempts = [1] * parts
        try:
            while len(outcomes) < parts:
                try:
                    p, outcome, lost = answers.get(timeout=0.1)  # a Ctrl-C gets through
                except queue.Empty:
                    continue
                if lost is not None:
                    if attempts[p] >= _ATTEMPTS_PER_PART or self.pool.broken:
                        raise RolloutError(_INTERNAL, f"samples [{bounds[p]}, {bounds[p + 1]}) "
                                           f"of iteration {iteration}: {lost} "
                                           f"({attempts[p]} attempts)")
                    attempts[p] += 1
                    submit(p)
                    continue
                outcomes[p] = outcome
        except BaseException:
            self.cancel[0] = 1  # the parts still running stop before their next rollout
            raise
        results: list[SampleOutcome] = []
        failures = []
        for p in range(parts):
            part, failure = outcomes[p]
            results.extend(part)
            if failure is not None:
                failures.append(failure)
        if failures:
            _, code, message = min(failures, key=lambda f: f[0])
            raise RolloutError(code, message)
        return results


def train(env_or_descriptor: Any, /, *, processes: Optional[int] = None, progress: bool = True,
          spec: Any = None, on_record: Optional[Callable[[IterationRecord], None]] = None,
          **job: Any) -> TrainingRun:
    """Trains ``job`` (submit()'s keywords, over ``spec``) on an environment in this process.

    ``env_or_descriptor``: an rpgpe.Environment, or a Gymnasium-API class or factory (its name is then
    ``job["env"]``, or the class's name). ``processes``: rollout processes (default: one per
    CPU this process may run on). ``progress``: a tqdm progress bar (python3-tqdm; in a
    notebook, tqdm.auto's widget). ``on_record(record)``: called with each IterationRecord as
    it is made (an exception it raises stops the job and is raised by train). Raises InvalidArgumentError naming the field for a bad
    job, FailedPreconditionError when the environment produces non-finite values or raises
    (as the job would fail on a coordinator), KeyboardInterrupt when interrupted."""
    if isinstance(env_or_descriptor, Environment):
        environment = env_or_descriptor
    else:
        name = job.get("env") or getattr(env_or_descriptor, "__name__", "") or "env"
        environment = as_environment(str(name), env_or_descriptor)
    # "env" first: its setter starts the env message afresh, env_params then fill it.
    job = {"env": environment.name, **job}
    if job["env"] != environment.name:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"env: the job names '{job['env']}' but the environment is "
                                   f"'{environment.name}'")
    if processes is None:
        processes = len(os.sched_getaffinity(0))
    if not isinstance(processes, int) or not 1 <= processes <= 4096:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"processes: must be in [1, 4096], got {processes!r}")
    request = build_spec(spec, **job)
    descriptor = environment.to_proto(pb, environment_fingerprint(environment))
    try:
        training = _core.Training(request.SerializeToString(), descriptor.SerializeToString())
    except ValueError as e:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT, str(e)) from None
    # As Job.spec shows it (protobuf's JSON mapping, the proto's field names).
    resolved = json_format.MessageToDict(pb.JobSpec.FromString(training.spec),
                                         preserving_proto_field_name=True)

    records: list[IterationRecord] = []
    record_protos: list[bytes] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=training.iterations, desc=f"{environment.name}", unit="it",
                   dynamic_ncols=True)

    def record_made(data: bytes) -> None:
        record = IterationRecord.from_proto(pb.IterationRecord.FromString(data))
        records.append(record)
        record_protos.append(data)
        if on_record is not None:
            on_record(record)
        if bar is not None:
            shown = {"mean": f"{record.mean_return:.4g}"}
            if record.test_return is not None:
                shown["test"] = f"{record.test_return:.4g}"
            bar.set_postfix(shown, refresh=False)
            bar.update(1)

    def run_so_far(result: Optional[JobResult], result_proto: Optional[bytes] = None
                   ) -> TrainingRun:
        return TrainingRun(history=History.from_records(records), result=result,
                           records=records, spec=resolved, environment=environment,
                           _spec_proto=training.spec, _result_proto=result_proto,
                           _record_protos=record_protos)

    evaluator = _PoolEvaluator(environment, processes)
    try:
        evaluator.problem = _problem_from_proto(pb.RolloutProblem.FromString(training.problem))
        try:
            result_proto = training.run(evaluator, record_made)
            result = JobResult.from_proto(pb.JobResult.FromString(result_proto))
        except KeyboardInterrupt as e:
            e.partial = run_so_far(None)  # type: ignore[attr-defined]
            raise
        except RuntimeError as e:
            if len(e.args) == 2 and isinstance(e.args[0], int):
                code, message = e.args
                raise error_for(_grpc_code(code), message) from None
            raise
    finally:
        evaluator.close()
        if bar is not None:
            bar.close()
    return run_so_far(result, result_proto)


def _grpc_code(code: int) -> grpc.StatusCode:
    for c in grpc.StatusCode:
        if c.value[0] == code:
            return c
    return grpc.StatusCode.UNKNOWN

