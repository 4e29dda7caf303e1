"""rpgpe.Client against the real coordinator and C++ workers (tests/python/conftest.py).

The history a Client returns is compared with the CLI's own outputs of the
same job and of the same spec run in process: `rpgpe history --output json`
(every field of every record) and `rpgpe local --trace` (returns and
direction too). Equality is exact (==, bit for bit on doubles): the service
promises the same history whatever the workers, and both sides print or
send doubles losslessly (protobuf's binary doubles; nlohmann::json's
shortest round-trip decimal, which Python's float() parses exactly).
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path
from typing import Any, Dict, List

import grpc
import numpy as np
import pytest

import rpgpe
from conftest import SLOWDOWN, Cluster

# A small lq job with tests every 2 iterations (so that test_return is both set and unset).
LQ_FLAGS = ["--env", "lq", "--samples", "8", "--iterations", "6", "--seed", "11",
            "--test-episodes", "4", "--test-interval", "2", "--method", "r-pgpe-ob"]
LQ_KWARGS: Dict[str, Any] = dict(env="lq", samples=8, iterations=6, seed=11, test_episodes=4,
                                 test_interval=2, method="r-pgpe-ob")


def json_lines(text: str) -> List[Dict[str, Any]]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def run_job(cluster: Cluster, client: rpgpe.Client, **kwargs: Any):
    """Submits and watches a job to its end: (id, watched records, final job)."""
    job_id = client.submit(**kwargs)
    records = []
    watch = client.watch(job_id)
    while True:
        try:
            records.append(next(watch))
        except StopIteration as stop:
            return job_id, records, stop.value


def assert_record_equals_json(record: rpgpe.IterationRecord, line: Dict[str, Any]) -> None:
    """Every deterministic field of `record` equals the CLI's JSON line (client/output/output.cc)."""
    assert record.iteration == line["iteration"]
    assert record.mean_return == line["mean_return"]
    assert record.lambda_ == line["lambda"]
    assert record.baseline == line["baseline"]
    assert record.direction_norm == line["direction_norm"]
    assert record.grad_j_norm == line["grad_j_norm"]
    assert record.v_hat == line["v_hat"]
    assert record.total_steps == line["total_steps"]
    for name in ("eta", "tau", "eta_next", "tau_next"):
        assert getattr(record, name).tolist() == line[name], name
    assert record.test_return == line["test_return"]  # None: null, present


@pytest.fixture
def lq_cluster(cluster: Cluster) -> Cluster:
    cluster.start_worker(threads=1)
    cluster.start_worker(threads=2)
    cluster.wait_for_workers(2)
    return cluster


def test_lq_job_history_equals_cli_history_and_local_run(lq_cluster: Cluster,
                                                         tmp_path: Path) -> None:
    client = lq_cluster.client()
    job_id, watched, final = run_job(lq_cluster, client, name="py-lq", **LQ_KWARGS)

    assert final.state == "succeeded", final
    assert final.done and final.id == job_id and final.name == "py-lq"
    assert final.iteration == final.iterations == 6
    assert [r.iteration for r in watched] == list(range(6))

    history = client.history(job_id)
    assert len(history) == 6
    assert history.iteration.tolist() == list(range(6))
    assert history.iteration.dtype == np.int64 and history.total_steps.dtype == np.int64
    d = history.eta.shape[1]
    assert d > 0
    for name in ("eta", "tau", "eta_next", "tau_next"):
        assert getattr(history, name).shape == (6, d), name
    assert history.direction.shape == (6, 2 * d)
    assert history.returns is not None and history.returns.shape == (6, 8)
    # Tested at iterations 0, 2, 4 (iteration % test_interval == 0), NaN elsewhere.
    assert np.isfinite(history.test_return[[0, 2, 4]]).all()
    assert np.isnan(history.test_return[[1, 3, 5]]).all()

    # The watched records are the history's, field by field (seconds included: the same rows).
    for watched_record, record in zip(watched, history.records):
        assert dataclass_equal(watched_record, record)
    # Rows of the arrays are the records' fields.
    for k, record in enumerate(history.records):
        assert history.mean_return[k] == record.mean_return
        assert history.lambda_[k] == record.lambda_
        assert history.eta[k].tolist() == record.eta.tolist()
        assert history.returns[k].tolist() == record.returns.tolist()
        # mean_return is the mean of the returns, up to the summation order (Eigen's, not
        # ours): two orders of N terms differ by at most (N - 1) u sum|r_i| (u = 2^-53),
        # plus the final division's rounding.
        n = len(record.returns)
        bound = (n - 1) * 2.0**-53 * float(np.abs(record.returns).sum()) / n
        bound += 2.0**-53 * abs(record.mean_return)
        assert abs(record.mean_return - sum_in_order(record.returns) / n) <= bound

    # `rpgpe history JOB --output json` prints the same records.
    cli = lq_cluster.run_cli("history", job_id, "--output", "json", "--coordinator",
                             lq_cluster.address)
    lines = json_lines(cli.stdout)
    assert len(lines) == 6
    for record, line in zip(history.records, lines):
        assert_record_equals_json(record, line)
        assert record.seconds == line["seconds"]

    # `rpgpe local` with the same spec gives the same history (and the trace the returns).
    trace_path = tmp_path / "local.trace"
    local = lq_cluster.run_cli("local", *LQ_FLAGS, "--trace", trace_path, "--output", "json")
    local_lines = json_lines(local.stdout)
    local_records = [line for line in local_lines if line["type"] == "iteration"]
    assert len(local_records) == 6
    for record, line in zip(history.records, local_records):
        assert_record_equals_json(record, line)
    trace = json_lines(trace_path.read_text())
    assert len(trace) == 6
    assert history.returns.tolist() == [t["returns"] for t in trace]
    assert history.direction.tolist() == [t["direction"] for t in trace]
    assert history.baseline.tolist() == [t["baseline"] for t in trace]

    # result() is the local run's final line.
    result = client.result(job_id)
    final_line = local_lines[-1]
    assert final_line["type"] == "result"
    assert result.test_return == final_line["test_return"]
    assert result.eta.tolist() == final_line["eta"]
    assert result.tau.tolist() == final_line["tau"]
    assert result.iterations == final_line["iterations"] == 6
    assert final.result is not None and final.result.test_return == result.test_return

    # status() and list() agree with it.
    status = client.status(job_id)
    assert status.state == "succeeded" and status.iteration == 6
    assert status.eta.tolist() == result.eta.tolist()
    assert status.latest is not None and status.latest.iteration == 5
    assert status.latest.mean_return == history.mean_return[-1]
    assert status.spec["env"]["name"] == "lq" and status.spec["samples"] == 8
    summaries = {s.id: s for s in client.list()}
    assert summaries[job_id].state == "succeeded"
    assert summaries[job_id].env == "lq" and summaries[job_id].name == "py-lq"
    assert summaries[job_id].iteration == summaries[job_id].iterations == 6
    assert summaries[job_id].mean_return == history.mean_return[-1]

    # Watching a finished job replays its records from the asked iteration.
    replay = list(client.watch(job_id, from_iteration=4))
    assert [r.iteration for r in replay] == [4, 5]
    assert dataclass_equal(replay[1], history.records[5])
    # From the start: the client asks for batches (max_records_per_event; the server's side is
    # job_commands_test's) and yields the records one by one, each equal to the history's.
    replay = list(client.watch(job_id, from_iteration=0))
    assert [r.iteration for r in replay] == list(range(6))
    assert all(dataclass_equal(r, h) for r, h in zip(replay, history.records))
    # With tail, from the last records published.
    assert [r.iteration for r in client.watch(job_id, tail=2)] == [4, 5]
    assert [r.iteration for r in client.watch(job_id, tail=0)] == []
    with pytest.raises(rpgpe.InvalidArgumentError, match="tail"):
        list(client.watch(job_id, tail=-1))
    assert client.wait(job_id).state == "succeeded"


def sum_in_order(values: np.ndarray) -> float:
    total = 0.0
    for v in values.tolist():
        total += v
    return total


def dataclass_equal(a: rpgpe.IterationRecord, b: rpgpe.IterationRecord) -> bool:
    for field in a.__dataclass_fields__:
        x, y = getattr(a, field), getattr(b, field)
        if isinstance(x, np.ndarray):
            if x.tolist() != y.tolist():
                return False
        elif x != y:
            return False
    return True


def test_spec_dict_and_keywords_submit_the_same_job(lq_cluster: Cluster) -> None:
    # A dict in protobuf's JSON mapping (a --spec file's contents) with a keyword override,
    # and keywords alone, give the same history.
    client = lq_cluster.client()
    spec = {"env": {"name": "lq"}, "samples": 8, "iterations": 3, "seed": 99,
            "testEpisodes": 2}
    a, _, job_a = run_job(lq_cluster, client, spec=None, env="lq", samples=8, iterations=3,
                          seed=5, test_episodes=2)
    job_b_id = client.submit(spec, seed=5)
    job_b = client.wait(job_b_id)
    assert job_a.state == job_b.state == "succeeded"
    assert job_b.spec["seed"] == "5"  # uint64 is a string in protobuf's JSON mapping
    ha, hb = client.history(a), client.history(job_b_id)
    assert ha.mean_return.tolist() == hb.mean_return.tolist()
    assert ha.eta_next.tolist() == hb.eta_next.tolist()


def test_build_spec_applies_keywords_as_the_cli_applies_flags() -> None:
    spec = rpgpe.build_spec({"env": {"name": "mountain-car", "params": {"max_force": 0.5}}},
                            env="lq", env_params={"noise": 0.25}, policy="mlp", hidden=[4, 3],
                            initial_tau=0.5, lambda_schedule="fixed", lambda0=1e-3,
                            seed=2**64 - 1)
    # --env to another environment drops the parameters of the first (job_flags.cc).
    assert spec.env.name == "lq" and dict(spec.env.params) == {"noise": 0.25}
    assert spec.policy.kind == "mlp" and list(spec.policy.hidden) == [4, 3]
    assert spec.HasField("initial_tau") and spec.initial_tau == 0.5
    assert spec.seed == 2**64 - 1
    assert getattr(spec, "lambda").kind == "fixed"
    assert getattr(spec, "lambda").lambda0 == 1e-3
    # --policy linear drops the mlp fields; a tau vector replaces the scalar.
    spec2 = rpgpe.build_spec(spec, policy="linear", initial_tau=[1.0, 2.0], eta_init="zero")
    assert list(spec2.policy.hidden) == [] and not spec2.policy.HasField("output_tanh_scale")
    assert not spec2.HasField("initial_tau") and list(spec2.initial_tau_vector) == [1.0, 2.0]
    # Numpy scalars are numbers.
    spec3 = rpgpe.build_spec(samples=np.int64(12), discount=np.float64(0.5))
    assert spec3.samples == 12 and spec3.discount == 0.5
    # The field's configuration (issue 17) as the CLI's --method sys-pgpe --sampling symmetric
    # --step clipup --momentum ... --fitness-shaping centered-ranks.
    spec4 = rpgpe.build_spec(env="lq", method="sys-pgpe", sampling="symmetric", step="clipup",
                             learning_rate=0.05, momentum=0.8, max_speed=0.3,
                             tau_learning_rate=0.02, tau_max_change=0.1,
                             fitness_shaping="centered-ranks")
    assert spec4.method == "sys-pgpe" and spec4.fitness_shaping == "centered-ranks"
    assert spec4.step.kind == "clipup" and spec4.step.momentum == 0.8
    assert spec4.step.max_speed == 0.3 and spec4.step.tau_learning_rate == 0.02
    assert spec4.step.tau_max_change == 0.1 and spec4.step.learning_rate == 0.05


def test_keyword_that_does_not_fit_its_field_names_it() -> None:
    with pytest.raises(TypeError, match="unexpected keyword argument 'sample'"):
        rpgpe.build_spec(sample=10)
    with pytest.raises(rpgpe.InvalidArgumentError) as e:
        rpgpe.build_spec(samples=2**31)
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert e.value.message == "samples: must be an integer in [-2147483648, 2147483647], got " \
                              "2147483648"
    with pytest.raises(rpgpe.InvalidArgumentError, match="^INVALID_ARGUMENT: seed: must be an "
                                                         r"integer in \[0, "):
        rpgpe.build_spec(seed=-1)
    with pytest.raises(rpgpe.InvalidArgumentError, match="^INVALID_ARGUMENT: samples: "):
        rpgpe.build_spec(samples="ten")
    with pytest.raises(rpgpe.InvalidArgumentError, match="^INVALID_ARGUMENT: spec: "):
        rpgpe.build_spec({"sample": 10})
    with pytest.raises(rpgpe.InvalidArgumentError, match="^INVALID_ARGUMENT: env_params: "):
        rpgpe.build_spec(env_params=[("noise", 1)])
    # rollout_budget_ms: checked against its range here too (1 ms to 7 days).
    assert rpgpe.build_spec(rollout_budget_ms=300).rollout_budget_ms == 300
    assert rpgpe.build_spec(rollout_budget_ms=604_800_000).HasField("rollout_budget_ms")
    assert not rpgpe.build_spec().HasField("rollout_budget_ms")
    for bad in (0, -5, 604_800_001, 2.5, "300", True):
        with pytest.raises(rpgpe.InvalidArgumentError) as e:
            rpgpe.build_spec(rollout_budget_ms=bad)
        assert e.value.message == ("rollout_budget_ms: must be an integer in [1, 604800000] "
                                   f"(ms), got {bad!r}")


@pytest.mark.parametrize("kwargs,cli_flags,prefix", [
    (dict(env="lq", samples=0), ["--env", "lq", "--samples", "0"], "samples: must be in [1, "),
    (dict(env="lq", iterations=-1), ["--env", "lq", "--iterations", "-1"],
     "iterations: must be in [0, "),
    (dict(env="lq", env_params={"no_such_param": 1.0}),
     ["--env", "lq", "--env-param", "no_such_param=1"], "env.params: unknown parameter"),
    (dict(env="no-such-env"), ["--env", "no-such-env"],
     "env.name: no live worker offers 'no-such-env'; offered: brush, lq, mountain-car"),
    (dict(env="lq", sampling="symmetric", samples=7),
     ["--env", "lq", "--sampling", "symmetric", "--samples", "7"], "samples: must be even"),
    (dict(env="lq", obs_norm="batch"), ["--env", "lq", "--obs-norm", "batch"],
     "obs_norm: unknown 'batch'; accepted: none, running"),
    (dict(env="lq", preset="fast"), ["--env", "lq", "--preset", "fast"],
     "preset: unknown 'fast'; accepted: paper, field"),
])
def test_bad_spec_raises_the_coordinators_field_named_message(
        lq_cluster: Cluster, kwargs: Dict[str, Any], cli_flags: List[str], prefix: str) -> None:
    client = lq_cluster.client()
    with pytest.raises(rpgpe.InvalidArgumentError) as e:
        client.submit(**kwargs)
    assert isinstance(e.value, rpgpe.RpgpeError) and isinstance(e.value, ValueError)
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert e.value.message.startswith(prefix), e.value.message
    # The CLI reports the same message for the same spec.
    cli = lq_cluster.run_cli("submit", *cli_flags, "--coordinator", lq_cluster.address,
                             check=False)
    assert cli.returncode == 2, cli.stderr
    assert str(e.value) in cli.stderr
    assert client.list() == []  # nothing was accepted


def test_unknown_job_is_not_found(client: rpgpe.Client) -> None:
    for call in (client.status, client.history, client.result, client.cancel,
                 lambda job_id: list(client.watch(job_id))):
        with pytest.raises(rpgpe.NotFoundError) as e:
            call("j-404")
        assert e.value.code == grpc.StatusCode.NOT_FOUND
        assert str(e.value) == "NOT_FOUND: job 'j-404' not found"
        assert isinstance(e.value, LookupError)


def wait_for_reason(client: rpgpe.Client, job_id: str) -> Any:
    """The job once its status says why it waits (its thread sets the reason a moment
    after the submit returns)."""
    job = client.status(job_id)
    for _ in range(500):
        if job.reason:
            break
        time.sleep(0.01)
        job = client.status(job_id)
    return job


def test_job_without_workers_waits_then_cancels(cluster: Cluster) -> None:
    client = cluster.client()
    # No worker offers lq: refused, unless the job may wait for one.
    with pytest.raises(rpgpe.InvalidArgumentError) as refused:
        client.submit(env="lq", samples=4, iterations=3)
    assert "env.name: no live worker offers 'lq'" in refused.value.message
    assert "--wait-for-env" in refused.value.message
    job_id = client.submit(env="lq", samples=4, iterations=3, wait_for_env=True)
    job = wait_for_reason(client, job_id)
    assert job.state == "pending", job
    assert "waiting for its environment" in job.reason, job
    with pytest.raises(rpgpe.FailedPreconditionError) as e:
        client.result(job_id)
    assert e.value.code == grpc.StatusCode.FAILED_PRECONDITION
    assert e.value.message.startswith(f"job {job_id} has no result: it is ")
    # A watch that outlives max_seconds says so (the job is still waiting for workers).
    with pytest.raises(rpgpe.RpgpeError) as e:
        list(client.watch(job_id, max_seconds=0.5))
    assert e.value.code == grpc.StatusCode.DEADLINE_EXCEEDED
    assert e.value.message == f"watch of {job_id}: not final after 0.5 s (max_seconds)"
    cancelled = client.cancel(job_id)
    assert cancelled.state == "cancelled" and cancelled.done
    # A watch of a cancelled job ends at once, with no records and the final job.
    watch = client.watch(job_id)
    with pytest.raises(StopIteration) as stop:
        next(watch)
    assert stop.value.value.state == "cancelled"
    assert client.wait(job_id).state == "cancelled"
    assert [(s.id, s.state) for s in client.list()] == [(job_id, "cancelled")]
    assert len(client.history(job_id)) == 0
    empty = client.history(job_id)
    assert empty.eta.shape == (0, 0) and empty.returns is None


def test_workers_and_envs_list_the_catalog(lq_cluster: Cluster) -> None:
    client = lq_cluster.client()
    workers = sorted(client.workers(), key=lambda w: w.name)
    assert [w.name for w in workers] == ["test-worker-0", "test-worker-1"]
    assert [w.threads for w in workers] == [1, 2]
    assert all(not w.quarantined for w in workers)
    assert all(any(e.startswith("lq@") for e in w.environments) for w in workers)
    assert client.quarantined() == []

    # The catalog is what the workers' build computes in process (`rpgpe envs --local`),
    # every field of every descriptor, both workers in each offer.
    offers = {o.environment.name: o for o in client.envs()}
    local = lq_cluster.run_cli("envs", "--local", "--output", "json")
    local_offers = {o["environment"]["name"]: o["environment"]
                    for o in json.loads(local.stdout)["items"]}
    assert sorted(offers) == sorted(local_offers)
    for name, offer in offers.items():
        assert sorted(offer.worker_names) == ["test-worker-0", "test-worker-1"]
        assert sorted(offer.worker_ids) == sorted(w.worker_id for w in workers)
        assert_descriptor_equals_json(offer.environment, local_offers[name])
        for worker in workers:
            assert f"{name}@{offer.environment.version}" in worker.environments
    assert offers["lq"].environment.state_dim == offers["lq"].environment.action_dim == 1


def assert_descriptor_equals_json(d: rpgpe.EnvironmentDescriptor, j: Dict[str, Any]) -> None:
    """`d` equals a descriptor in the CLI's JSON (docs/cli-output.md: proto field names, every
    field present, an infinite bound null, rbf centres as arrays)."""
    assert d.name == j["name"] and d.version == j["version"]
    assert d.description == j["description"]
    assert d.fingerprint == j["fingerprint"]
    assert d.state_dim == j["state_dim"] and d.action_dim == j["action_dim"]
    assert d.default_horizon == j["default_horizon"]
    assert d.default_discount == j["default_discount"]
    assert d.default_features == j["default_features"]
    assert d.default_bias == j["default_bias"]
    assert d.observation_low.tolist() == j["observation_low"]
    assert d.observation_high.tolist() == j["observation_high"]
    assert [c.tolist() for c in d.default_rbf_centers] == j["default_rbf_centers"]
    params = j["params"]
    assert len(d.params) == len(params)
    for p, q in zip(d.params, params):
        assert p.name == q["name"] and p.doc == q["doc"]
        assert p.default == q["default_value"]
        assert p.min == (-math.inf if q["min"] is None else q["min"])
        assert p.max == (math.inf if q["max"] is None else q["max"])
        assert p.min_exclusive == q["min_exclusive"]
        assert p.max_exclusive == q["max_exclusive"]


def test_unreachable_coordinator_is_unavailable() -> None:
    client = rpgpe.Client("127.0.0.1:1", timeout=0.2 * SLOWDOWN)
    with pytest.raises(rpgpe.UnavailableError) as e:
        client.list()
    assert e.value.code == grpc.StatusCode.UNAVAILABLE
    assert e.value.message.startswith("cannot reach coordinator at 127.0.0.1:1 (")
    assert isinstance(e.value, ConnectionError)
    with pytest.raises(rpgpe.UnavailableError):
        list(client.watch("j-1", reconnect_seconds=0))
    client.close()


def test_the_coordinators_own_unavailable_is_its_words_not_unreachable() -> None:
    # proto/grpc_status.h: kServerUnavailablePrefix; client/coordinator_client.cc does the same.
    from rpgpe.errors import SERVER_UNAVAILABLE_PREFIX, from_rpc_error

    class Failed(grpc.RpcError):
        def __init__(self, code: grpc.StatusCode, details: str) -> None:
            self._code, self._details = code, details

        def code(self) -> grpc.StatusCode:
            return self._code

        def details(self) -> str:
            return self._details

    own = SERVER_UNAVAILABLE_PREFIX + "job store 'x.db': database or disk is full"
    e = from_rpc_error(Failed(grpc.StatusCode.UNAVAILABLE, own), "127.0.0.1:5")
    assert isinstance(e, rpgpe.UnavailableError)
    assert e.message == own
    gone = from_rpc_error(Failed(grpc.StatusCode.UNAVAILABLE, "failed to connect"), "127.0.0.1:5")
    assert gone.message == "cannot reach coordinator at 127.0.0.1:5 (UNAVAILABLE: failed to connect)"


def test_connection_arguments_are_checked(tmp_path: Path) -> None:
    for address in ("nohost", "127.0.0.1:0", "127.0.0.1:99999", ":50051", ""):
        with pytest.raises(rpgpe.InvalidArgumentError, match="^INVALID_ARGUMENT: address: must "
                                                             r"be HOST:PORT with a port in \[1, "):
            rpgpe.Client(address)
    with pytest.raises(rpgpe.InvalidArgumentError, match="timeout: must be"):
        rpgpe.Client("127.0.0.1:5", timeout=0)
    # A token is not sent in plaintext beyond loopback.
    with pytest.raises(rpgpe.InvalidArgumentError, match="10.1.2.3:50051 is not a loopback"):
        rpgpe.Client("10.1.2.3:50051", token="t")
    rpgpe.Client("127.9.9.9:50051", token="t").close()
    with pytest.raises(rpgpe.InvalidArgumentError, match="token: must be printable ASCII"):
        rpgpe.Client("127.0.0.1:5", token="two words")
    empty = tmp_path / "empty"
    empty.write_text("\n")
    with pytest.raises(rpgpe.InvalidArgumentError, match="holds an empty token"):
        rpgpe.Client("127.0.0.1:5", token_file=str(empty))
    not_pem = tmp_path / "ca.pem"
    not_pem.write_text("hello")
    with pytest.raises(rpgpe.InvalidArgumentError, match="tls.ca: .* is not PEM"):
        rpgpe.Client("127.0.0.1:5", tls=rpgpe.TlsOptions(ca=str(not_pem)))
    with pytest.raises(rpgpe.InvalidArgumentError, match="tls.cert and tls.key: give both"):
        rpgpe.Client("127.0.0.1:5", tls=rpgpe.TlsOptions(cert=str(not_pem)))


# ------------------------------------------------------------------ token and TLS


def make_pki(directory: Path) -> Path:
    """A CA, a leaf for the coordinator and workers, one for the client, a stranger's CA
    and leaf, and a token (tests/security_test.cc: MakePki)."""
    script = r"""set -e
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$1" 2>/dev/null; }
ca() { key "$1.key"; openssl req -x509 -new -key "$1.key" -out "$1.pem" -days 2 -subj "/CN=$1" 2>/dev/null; }
leaf() {
  key "$2.key"
  openssl req -new -key "$2.key" -out "$2.csr" -subj "/CN=$2" 2>/dev/null
  printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n' > "$2.ext"
  openssl x509 -req -in "$2.csr" -CA "$1.pem" -CAkey "$1.key" -CAcreateserial -out "$2.pem" -days 2 -extfile "$2.ext" 2>/dev/null
}
ca cluster-ca
leaf cluster-ca node
leaf cluster-ca client
ca other-ca
leaf other-ca intruder
printf 'the-right-token\n' > token
"""
    directory.mkdir(parents=True, exist_ok=True)
    subprocess.run(["/bin/sh", "-c", script], cwd=directory, check=True)
    return directory


def test_token_is_sent_and_checked(make_cluster, tmp_path: Path) -> None:
    pki = make_pki(tmp_path / "pki")
    token_file = str(pki / "token")
    cluster = make_cluster(coordinator_flags=["--auth-token-file", token_file],
                           client_options={"token_file": token_file})
    cluster.start_worker(extra_flags=["--auth-token-file", token_file])
    cluster.wait_for_workers(1)
    client = cluster.client()
    job_id, records, job = run_job(cluster, client, env="lq", samples=4, iterations=2)
    assert job.state == "succeeded" and len(records) == 2
    assert cluster.client(token_file=None, token="the-right-token").status(job_id).done

    with pytest.raises(rpgpe.UnauthenticatedError) as e:
        cluster.client(token_file=None, token="").list()
    assert e.value.code == grpc.StatusCode.UNAUTHENTICATED
    assert e.value.message == "missing bearer token (authorization metadata)"
    with pytest.raises(rpgpe.UnauthenticatedError, match="invalid bearer token"):
        cluster.client(token_file=None, token="the-wrong-token").list()
    with pytest.raises(rpgpe.UnauthenticatedError, match="invalid bearer token"):
        list(cluster.client(token_file=None, token="the-wrong-token").watch(job_id))


def test_token_from_environment(make_cluster, tmp_path: Path, monkeypatch) -> None:
    pki = make_pki(tmp_path / "pki")
    cluster = make_cluster(coordinator_flags=["--auth-token-file", str(pki / "token")])
    monkeypatch.setenv("RPGPE_AUTH_TOKEN", " the-right-token \n")
    assert cluster.client().list() == []
    monkeypatch.setenv("RPGPE_AUTH_TOKEN", "nope")
    with pytest.raises(rpgpe.UnauthenticatedError):
        cluster.client().list()


def test_mutual_tls(make_cluster, tmp_path: Path) -> None:
    pki = make_pki(tmp_path / "pki")
    node = ["--tls-cert", pki / "node.pem", "--tls-key", pki / "node.key", "--tls-ca",
            pki / "cluster-ca.pem"]
    tls = rpgpe.TlsOptions(ca=str(pki / "cluster-ca.pem"), cert=str(pki / "client.pem"),
                           key=str(pki / "client.key"))
    cluster = make_cluster(coordinator_flags=[*map(str, node), "--mtls"],
                           client_options={"tls": tls})
    cluster.start_worker(extra_flags=[*map(str, node)])
    cluster.wait_for_workers(1)
    client = cluster.client()
    job_id, records, job = run_job(cluster, client, env="lq", samples=4, iterations=2)
    assert job.state == "succeeded" and len(records) == 2
    # The name in the certificate can be given explicitly (DNS:localhost is in it).
    named = rpgpe.TlsOptions(ca=tls.ca, cert=tls.cert, key=tls.key, server_name="localhost")
    assert cluster.client(tls=named).status(job_id).state == "succeeded"

    # No client certificate, a client certificate from another CA, a server the client does
    # not trust, or plaintext: no call gets through.
    failures = [
        rpgpe.TlsOptions(ca=tls.ca),
        rpgpe.TlsOptions(ca=tls.ca, cert=str(pki / "intruder.pem"),
                         key=str(pki / "intruder.key")),
        rpgpe.TlsOptions(ca=str(pki / "other-ca.pem"), cert=tls.cert, key=tls.key),
        None,
    ]
    for options in failures:
        with pytest.raises(rpgpe.UnavailableError):
            cluster.client(tls=options, timeout=1.0 * SLOWDOWN).list()


def test_history_pages_and_field_mask(lq_cluster: Cluster) -> None:
    """A 25-iteration history read 10 records a page comes in exactly 3 pages (10, 10, 5)
    with tokens between them, and equals the one-page read; a field mask drops the
    vectors; bad tokens, sizes and masks are INVALID_ARGUMENT naming the field."""
    client = lq_cluster.client()
    job_id, _, final = run_job(lq_cluster, client, **dict(LQ_KWARGS, iterations=25))
    assert final.state == "succeeded", final
    # The resolved spec says which records keep their vectors: all, for lq's small d.
    assert final.spec["record_vectors"] == "all"

    stub = client._stub  # the raw pages
    request = rpgpe.client.pb.GetHistoryRequest(job_id=job_id, page_size=10)
    pages = []
    while True:
        response = stub.GetHistory(request, timeout=10 * SLOWDOWN)
        pages.append(([r.iteration for r in response.records], response.next_page_token))
        if not response.next_page_token:
            break
        request.page_token = response.next_page_token
    assert [p[0] for p in pages] == [list(range(0, 10)), list(range(10, 20)),
                                    list(range(20, 25))]
    assert pages[0][1] and pages[1][1] and not pages[2][1]

    whole = client.records(job_id)
    paged = list(client.iter_records(job_id, page_size=10))
    assert [r.iteration for r in whole] == list(range(25))
    assert len(paged) == 25
    for a, b in zip(whole, paged):
        assert dataclass_equal(a, b)
    tail = list(client.iter_records(job_id, from_iteration=22, page_size=2))
    assert [r.iteration for r in tail] == [22, 23, 24]
    assert all(dataclass_equal(a, b) for a, b in zip(whole[22:], tail))

    # Learning-curve fields only: no vectors, the scalars asked for, the rest at defaults.
    curve = client.history(job_id, fields=["mean_return", "test_return"])
    assert curve.iteration.tolist() == list(range(25))
    assert curve.mean_return.tolist() == [r.mean_return for r in whole]
    assert np.array_equal(curve.test_return,
                          np.array([np.nan if r.test_return is None else r.test_return
                                    for r in whole]), equal_nan=True)
    assert curve.eta.shape == (25, 0) and curve.direction.shape == (25, 0)
    assert curve.returns is None
    assert all(r.baseline == 0.0 and r.total_steps == 0 for r in curve.records)

    with pytest.raises(rpgpe.InvalidArgumentError, match="read_mask: unknown IterationRecord "
                       "field 'mean'; accepted: iteration, eta, tau"):
        client.records(job_id, fields=["mean"])
    for token in ("x", "-1", "1.5", "99999999999999999999"):
        bad = rpgpe.client.pb.GetHistoryRequest(job_id=job_id, page_token=token)
        with pytest.raises(grpc.RpcError) as e:
            stub.GetHistory(bad, timeout=10 * SLOWDOWN)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert e.value.details().startswith("page_token: "), e.value.details()
    with pytest.raises(rpgpe.InvalidArgumentError, match="page_size: must be in"):
        list(client.iter_records(job_id, page_size=10001))


def test_record_vectors_is_sent_and_resolved(lq_cluster: Cluster) -> None:
    client = lq_cluster.client()
    assert rpgpe.build_spec(env="lq", record_vectors="every:4").record_vectors == "every:4"
    job_id = client.submit(**dict(LQ_KWARGS, iterations=2, record_vectors="every:4"))
    assert client.status(job_id).spec["record_vectors"] == "every:4"
    with pytest.raises(rpgpe.InvalidArgumentError,
                       match="^INVALID_ARGUMENT: record_vectors: unknown 'sometimes'"):
        client.submit(**dict(LQ_KWARGS, record_vectors="sometimes"))
