"""rpgpe.Client: the coordinator's API from Python (what the `rpgpe` CLI does).

    import rpgpe
    with rpgpe.Client("127.0.0.1:50051") as client:
        job_id = client.submit(env="lq", samples=20, iterations=30, seed=7)
        for record in client.watch(job_id):
            print(record.iteration, record.mean_return)
        history = client.history(job_id)      # numpy arrays, one row per iteration
        print(client.result(job_id).test_return)

Connection (client/coordinator_client.h, transport/transport.h):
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

The values the calls return (Job, History, ...) are defined in rpgpe/_jobs.py
and submit()'s keywords (build_spec) in rpgpe/_spec.py; both are importable
from here and from rpgpe.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import time
from typing import (TYPE_CHECKING, Any, Callable, Generator, Iterator, List, Mapping, Optional,
                    Sequence, Tuple, TypeVar, Union)

import grpc

# The values and build_spec are re-exported: rpgpe.client.X names what it always did.
from rpgpe._jobs import (FINAL_STATES, BestIterate, EnvironmentDescriptor, EnvironmentOffer,
                         EnvironmentParameter, History, IterationRecord, Job, JobResult,
                         JobSummary, QuarantineInfo, WorkerInfo, state_name)
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2_grpc as pb_grpc
from rpgpe._spec import _invalid, build_spec
from rpgpe.errors import InvalidArgumentError, RpgpeError, from_rpc_error

if TYPE_CHECKING:
    from rpgpe._policy_file import Policy

DEFAULT_ADDRESS = "127.0.0.1:50051"
MAX_MESSAGE_BYTES = 64 << 20  # as the C++ transport (transport/transport.h)
_WATCH_RECORDS_PER_EVENT = 256  # as the C++ client (service/job.h kWatchRecordsPerEvent)

__all__ = [
    "Client",
    "TlsOptions",
    "Job",
    "JobSummary",
    "JobResult",
    "BestIterate",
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


def _check_host_port(address: str) -> None:
    """transport/transport.cc ValidateHostPort: HOST:PORT with a port in [1, 65535]."""
    host, sep, port = address.rpartition(":")
    ok = (bool(sep) and bool(host) and port.isdigit() and len(port) <= 5 and
          1 <= int(port) <= 65535 and len(address) <= 512)
    if not ok:
        raise _invalid(
            f"address: must be HOST:PORT with a port in [1, 65535], got '{address[:128]}'")


def _is_loopback(address: str) -> bool:
    """transport/transport.cc IsLoopbackHost: 127.0.0.0/8, ::1 or localhost."""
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
        env_version, env_fingerprint (run only the build with this fingerprint),
        wait_for_env=True (queue the job until a worker offers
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

    def policy(self, job_id: str, best: bool = False,
               iteration: Optional[int] = None) -> "Policy":
        """The job's trained policy as an rpgpe.Policy (what ``rpgpe export`` writes): the
        final one of a succeeded job (the distribution an unfinished one samples next), the
        best test so far with ``best=True``, or the distribution recorded iteration
        ``iteration`` sampled from. FailedPreconditionError naming what is missing (no test
        yet, an iteration recorded without its vectors, ...)."""
        from rpgpe._policy_file import export
        job = self._call(self._stub.GetJob, pb.GetJobRequest(job_id=job_id)).SerializeToString()

        def result() -> bytes:
            return self._call(self._stub.GetResult,
                              pb.GetResultRequest(job_id=job_id)).SerializeToString()

        def record(k: int) -> bytes:
            response = self._call(self._stub.GetHistory, pb.GetHistoryRequest(
                job_id=job_id, from_iteration=k, page_size=1))
            if not response.records or response.records[0].iteration != k:
                from rpgpe.errors import NotFoundError
                raise NotFoundError(grpc.StatusCode.NOT_FOUND,
                                    f"job {job_id} has no committed record of iteration {k}")
            return response.records[0].SerializeToString()

        return export(job, best, iteration, result, record)

    def export_policy(self, job_id: str, path: str, best: bool = False,
                      iteration: Optional[int] = None) -> "Policy":
        """``client.policy(...)`` written to the policy file ``path`` (as ``rpgpe export JOB
        --out PATH``); returns the policy."""
        policy = self.policy(job_id, best=best, iteration=iteration)
        policy.save(path)
        return policy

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

    def quarantine(self, worker: str, reason: str = "", duration_ms: int = 0) -> str:
        """Quarantines the identity of `worker` (a live worker's id, or an identity):
        it gets no chunks until the quarantine ends (after `duration_ms`, 0: the
        coordinator's --quarantine-ms) or release(). Returns the identity."""
        response = self._call(self._stub.QuarantineWorker, pb.QuarantineWorkerRequest(
            worker=worker, reason=reason, duration_ms=duration_ms))
        return response.identity

    def evict(self, worker_id: str, reason: str = "", duration_ms: int = 0) -> str:
        """Quarantines the identity of live worker `worker_id` (as quarantine()) and
        ends its session; its chunks in flight go elsewhere. Returns the identity."""
        response = self._call(self._stub.QuarantineWorker, pb.QuarantineWorkerRequest(
            worker=worker_id, reason=reason, duration_ms=duration_ms, evict=True))
        return response.identity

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
            # A watcher that falls behind catches up in events of many records (proto
            # WatchJobRequest.max_records_per_event), yielded one by one.
            request = pb.WatchJobRequest(job_id=job_id, from_iteration=next_iteration,
                                         max_records_per_event=_WATCH_RECORDS_PER_EVENT)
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
                        for proto in (event.record, *event.more_records):
                            record = IterationRecord.from_proto(proto)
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
                # CANCELLED here is the server's (our own cancel comes after the loop): gRPC
                # cancels calls in flight, or arriving, while a coordinator shuts down
                # gracefully. Ridden out exactly as a crash (UNAVAILABLE).
                if e.code() not in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED):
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
