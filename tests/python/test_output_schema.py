"""Every `rpgpe ... --output json` against docs/output-schema.json, on a real cluster.

A coordinator and one C++ worker on 127.0.0.1 (ephemeral port, conftest.py); every command
that has `--output json` runs against them (or in process: local, evaluate, envs --local) and
each object or line it prints is validated with jsonschema against the schema's entry for the
command ($defs/<command>, docs/cli-output.md). The dialect's rules are checked on the values
too (numbers are numbers, states lower-case, null where there is no value), `--output csv`
of history and list is parsed back with the csv module, and the list filters and the watch
progress are exercised. The schema must reject what the old dialect printed (a string
iteration, "JOB_STATE_SUCCEEDED", a missing key): the test can fail.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import re
import time
from pathlib import Path
from typing import Any, Dict, List

import jsonschema
import pytest
import rpgpe

from conftest import SOURCE_DIR, Cluster

SCHEMA = json.loads((SOURCE_DIR / "docs" / "output-schema.json").read_text())

# test_return is measured at iterations 0 and 2 of 4 (test_interval 2): set and null both occur.
LQ_FLAGS = ["--env", "lq", "--samples", "6", "--iterations", "4", "--seed", "7",
            "--test-episodes", "3", "--test-interval", "2", "--method", "r-pgpe-ob"]
STATES = ["pending", "waiting_for_workers", "running", "succeeded", "failed", "cancelled"]


def validator(command: str) -> jsonschema.Draft202012Validator:
    """A validator of $defs/<command> (the root document kept, so that its $refs resolve)."""
    schema = copy.deepcopy(SCHEMA)
    del schema["anyOf"]
    schema["$ref"] = f"#/$defs/{command}"
    return jsonschema.Draft202012Validator(schema)


def check(command: str, value: Any) -> Any:
    validator(command).validate(value)
    return value


def one_object(stdout: str) -> Dict[str, Any]:
    lines = [line for line in stdout.splitlines() if line.strip()]
    assert len(lines) == 1, stdout
    return json.loads(lines[0])


def json_lines(stdout: str) -> List[Dict[str, Any]]:
    lines = [json.loads(line) for line in stdout.splitlines() if line.strip()]
    assert lines, "no output"
    return lines


def no_seconds(line: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in line.items() if k != "seconds"}


@pytest.fixture
def lq(cluster: Cluster) -> Cluster:
    cluster.start_worker(threads=1)
    cluster.wait_for_workers(1)
    return cluster


def test_every_command_matches_the_schema(lq: Cluster, tmp_path: Path) -> None:
    def cli(*args: Any, check_exit: bool = True):
        return lq.run_cli(*args, "--coordinator", lq.address, check=check_exit)

    validator("submit").check_schema(SCHEMA)

    # submit, watch (the whole history), status, result, history, list.
    submitted = check("submit", one_object(
        cli("submit", *LQ_FLAGS, "--name", 'lq, "quoted"', "--output", "json").stdout))
    job_id = submitted["id"]
    watch = json_lines(cli("watch", job_id, "--from", "0", "--output", "json").stdout)
    for line in watch:
        check("watch_line", line)
    # Iterations in order (a state change, e.g. to running, may come between), then the
    # final state and the result.
    assert [line["type"] for line in watch[-2:]] == ["state", "result"], watch
    assert {line["type"] for line in watch[:-2]} <= {"iteration", "state"}, watch
    records = [line for line in watch if line["type"] == "iteration"]
    assert [line["iteration"] for line in records] == [0, 1, 2, 3]
    final_state, final_result = watch[-2], watch[-1]
    assert final_state["state"] == "succeeded" and final_state["id"] == job_id
    assert final_state["iteration"] == final_state["iterations"] == 4
    # Tested at 0 and 2 only: null, not absent and not 0, elsewhere.
    assert [line["test_return"] is None for line in records] == [False, True, False, True]

    status = check("status", one_object(cli("status", job_id, "--output", "json").stdout))
    assert status["state"] == "succeeded" and status["iteration"] == 4
    assert isinstance(status["iteration"], int) and isinstance(status["spec"]["seed"], int)
    assert status["spec"]["seed"] == 7 and status["spec"]["samples"] == 6
    assert status["spec"]["environment"]["name"] == "lq"
    assert status["latest"]["iteration"] == 3 and status["latest"]["test_return"] is None
    assert status["name"] == 'lq, "quoted"'

    result = check("result_command", one_object(cli("result", job_id, "--output", "json").stdout))
    # The same result everywhere, but only `rpgpe result` carries the best test's vectors (a
    # status keeps its size: docs/cli.md, "Best so far").
    assert len(result["best"]["eta"]) == len(result["eta"]) == 1
    scalars = dict(result, best={k: result["best"][k] for k in ("iteration", "test_return")})
    assert scalars == final_result == status["result"]
    assert status["best"] == scalars["best"]

    history = json_lines(cli("history", job_id, "--output", "json").stdout)
    for line in history:
        check("history_line", line)
        check("iteration", line)
    assert history == records  # seconds included: the same stored records

    # `rpgpe local` prints the same iteration lines (seconds aside) and the same result.
    local = json_lines(lq.run_cli("local", *LQ_FLAGS, "--output", "json").stdout)
    for line in local:
        check("local_line", line)
    assert [line["type"] for line in local] == ["iteration"] * 4 + ["result"]
    assert [no_seconds(line) for line in local[:4]] == [no_seconds(line) for line in history]
    assert local[4] == result

    fields = json_lines(cli("history", job_id, "--fields", "mean_return,test_return",
                            "--output", "json").stdout)
    for line in fields:
        check("history_fields_line", line)
    assert [sorted(line) for line in fields] == [
        ["iteration", "mean_return", "test_return", "type"]] * 4
    assert [line["mean_return"] for line in fields] == [line["mean_return"] for line in history]
    assert [line["test_return"] for line in fields] == [line["test_return"] for line in history]

    # history --output csv: a header and one row per iteration; the numbers are the JSON's.
    rows = list(csv.DictReader(io.StringIO(cli("history", job_id, "--output", "csv").stdout)))
    assert len(rows) == 4
    for row, line in zip(rows, history):
        assert int(row["iteration"]) == line["iteration"]
        assert float(row["mean_return"]) == line["mean_return"]
        assert float(row["direction_norm"]) == line["direction_norm"]
        assert int(row["total_steps"]) == line["total_steps"]
        assert (row["test_return"] == "") == (line["test_return"] is None)
        if line["test_return"] is not None:
            assert float(row["test_return"]) == line["test_return"]
        assert int(row["dim"]) == len(line["tau"])
        assert float(row["tau_min"]) == min(line["tau"])
        assert float(row["tau_max"]) == max(line["tau"])

    # A job that waits for an environment no worker offers: not started, so its list entry
    # has no mean or test return (null in JSON, empty in CSV, "-" in text).
    waiting = one_object(cli("submit", "--env", "no-such-env", "--wait-for-env", "--name",
                             "waiter", "--output", "json").stdout)["id"]
    waiting_status = check("status", one_object(cli("status", waiting, "--output",
                                                     "json").stdout))
    assert waiting_status["state"] in ("pending", "waiting_for_workers")
    assert waiting_status["latest"] is None and waiting_status["result"] is None
    assert waiting_status["spec"]["environment"] is None

    listing = check("list", one_object(cli("list", "--output", "json").stdout))
    by_id = {item["id"]: item for item in listing["items"]}
    assert [item["id"] for item in listing["items"]] == [job_id, waiting]
    assert by_id[job_id]["state"] == "succeeded"
    assert by_id[job_id]["mean_return"] == history[-1]["mean_return"]
    assert by_id[job_id]["test_return"] == result["test_return"]
    assert by_id[waiting]["mean_return"] is None and by_id[waiting]["test_return"] is None

    text = cli("list").stdout.splitlines()
    assert "TEST RETURN" in text[0]
    waiting_row = next(line for line in text if line.startswith(waiting + " "))
    assert waiting_row.split()[-3:] == ["-", "-", "waiter"], waiting_row

    rows = list(csv.DictReader(io.StringIO(cli("list", "--output", "csv").stdout)))
    assert [row["id"] for row in rows] == [job_id, waiting]
    assert rows[0]["name"] == 'lq, "quoted"'  # RFC 4180 quoting parsed back
    assert float(rows[0]["mean_return"]) == history[-1]["mean_return"]
    assert rows[1]["mean_return"] == "" and rows[1]["test_return"] == ""

    # Filters: --state (validated), --name (substring or glob), --limit (the newest N).
    def listed(*args: str) -> List[str]:
        out = check("list", one_object(cli("list", *args, "--output", "json").stdout))
        return [item["id"] for item in out["items"]]

    assert listed("--state", "succeeded") == [job_id]
    assert listed("--state", "succeeded,pending,waiting_for_workers") == [job_id, waiting]
    assert listed("--state", "failed") == []
    assert listed("--name", "quoted") == [job_id]
    assert listed("--name", "wait*") == [waiting]
    assert listed("--name", "ait") == [waiting]
    assert listed("--name", "ait*") == []  # a glob matches the whole name
    assert listed("--limit", "1") == [waiting]
    assert listed("--limit", "5") == [job_id, waiting]
    bad = cli("list", "--state", "JOB_STATE_SUCCEEDED", check_exit=False)
    assert bad.returncode == 2, bad
    assert "--state" in bad.stderr and "succeeded" in bad.stderr and "pending" in bad.stderr
    bad = cli("list", "--limit", "0", check_exit=False)
    assert bad.returncode == 2 and "--limit" in bad.stderr, bad
    bad = cli("list", "--output", "xml", check_exit=False)
    assert bad.returncode == 2 and "text, json, csv" in bad.stderr, bad
    bad = cli("status", job_id, "--output", "csv", check_exit=False)
    assert bad.returncode == 2 and "text, json" in bad.stderr, bad

    # cancel, and a watch of the cancelled job: its state line only.
    cancelled = check("cancel", one_object(cli("cancel", waiting, "--output", "json").stdout))
    assert cancelled == {"id": waiting, "state": "cancelled"}
    watch = json_lines(cli("watch", waiting, "--output", "json", check_exit=False).stdout)
    for line in watch:
        check("watch_line", line)
    assert watch[-1]["type"] == "state" and watch[-1]["state"] == "cancelled"

    # resume (the cancelled job, back to pending), fork (a new job continuing job_id's
    # distribution at its last iteration), delete (a finished job; gone afterwards).
    resumed = check("resume", one_object(cli("resume", waiting, "--output", "json").stdout))
    assert resumed["id"] == waiting and resumed["state"] in ("pending", "waiting_for_workers")
    assert resumed["forked_from"] == "" and resumed["first_iteration"] == 0
    cli("cancel", waiting)
    fork = check("fork", one_object(cli("fork", job_id, "--iterations", "2", "--output",
                                        "json").stdout))
    assert fork["forked_from"] == job_id and fork["first_iteration"] == 4
    assert fork["iterations"] == 6 and fork["id"] != job_id
    cli("watch", fork["id"], "--output", "json")
    fork_status = check("status", one_object(cli("status", fork["id"], "--output",
                                                 "json").stdout))
    assert fork_status["state"] == "succeeded" and fork_status["iteration"] == 6
    fork_history = json_lines(cli("history", fork["id"], "--output", "json").stdout)
    for line in fork_history:
        check("history_line", line)
    assert [line["iteration"] for line in fork_history] == [4, 5]
    deleted = check("delete", one_object(cli("delete", fork["id"], "--output", "json").stdout))
    assert deleted == {"id": fork["id"], "deleted": True}
    gone = cli("status", fork["id"], check_exit=False)
    assert gone.returncode == 1 and "NOT_FOUND" in gone.stderr, gone

    # workers, envs (the coordinator's catalog, one of its environments, the local one).
    workers = check("workers", one_object(cli("workers", "--output", "json").stdout))
    assert [w["name"] for w in workers["items"]] == ["test-worker-0"]
    assert workers["items"][0]["quarantined_until_unix_ms"] is None
    assert workers["quarantined"] == []
    envs = check("envs", one_object(cli("envs", "--output", "json").stdout))
    assert "lq" in [o["environment"]["name"] for o in envs["items"]]
    one = check("envs", one_object(cli("envs", "lq", "--output", "json").stdout))
    assert [o["environment"]["name"] for o in one["items"]] == ["lq"]
    local_envs = check("envs", one_object(lq.run_cli("envs", "--local", "--output",
                                                     "json").stdout))
    local_lq = next(o for o in local_envs["items"] if o["environment"]["name"] == "lq")
    assert local_lq["environment"] == one["items"][0]["environment"]

    theta = ",".join(["0.5"] * len(history[0]["eta"]))
    evaluate = check("evaluate", one_object(lq.run_cli(
        "evaluate", "--env", "lq", "--theta", theta, "--episodes", "3", "--output",
        "json").stdout))
    assert evaluate["episodes"] == 3 and isinstance(evaluate["mean_return"], float)


def test_workers_with_a_quarantine_and_its_release(make_cluster) -> None:
    # One failed chunk quarantines: a worker whose every chunk fails is quarantined by the
    # job's first iteration; the honest worker finishes the job.
    cluster = make_cluster(coordinator_flags=["--quarantine-after", "1"])
    cluster.start_worker(threads=1, name="honest")
    cluster.start_worker(binary="rpgpe-faulty-worker", name="faulty",
                         extra_flags=["--fault", "error", "--fault-probability", "1"])
    cluster.wait_for_workers(2)

    def cli(*args: Any):
        return cluster.run_cli(*args, "--coordinator", cluster.address)

    job_id = one_object(cli("submit", *LQ_FLAGS, "--output", "json").stdout)["id"]
    cli("watch", job_id)
    workers = check("workers", one_object(cli("workers", "--output", "json").stdout))
    assert [q["identity"] for q in workers["quarantined"]], workers
    faulty = next(w for w in workers["items"] if w["name"] == "faulty")
    assert faulty["quarantined"] is True and isinstance(faulty["quarantined_until_unix_ms"], int)
    assert faulty["chunks_failed"] >= 1 and faulty["quarantine_reason"] != ""
    assert workers["quarantined"][0]["identity"] == faulty["identity"]
    released = check("workers_release", one_object(
        cli("workers", "--release", faulty["identity"], "--output", "json").stdout))
    assert released == {"released": [faulty["identity"]]}
    after = check("workers", one_object(cli("workers", "--output", "json").stdout))
    assert after["quarantined"] == []


def test_watch_text_starts_at_the_latest_iteration_with_progress(lq: Cluster) -> None:
    job_id = one_object(lq.run_cli("submit", *LQ_FLAGS, "--output", "json", "--coordinator",
                                   lq.address).stdout)["id"]
    full = lq.run_cli("watch", job_id, "--from", "0", "--coordinator", lq.address).stdout
    iteration_lines = [line for line in full.splitlines() if line.startswith("iter")]
    assert len(iteration_lines) == 4, full
    for k, line in enumerate(iteration_lines):
        assert re.match(rf"iter +{k} .*\[{k + 1}/4\]  elapsed \d+(s|m\d\ds)  it/s ", line), line
    # By default a watch starts at the latest record: a finished job shows its last one.
    latest = lq.run_cli("watch", job_id, "--coordinator", lq.address).stdout
    assert [line.split()[1] for line in latest.splitlines() if line.startswith("iter")] == ["3"]
    assert f"job {job_id}: succeeded" in latest


def test_a_normalized_jobs_iteration_lines_carry_its_normalizer(lq: Cluster) -> None:
    def cli(*args: Any) -> str:
        return lq.run_cli(*args, "--coordinator", lq.address).stdout

    job_id = one_object(cli("submit", *LQ_FLAGS, "--obs-norm", "running", "--output",
                            "json"))["id"]
    watched = [line for line in json_lines(cli("watch", job_id, "--from", "0", "--output",
                                               "json"))
               if line["type"] == "iteration"]
    history = json_lines(cli("history", job_id, "--output", "json"))
    fields = json_lines(cli("history", job_id, "--fields", "obs_mean,obs_std", "--output",
                            "json"))
    assert [line["iteration"] for line in history] == [0, 1, 2, 3]
    for line in watched:
        check("watch_line", line)
    for line, narrow in zip(history, fields):
        check("history_line", line)
        # The normalizer the iteration used: the same as --fields names it, state_dim each.
        assert line["obs_mean"] == narrow["obs_mean"] and line["obs_std"] == narrow["obs_std"]
        assert len(line["obs_mean"]) == len(line["obs_std"]) >= 1
        assert all(std > 0 for std in line["obs_std"])
    assert watched == history
    # Iteration 0 uses the normalizer's start (nothing counted yet); later ones what was seen.
    assert history[1]["obs_mean"] != history[0]["obs_mean"]


def test_schema_rejects_the_old_dialect() -> None:
    good = {"type": "iteration", "iteration": 3, "mean_return": -1.5, "lambda": 1e-6,
            "baseline": -1.25, "direction_norm": 2.0, "grad_j_norm": 1.0, "v_hat": 0.5,
            "total_steps": 40, "test_return": None, "seconds": 0.01, "eta": [0.1],
            "tau": [1.0], "eta_next": [0.2], "tau_next": [0.9]}
    check("history_line", good)
    check("local_line", good)
    bad = [
        dict(good, iteration="3"),  # protobuf's JSON mapping of an int64
        dict(good, total_steps="40"),
        dict(good, test_return="none"),
        {k: v for k, v in good.items() if k != "test_return"},  # a dropped field
        dict(good, type="record"),
        dict(good, extra=1),
    ]
    for value in bad:
        with pytest.raises(jsonschema.ValidationError):
            check("history_line", value)
    check("history_fields_line", {"type": "iteration", "iteration": 3, "test_return": None})
    with pytest.raises(jsonschema.ValidationError):
        check("history_fields_line", {"type": "iteration", "iteration": "3"})
    summary = {"id": "j-1", "name": "", "state": "succeeded", "iteration": 50,
               "iterations": 50, "env": "lq", "method": "pgpe", "mean_return": -1.0,
               "test_return": None, "error": "", "best_test_return": None,
               "best_iteration": None}
    check("list", {"items": [summary]})
    check("list", {"items": [dict(summary, best_test_return=-0.5, best_iteration=40)]})
    for value in (dict(summary, state="JOB_STATE_SUCCEEDED"), dict(summary, iteration="50"),
                  dict(summary, mean_return=None, iterations=None)):
        with pytest.raises(jsonschema.ValidationError):
            check("list", {"items": [value]})
    with pytest.raises(jsonschema.ValidationError):
        check("list", summary)  # a bare line, not {"items": [...]}
    with pytest.raises(jsonschema.ValidationError):
        check("watch_line", {"type": "state", "id": "j-1", "state": "done", "iteration": 1,
                             "iterations": 1, "error": "", "reason": ""})


def test_an_operators_quarantine_and_eviction_from_the_cli_and_the_sdk(make_cluster) -> None:
    # Issue 27: an operator quarantines or evicts a worker (CLI and SDK); the evicted worker's
    # reconnects stay quarantined; a job pinned to a fingerprint runs on the workers offering it.
    cluster = make_cluster()
    cluster.start_worker(threads=1, name="honest")
    cluster.start_worker(binary="rpgpe-faulty-worker", name="suspect",
                         extra_flags=["--fault", "honest"])
    cluster.wait_for_workers(2)

    def cli(*args: Any):
        return cluster.run_cli(*args, "--coordinator", cluster.address)

    def suspect():
        return next(w for w in client.workers() if w.name == "suspect")

    client = cluster.client()
    quarantined = check("workers_quarantine", one_object(cli(
        "workers", "--quarantine", suspect().worker_id, "--reason", "looks odd", "--output",
        "json").stdout))
    assert quarantined == {"quarantined": "suspect@127.0.0.1", "evicted": False}
    assert suspect().quarantined and "by an operator: looks odd" in suspect().quarantine_reason
    assert client.release("suspect@127.0.0.1") == ["suspect@127.0.0.1"]
    assert client.quarantine(suspect().worker_id, reason="sdk", duration_ms=60000) == \
        "suspect@127.0.0.1"
    assert client.release(suspect().worker_id) == ["suspect@127.0.0.1"]
    evicted_id = suspect().worker_id
    assert client.evict(evicted_id, reason="gone") == "suspect@127.0.0.1"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        back = [w for w in client.workers() if w.name == "suspect"]
        if back and back[0].worker_id != evicted_id:
            break
        time.sleep(0.1)
    assert back and back[0].worker_id != evicted_id and back[0].quarantined, back
    with pytest.raises(rpgpe.NotFoundError, match="worker: no live worker has the id"):
        client.evict("w-nobody")
    with pytest.raises(rpgpe.InvalidArgumentError, match="duration_ms"):
        client.quarantine("someone@10.0.0.1", duration_ms=-1)
    bad = cluster.run_cli("workers", "--reason", "why", "--coordinator", cluster.address,
                          check=False)
    assert bad.returncode == 2 and "--reason, --for-ms: only with --quarantine or --evict" in \
        bad.stderr

    honest = next(w for w in client.workers() if w.name == "honest")
    assert honest.probation_remaining == 3 and not honest.quarantined
    offer = next(o for o in client.envs() if o.environment.name == "lq")
    assert "honest@127.0.0.1" in offer.identities and offer.environment.digest.startswith("d1:")
    job_id = client.submit(env="lq", samples=4, iterations=2, test_episodes=2,
                           env_fingerprint=offer.environment.fingerprint)
    job = client.wait(job_id)
    assert job.state == "succeeded", job
    with pytest.raises(rpgpe.InvalidArgumentError, match="env.fingerprint"):
        client.submit(env="lq", env_fingerprint="not-a-fingerprint")
