#!/usr/bin/env python3
"""A job with a large policy through the service: a coordinator and two
workers on loopback, `lq` with an MLP of hidden layers 1000 and 999
(d = 1,002,999) and N = 1000 samples by default, and the coordinator's peak
resident memory (VmHWM from /proc) when the job is done.

    bench/large_policy.py [--bin build/bin] [--samples N] [--hidden 1000,999]
        [--iterations K] [--worker-threads T] [--estimator-threads E]

Prints the job's per-iteration wall times, its records' mean returns, the
coordinator's and workers' peak RSS, and whether the history equals
`rpgpe local` on the same spec (run with --check-local; it needs the same
time again in one process).
"""
import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time


def run(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def peak_rss_mib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bin", default="build/bin")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--hidden", default="1000,999")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--worker-threads", type=int, default=1)
    parser.add_argument("--estimator-threads", type=int, default=0)
    parser.add_argument("--check-local", action="store_true",
                        help="also run `rpgpe local` and compare the histories")
    args = parser.parse_args()

    flags = ["--env", "lq", "--policy", "mlp", "--hidden", args.hidden, "--horizon", "1",
             "--samples", str(args.samples), "--iterations", str(args.iterations),
             "--test-episodes", "0", "--method", "r-pgpe-ob", "--seed", "3"]
    rpgpe = os.path.join(args.bin, "rpgpe")
    work = tempfile.mkdtemp(prefix="rpgpe-large-")
    procs = []
    try:
        port_file = os.path.join(work, "port")
        coordinator = subprocess.Popen(
            [os.path.join(args.bin, "rpgpe-coordinator"), "--listen", "127.0.0.1:0", "--db",
             os.path.join(work, "jobs.db"), "--port-file", port_file, "--log-level", "warn",
             "--estimator-threads", str(args.estimator_threads)],
            stdout=subprocess.DEVNULL, stderr=open(os.path.join(work, "coordinator.log"), "w"))
        procs.append(coordinator)
        for _ in range(500):
            if os.path.exists(port_file) and open(port_file).read().strip():
                break
            time.sleep(0.02)
        address = "127.0.0.1:" + open(port_file).read().strip()
        workers = []
        for i in range(2):
            w = subprocess.Popen(
                [os.path.join(args.bin, "rpgpe-worker"), "--coordinator", address, "--threads",
                 str(args.worker_threads), "--log-level", "warn", "--name", f"large-{i}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(w)
            workers.append(w)
        for _ in range(500):
            if len(json.loads(run([rpgpe, "workers", "--output", "json", "--coordinator",
                                   address]))["items"]) >= 2:
                break
            time.sleep(0.02)
        start = time.monotonic()
        job_id = json.loads(run([rpgpe, "submit", "--output", "json", "--coordinator", address]
                                + flags))["id"]
        job = {}
        while True:
            job = json.loads(run([rpgpe, "status", job_id, "--output", "json", "--coordinator",
                                  address]))
            if job["state"] in ("succeeded", "failed", "cancelled"):
                break
            time.sleep(0.5)
        wall = time.monotonic() - start
        history = [json.loads(l) for l in run(
            [rpgpe, "history", job_id, "--output", "json", "--fields",
             "iteration,mean_return,seconds,direction_norm", "--coordinator",
             address]).splitlines() if l.strip()]
        print(f"job {job_id}: {job.get('state')} in {wall:.1f} s; {len(history)} iterations; "
              f"N = {args.samples}, hidden {args.hidden}")
        if job.get("error"):
            print("error:", job["error"])
        for r in history:
            print(f"  iteration {r.get('iteration', 0)}: mean return {r.get('mean_return')}, "
                  f"|d| {r.get('direction_norm')}, {r.get('seconds', 0):.2f} s")
        print(f"coordinator peak RSS: {peak_rss_mib(coordinator.pid):.0f} MiB")
        for i, w in enumerate(workers):
            print(f"worker {i} peak RSS: {peak_rss_mib(w.pid):.0f} MiB")
        if args.check_local:
            local = [json.loads(l) for l in run([rpgpe, "local", "--output", "json"] + flags)
                     .splitlines() if l.strip()]
            local = [line for line in local if line["type"] == "iteration"]
            same = len(local) == len(history) and all(
                a["mean_return"] == b["mean_return"] and a["direction_norm"] == b["direction_norm"]
                for a, b in zip(local, history))
            print("history equals rpgpe local (mean_return, direction_norm):", same)
        return 0 if job.get("state") == "succeeded" else 1
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
