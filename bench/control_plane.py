#!/usr/bin/env python3
"""Control-plane benchmarks of issue 13: watchers, queued jobs, status latency.

    bench/control_plane.py [--bin build/bin] [--python VENV_PYTHON] [--quick]
                           [--repeats R] [--output FILE.md]
                           [all|watchers|queued|status|loadtest ...]

Every measurement starts the real binaries of --bin on 127.0.0.1 with
ephemeral ports (--listen 127.0.0.1:0 --port-file) and a fresh job store in a
temporary directory, and stops them (SIGTERM, then SIGKILL after 30 s) before
the next one. Each figure is the median of --repeats runs (default 1; the
issue asks for 5 where noisy); the single runs are listed beside it. Read
ratios within one run: absolute times depend on what else the machine runs.

  watchers  One job of 4,000 iterations (--quick: 1,000) of `lq` (N = 5,
            T = 10, test episodes off; --watch-env, --watch-samples, --watch-env-param;
            the issue's 1 ms rollouts: --watch-env synthetic --watch-env-param
            step_us=100) through a coordinator and 1 worker
            (--threads 1): wall time from submit to SUCCEEDED with no watcher
            and with 10 concurrent `rpgpe watch JOB` processes (output to
            /dev/null; --watch-flags adds flags, e.g. "--from 0"), and
            `rpgpe local --threads 1` of the same spec for scale. The wall
            time is the coordinator's (updated_unix_ms - created_unix_ms of the
            final job, polled by `rpgpe status` every 0.5 s); both jobs have
            the same spec and must end with the same eta. Target: slowdown
            < 10% (ratio < 1.10).
  queued    A coordinator with --max-running-jobs 1 and one worker that never
            answers (rpgpe-faulty-worker --fault stall), a blocker job that
            occupies the running slot, then 10,000 jobs (--quick: 1,000)
            submitted from one client in a loop (Python SDK; without it, 8
            parallel `rpgpe submit` processes): every one must be PENDING.
            Reports the coordinator's Threads and VmRSS (/proc/PID/status)
            before and after, the submit rate and one ListJobs' latency.
            Target: < 100 threads and < 500 MB.
  status    20 jobs (--quick: 10) of `lq` (N = 10, 1,000 iterations; --quick
            300) training through a coordinator and 2 workers while one client
            (Python SDK) calls GetJob on them in turn, paced at --status-rate
            calls/s, until every job is final: p50/p90/p99/max latency.
  loadtest  `rpgpe-loadtest --output json` from --bin (defaults: 1,000
            simulated workers, 100 jobs; --quick: 50 workers, 10 jobs) with
            --coordinator-bin from --bin: status p50/p99, deadline misses,
            wall time. Target (issue 13): status p99 < 20 ms, no misses.

`all` (the default) runs watchers, queued, status and loadtest in that order.

The SDK parts run in a child interpreter that has the `rpgpe` package and
grpcio (--python; default: the first of BIN/../python-venv/bin/python and
BIN/../venv/bin/python that exists). This script itself needs only the
standard library (run it with /usr/bin/python3).

Examples:
    /usr/bin/python3 bench/control_plane.py --bin build/bin --quick
    /usr/bin/python3 bench/control_plane.py --bin build/bin --repeats 5 \\
        --output /tmp/control-plane.md watchers queued status
"""
import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.abspath(__file__)

# ---------------------------------------------------------------- processes


def run(cmd, timeout=120):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=timeout)
    return out.stdout


def proc_status(pid):
    """Threads, VmRSS and VmHWM (MiB) of a live process, from /proc/PID/status."""
    fields = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            fields[key] = value.strip()
    kib = lambda k: int(fields[k].split()[0]) / 1024.0 if k in fields else float("nan")
    return {"threads": int(fields["Threads"]), "rss_mib": kib("VmRSS"), "hwm_mib": kib("VmHWM")}


def stop(procs, timeout=30):
    """SIGTERM every process, wait up to `timeout` s each, then SIGKILL; returns seconds."""
    start = time.monotonic()
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return time.monotonic() - start


class Cluster:
    """A coordinator (extra flags `coordinator_flags`) and `workers` workers on loopback.

    worker_cmd: the worker's argv without --coordinator (default: rpgpe-worker
    with one rollout thread). The job store and logs live in a fresh temporary
    directory, removed by close().
    """

    def __init__(self, bin_dir, workers, coordinator_flags=(), worker_cmd=None):
        self.bin = bin_dir
        self.rpgpe = os.path.join(bin_dir, "rpgpe")
        self.dir = tempfile.mkdtemp(prefix="rpgpe-cp-bench-")
        self.workers = []
        port_file = os.path.join(self.dir, "port")
        self.log = open(os.path.join(self.dir, "coordinator.log"), "w")
        self.coordinator = subprocess.Popen(
            [os.path.join(bin_dir, "rpgpe-coordinator"), "--listen", "127.0.0.1:0", "--db",
             os.path.join(self.dir, "jobs.db"), "--port-file", port_file, "--log-level", "warn"]
            + list(coordinator_flags), stdout=subprocess.DEVNULL, stderr=self.log)
        try:
            deadline = time.monotonic() + 30
            while not (os.path.exists(port_file) and open(port_file).read().strip()):
                if self.coordinator.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the coordinator did not start; log: " +
                                       os.path.join(self.dir, "coordinator.log"))
                time.sleep(0.02)
            self.address = "127.0.0.1:" + open(port_file).read().strip()
            if worker_cmd is None:
                worker_cmd = [os.path.join(bin_dir, "rpgpe-worker"),
                              "--threads", "1", "--log-level", "warn"]
            for _ in range(workers):
                self.workers.append(subprocess.Popen(
                    worker_cmd + ["--coordinator", self.address],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            deadline = time.monotonic() + 30
            while workers:
                out = self.cli("workers", "--output", "json")
                if len(json.loads(out)["items"]) >= workers:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{workers} workers did not register in 30 s")
                time.sleep(0.05)
        except BaseException:
            self.close()
            raise

    def cli(self, *args, timeout=120):
        return run([self.rpgpe, args[0], "--coordinator", self.address] + list(args[1:]),
                   timeout=timeout)

    def submit(self, flags):
        return json.loads(self.cli("submit", "--output", "json", *flags))["id"]

    def status(self, job_id):
        return json.loads(self.cli("status", job_id, "--output", "json"))

    def wait_final(self, job_id, poll=0.5, max_seconds=3600):
        deadline = time.monotonic() + max_seconds
        while True:
            job = self.status(job_id)
            if job["state"] in ("succeeded", "failed", "cancelled"):
                return job
            if time.monotonic() > deadline:
                raise RuntimeError(f"{job_id} not final after {max_seconds} s")
            time.sleep(poll)

    def close(self):
        seconds = stop(self.workers + [self.coordinator])
        self.log.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        return seconds


def sdk_python(args):
    """The interpreter for the SDK helper, or None when there is none."""
    if args.python:
        return args.python
    build = os.path.dirname(os.path.abspath(args.bin))
    for candidate in ("python-venv/bin/python", "venv/bin/python"):
        path = os.path.join(build, candidate)
        if os.path.exists(path):
            return path
    return None


def sdk_call(python, *argv, timeout=3600):
    """Runs this script's SDK helper (`_sdk ...`) in `python`; returns its JSON."""
    out = subprocess.run([python, HERE, "_sdk"] + list(argv), check=True, capture_output=True,
                         text=True, timeout=timeout)
    return json.loads(out.stdout)


# ---------------------------------------------------------------- statistics


def median(values):
    return statistics.median(values)


def percentile(sorted_values, p):
    """Nearest-rank percentile (as rpgpe-loadtest) of an ascending list."""
    import math
    rank = min(max(1, math.ceil(p * len(sorted_values))), len(sorted_values))
    return sorted_values[rank - 1]


def fmt_runs(values, spec="{:.2f}"):
    """'median (run1 / run2 / ...)' or just the value for one run."""
    m = spec.format(median(values))
    if len(values) == 1:
        return m
    return f"{m} ({' / '.join(spec.format(v) for v in values)})"


# ---------------------------------------------------------------- watchers

LQ_FLAGS = ["--env", "lq", "--test-episodes", "0", "--seed", "7"]


def bench_watchers(args, emit):
    iterations = 1000 if args.quick else 4000
    watchers = args.watchers
    flags = ["--env", args.watch_env, "--test-episodes", "0", "--seed", "7", "--samples",
             str(args.watch_samples), "--iterations", str(iterations)]
    for param in args.watch_env_param:
        flags += ["--env-param", param]
    rpgpe = os.path.join(args.bin, "rpgpe")
    base, watched, last_exit, local = [], [], [], []
    for repeat in range(args.repeats):
        start = time.monotonic()
        run([rpgpe, "local", "--threads", "1", "--output", "json"] + flags, timeout=3600)
        local.append(time.monotonic() - start)
        cluster = Cluster(args.bin, 1)
        try:
            etas = []
            # Alternate the order so that drift in machine load does not favour one side.
            order = (0, watchers) if repeat % 2 == 0 else (watchers, 0)
            for n in order:
                job_id = cluster.submit(flags)
                start = time.monotonic()
                procs = [subprocess.Popen(
                    [rpgpe, "watch", job_id, "--coordinator", cluster.address,
                     "--max-seconds", "3600"] + args.watch_flags.split(),
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(n)]
                try:
                    job = cluster.wait_final(job_id)
                    for p in procs:
                        p.wait(timeout=3600)
                    end_of_watchers = time.monotonic() - start
                finally:
                    stop(procs)
                if job["state"] != "succeeded":
                    raise RuntimeError(f"{job_id} ended {job['state']}")
                bad = [p.returncode for p in procs if p.returncode != 0]
                if bad:
                    raise RuntimeError(f"rpgpe watch exited with {bad}")
                etas.append(job["eta"])
                wall = (int(job["updated_unix_ms"]) - int(job["created_unix_ms"])) / 1e3
                (watched if n else base).append(wall)
                if n:
                    last_exit.append(end_of_watchers)
                print(f"  watchers={n}: {wall:.2f} s", file=sys.stderr, flush=True)
            if etas[0] != etas[1]:
                raise RuntimeError(f"same spec, different final eta: {etas}")
        finally:
            cluster.close()
    ratios = [w / b for w, b in zip(watched, base)]
    params = "".join(f" {p}" for p in args.watch_env_param)
    emit(f"### Watchers: one {args.watch_env}{params} job of {iterations:,} iterations "
         f"(N = {args.watch_samples}), coordinator + 1 worker")
    emit()
    emit("| | wall time submit -> SUCCEEDED (s) |")
    emit("|---|---|")
    emit(f"| 0 watchers | {fmt_runs(base)} |")
    watch_cmd = " ".join(["rpgpe watch JOB"] + args.watch_flags.split())
    emit(f"| {watchers} x `{watch_cmd}` | {fmt_runs(watched)} |")
    emit(f"| {watchers} watchers: submit -> last watcher exited (s) | {fmt_runs(last_exit)} |")
    emit(f"| **slowdown ({watchers} watchers / 0)** | **{fmt_runs(ratios)}** (target < 1.10) |")
    emit(f"| per iteration, 0 watchers (ms) | {median(base) / iterations * 1e3:.2f} |")
    emit(f"| same spec in-process, `rpgpe local --threads 1` (s, process wall) | "
         f"{fmt_runs(local)} |")
    emit(f"| in-process / service with 0 watchers | "
         f"{fmt_runs([l / b for l, b in zip(local, base)])} |")
    emit(f"| in-process / service with {watchers} watchers | "
         f"{fmt_runs([l / w for l, w in zip(local, watched)])} |")
    emit()


# ---------------------------------------------------------------- queued jobs


def bench_queued(args, emit):
    count = args.queued or (1000 if args.quick else 10000)
    python = sdk_python(args)
    job_flags = LQ_FLAGS + ["--samples", "5", "--iterations", "10"]
    rows = []
    for _ in range(args.repeats):
        worker = [os.path.join(args.bin, "rpgpe-faulty-worker"), "--fault", "stall",
                  "--fault-probability", "1"]
        cluster = Cluster(args.bin, 1,
                          ["--max-running-jobs", "1", "--deadline-slack-ms", "86400000",
                           "--no-hedge"], worker_cmd=worker)
        try:
            blocker = cluster.submit(job_flags)
            deadline = time.monotonic() + 30
            while cluster.status(blocker)["state"] != "running":
                if time.monotonic() > deadline:
                    raise RuntimeError(f"blocker {blocker} is not running after 30 s")
                time.sleep(0.1)
            time.sleep(1)
            before = proc_status(cluster.coordinator.pid)
            if python:
                out = sdk_call(python, "submit-many", cluster.address, str(count),
                               json.dumps({"env": "lq", "samples": 5, "iterations": 10,
                                           "test_episodes": 0, "seed": 7}))
                submit_s, listed = out["seconds"], out
                how = "Python SDK, one Client, sequential"
            else:
                from concurrent.futures import ThreadPoolExecutor
                start = time.monotonic()
                with ThreadPoolExecutor(8) as pool:
                    list(pool.map(lambda _: cluster.submit(job_flags), range(count)))
                submit_s = time.monotonic() - start
                start = time.monotonic()
                items = json.loads(cluster.cli("list", "--output", "json"))["items"]
                listed = {"list_seconds": time.monotonic() - start,
                          "states": {}}
                for j in items:
                    s = j["state"]
                    listed["states"][s] = listed["states"].get(s, 0) + 1
                how = "8 parallel `rpgpe submit`"
            time.sleep(2)
            after = proc_status(cluster.coordinator.pid)
            pending = listed["states"].get("pending", 0)
            if pending != count:
                raise RuntimeError(f"{pending} of {count} jobs pending: {listed['states']}")
            shutdown = cluster.close()
            rows.append({"before": before, "after": after, "rate": count / submit_s,
                         "list_ms": listed["list_seconds"] * 1e3, "shutdown_s": shutdown})
            print(f"  queued: {after}, {count / submit_s:.0f} submits/s", file=sys.stderr,
                  flush=True)
        except BaseException:
            cluster.close()
            raise
    emit(f"### Queued jobs: {count:,} PENDING jobs behind one running job "
         "(--max-running-jobs 1, a stalling worker)")
    emit()
    emit(f"Submitted by {how}.")
    emit()
    emit("| | value |")
    emit("|---|---|")
    emit(f"| coordinator threads before (1 job running) | "
         f"{fmt_runs([r['before']['threads'] for r in rows], '{:.0f}')} |")
    emit(f"| **coordinator threads with {count:,} queued** | "
         f"**{fmt_runs([r['after']['threads'] for r in rows], '{:.0f}')}** (target < 100) |")
    emit(f"| coordinator VmRSS before (MiB) | "
         f"{fmt_runs([r['before']['rss_mib'] for r in rows], '{:.1f}')} |")
    emit(f"| **coordinator VmRSS with {count:,} queued (MiB)** | "
         f"**{fmt_runs([r['after']['rss_mib'] for r in rows], '{:.1f}')}** (target < 500 MB) |")
    emit(f"| coordinator VmHWM (MiB) | "
         f"{fmt_runs([r['after']['hwm_mib'] for r in rows], '{:.1f}')} |")
    emit(f"| submit rate (jobs/s) | {fmt_runs([r['rate'] for r in rows], '{:.0f}')} |")
    emit(f"| one ListJobs of {count + 1:,} jobs (ms) | "
         f"{fmt_runs([r['list_ms'] for r in rows], '{:.0f}')} |")
    emit(f"| coordinator + worker shutdown (s) | "
         f"{fmt_runs([r['shutdown_s'] for r in rows], '{:.2f}')} |")
    emit()


# ---------------------------------------------------------------- status latency


def bench_status(args, emit):
    python = sdk_python(args)
    if not python:
        raise RuntimeError("status needs the Python SDK: pass --python VENV/bin/python")
    jobs = 10 if args.quick else 20
    iterations = 300 if args.quick else 1000
    spec = {"env": "lq", "samples": 10, "iterations": iterations, "test_episodes": 0, "seed": 7}
    rows = []
    for _ in range(args.repeats):
        cluster = Cluster(args.bin, 2)
        try:
            rows.append(sdk_call(python, "status-loop", cluster.address, str(jobs),
                                 json.dumps(spec), str(args.status_rate)))
        finally:
            cluster.close()
        r = rows[-1]
        print(f"  status: p50 {r['p50_ms']:.2f} ms p99 {r['p99_ms']:.2f} ms "
              f"({r['calls']} calls, {r['wall_seconds']:.1f} s)", file=sys.stderr, flush=True)
    emit(f"### Status latency: GetJob while {jobs} lq jobs (N = 10, {iterations:,} iterations) "
         "train on 2 workers")
    emit()
    emit(f"One Python SDK client, GetJob on the jobs in turn at up to {args.status_rate:g} "
         "calls/s, until every job is final.")
    emit()
    emit("| | value |")
    emit("|---|---|")
    emit(f"| GetJob calls | {fmt_runs([r['calls'] for r in rows], '{:.0f}')} |")
    emit(f"| achieved rate (calls/s) | {fmt_runs([r['rate'] for r in rows], '{:.0f}')} |")
    for key in ("p50", "p90", "p99", "max"):
        bold = "**" if key in ("p50", "p99") else ""
        emit(f"| {bold}GetJob {key} (ms){bold} | "
             f"{bold}{fmt_runs([r[key + '_ms'] for r in rows])}{bold} |")
    emit(f"| wall time, all jobs (s) | {fmt_runs([r['wall_seconds'] for r in rows])} |")
    emit(f"| iterations committed per second (all jobs) | "
         f"{fmt_runs([jobs * iterations / r['wall_seconds'] for r in rows], '{:.0f}')} |")
    emit()


# ---------------------------------------------------------------- rpgpe-loadtest


def bench_loadtest(args, emit):
    cmd = [os.path.join(args.bin, "rpgpe-loadtest"), "--output", "json", "--coordinator-bin",
           os.path.join(args.bin, "rpgpe-coordinator")]
    if args.quick:
        cmd += ["--workers", "50", "--jobs", "10", "--max-seconds", "300"]
    rows = []
    for _ in range(args.repeats):
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if not out.stdout.strip():
            raise RuntimeError(f"rpgpe-loadtest printed nothing (exit {out.returncode}): "
                               f"{out.stderr[-2000:]}")
        r = json.loads(out.stdout)
        r["exit_code"] = out.returncode
        rows.append(r)
        s = r["status_calls"]["latency"]
        print(f"  loadtest: exit {out.returncode}, status p50 {s['p50_ms']:.1f} ms p99 "
              f"{s['p99_ms']:.1f} ms, wall {r['wall_seconds']:.1f} s, failures "
              f"{r.get('failures')}", file=sys.stderr, flush=True)
    cfg = rows[0]["config"]
    emit(f"### rpgpe-loadtest: {cfg['workers']} workers, {cfg['jobs']} jobs "
         f"(lq, N = {cfg['samples']}, {cfg['iterations']} iterations)")
    emit()
    emit("`" + " ".join(os.path.basename(c) if i == 0 else c for i, c in enumerate(cmd)) + "`")
    emit()
    lat = lambda r: r["status_calls"]["latency"]
    emit("| | value |")
    emit("|---|---|")
    emit(f"| exit code (0: every job ok, no deadline miss) | "
         f"{' / '.join(str(r['exit_code']) for r in rows)} |")
    emit(f"| jobs succeeded | {' / '.join(str(r['jobs']['succeeded']) for r in rows)} |")
    emit(f"| wall time (s) | {fmt_runs([r['wall_seconds'] for r in rows], '{:.1f}')} |")
    emit(f"| status calls | {fmt_runs([r['status_calls']['calls'] for r in rows], '{:.0f}')} |")
    emit(f"| status deadline misses | "
         f"{fmt_runs([r['status_calls']['deadline_misses'] for r in rows], '{:.0f}')} |")
    for key in ("p50", "p90", "p99", "max"):
        bold = "**" if key in ("p50", "p99") else ""
        emit(f"| {bold}status {key} (ms){bold} | "
             f"{bold}{fmt_runs([lat(r)[key + '_ms'] for r in rows], '{:.1f}')}{bold} |")
    emit(f"| coordinator RSS peak (MiB) | "
         f"{fmt_runs([r['coordinator']['rss_peak_mib'] for r in rows], '{:.0f}')} |")
    emit(f"| coordinator threads peak | "
         f"{fmt_runs([r['coordinator']['threads_peak'] for r in rows], '{:.0f}')} |")
    emit(f"| coordinator CPU (s) | "
         f"{fmt_runs([r['coordinator']['cpu_seconds'] for r in rows], '{:.1f}')} |")
    emit()


# ---------------------------------------------------------------- SDK helper
# Runs in the SDK's interpreter (`python control_plane.py _sdk ...`); prints one JSON object.


def sdk_main(argv):
    import rpgpe  # noqa: the SDK, only in this child interpreter
    command, address = argv[0], argv[1]
    with rpgpe.Client(address, timeout=60) as client:
        if command == "submit-many":
            count, spec = int(argv[2]), json.loads(argv[3])
            start = time.monotonic()
            for _ in range(count):
                client.submit(**spec)
            seconds = time.monotonic() - start
            start = time.monotonic()
            summaries = client.list()
            list_seconds = time.monotonic() - start
            states = {}
            for s in summaries:
                name = rpgpe.state_name(s.state) if isinstance(s.state, int) else str(s.state)
                states[name] = states.get(name, 0) + 1
            result = {"seconds": seconds, "list_seconds": list_seconds, "states": states}
        elif command == "status-loop":
            count, spec, rate = int(argv[2]), json.loads(argv[3]), float(argv[4])
            ids = [client.submit(**spec) for _ in range(count)]
            latencies, live = [], list(ids)
            start = time.monotonic()
            period, next_call, i = 1.0 / rate, time.monotonic(), 0
            while live:
                now = time.monotonic()
                if now < next_call:
                    time.sleep(next_call - now)
                next_call = max(next_call + period, time.monotonic() - period)
                job_id = live[i % len(live)]
                t0 = time.perf_counter()
                job = client.status(job_id)
                latencies.append((time.perf_counter() - t0) * 1e3)
                if job.done:
                    if state_of(rpgpe, job) != "succeeded":
                        raise SystemExit(f"{job_id} ended {state_of(rpgpe, job)}")
                    live.remove(job_id)
                else:
                    i += 1
            wall = time.monotonic() - start
            latencies.sort()
            result = {"calls": len(latencies), "wall_seconds": wall,
                      "rate": len(latencies) / wall,
                      "p50_ms": percentile(latencies, 0.5), "p90_ms": percentile(latencies, 0.9),
                      "p99_ms": percentile(latencies, 0.99), "max_ms": latencies[-1]}
        else:
            raise SystemExit(f"unknown helper command {command}")
    print(json.dumps(result))


def state_of(rpgpe, job):
    return rpgpe.state_name(job.state) if isinstance(job.state, int) else str(job.state)


# ---------------------------------------------------------------- main

BENCHES = {"watchers": bench_watchers, "queued": bench_queued, "status": bench_status,
           "loadtest": bench_loadtest}


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "_sdk":
        return sdk_main(sys.argv[2:])
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("benches", nargs="*", metavar="BENCH",
                        help="all (default), watchers, queued, status, loadtest")
    parser.add_argument("--bin", default="build/bin", help="directory of the rpgpe binaries")
    parser.add_argument("--python", help="interpreter with the rpgpe SDK (see above)")
    parser.add_argument("--quick", action="store_true", help="smaller sizes (smoke run)")
    parser.add_argument("--repeats", type=int, default=1, help="runs per figure; median")
    parser.add_argument("--output", help="also write the markdown tables here")
    parser.add_argument("--watchers", type=int, default=10, help="watch processes (10)")
    parser.add_argument("--watch-flags", default="", help="extra `rpgpe watch` flags")
    parser.add_argument("--watch-env", default="lq", help="environment of the watched job (lq)")
    parser.add_argument("--watch-samples", type=int, default=5, help="its N (5)")
    parser.add_argument("--watch-env-param", action="append", default=[], metavar="KEY=VALUE",
                        help="an --env-param of the watched job (repeatable); the issue's case "
                        "of 1 ms rollouts: --watch-env synthetic --watch-env-param step_us=100")
    parser.add_argument("--queued", type=int,
                        help="queued jobs (default 10,000; --quick 1,000)")
    parser.add_argument("--status-rate", type=float, default=200,
                        help="GetJob calls per second at most (200)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats: must be at least 1, got {args.repeats}")
    if args.watchers < 1:
        parser.error(f"--watchers: must be at least 1, got {args.watchers}")
    if args.watch_samples < 1:
        parser.error(f"--watch-samples: must be at least 1, got {args.watch_samples}")
    if args.queued is not None and args.queued < 1:
        parser.error(f"--queued: must be at least 1, got {args.queued}")
    if not args.status_rate > 0:
        parser.error(f"--status-rate: must be > 0, got {args.status_rate}")
    for name in ("rpgpe", "rpgpe-coordinator", "rpgpe-worker"):
        if not os.access(os.path.join(args.bin, name), os.X_OK):
            parser.error(f"--bin: {os.path.join(args.bin, name)} is not an executable")
    for name in args.benches:
        if name != "all" and name not in BENCHES:
            parser.error(f"BENCH: {name!r} is not one of all, {', '.join(BENCHES)}")
    benches = list(BENCHES) if not args.benches or "all" in args.benches else args.benches
    lines = []

    def emit(text=""):
        print(text, flush=True)
        lines.append(text)

    emit(f"Control-plane benchmarks ({'quick' if args.quick else 'full'} sizes, "
         f"{args.repeats} run(s) each, median first), bin = {os.path.abspath(args.bin)}, "
         f"SDK python = {sdk_python(args)}, {os.cpu_count()} cores, "
         f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    emit()
    for name in benches:
        print(f"{name} ...", file=sys.stderr, flush=True)
        BENCHES[name](args, emit)
        if args.output:  # keep what is done if a later bench fails
            with open(args.output, "w") as f:
                f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
