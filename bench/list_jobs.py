#!/usr/bin/env python3
"""`rpgpe list` and `rpgpe status` against a coordinator holding many jobs with a large policy.

    bench/list_jobs.py [--bin build/bin] [--jobs K] [--hidden 300,300] [--calls 10]

Starts the coordinator of --bin on 127.0.0.1 (ephemeral port, a fresh store in a temporary
directory) and one worker, submits K jobs of `lq` with an MLP policy (--hidden; 300,300 is
d = 91k) of N = 4 and 2 iterations, waits until every one has finished, then times --calls
calls of `rpgpe list --output json` and of `rpgpe status JOB --output json` from the client
(process start and JSON output included) and prints their medians. Compare two builds by
running it with each --bin in turn (EXPERIMENTS.md, "`rpgpe list` without decoding every
job's vectors"). Needs only the standard library (run it with /usr/bin/python3).
"""
import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import tempfile
import time


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bin", default="build/bin", help="directory of the rpgpe binaries")
    parser.add_argument("--jobs", type=int, default=40, help="finished jobs in the store (40)")
    parser.add_argument("--hidden", default="300,300", help="the MLP's hidden layers")
    parser.add_argument("--calls", type=int, default=10, help="timed calls of each command")
    args = parser.parse_args()
    if args.jobs < 1 or args.calls < 1:
        parser.error("--jobs and --calls: must be at least 1")
    work = tempfile.mkdtemp(prefix="rpgpe-list-")
    port_file = os.path.join(work, "port")
    coordinator = subprocess.Popen(
        [os.path.join(args.bin, "rpgpe-coordinator"), "--listen", "127.0.0.1:0", "--db",
         os.path.join(work, "jobs.db"), "--port-file", port_file, "--log-level", "warn"])
    processes = [coordinator]
    try:
        deadline = time.monotonic() + 30
        while not (os.path.exists(port_file) and open(port_file).read().strip()):
            if time.monotonic() > deadline or coordinator.poll() is not None:
                raise SystemExit("the coordinator did not start")
            time.sleep(0.05)
        address = "127.0.0.1:" + open(port_file).read().strip()
        processes.append(subprocess.Popen(
            [os.path.join(args.bin, "rpgpe-worker"), "--coordinator", address, "--threads", "1",
             "--log-level", "warn"]))

        def rpgpe(*command):
            result = subprocess.run([os.path.join(args.bin, "rpgpe"), *command, "--coordinator",
                                     address], capture_output=True, text=True)
            if result.returncode != 0:
                raise SystemExit(f"rpgpe {' '.join(command)}: {result.stderr}")
            return result.stdout

        flags = ["--wait-for-env", "--env", "lq", "--policy", "mlp", "--hidden", args.hidden,
                 "--horizon", "1", "--samples", "4", "--iterations", "2", "--test-episodes", "0"]
        ids = [json.loads(rpgpe("submit", "--output", "json", *flags))["id"]
               for _ in range(args.jobs)]
        deadline = time.monotonic() + 600
        while True:
            items = json.loads(rpgpe("list", "--output", "json"))["items"]
            if len(items) == args.jobs and all(
                    item["state"] in ("succeeded", "failed", "cancelled") for item in items):
                break
            if time.monotonic() > deadline:
                raise SystemExit("the jobs did not finish within 600 s")
            time.sleep(0.5)

        def median_ms(*command):
            times = []
            for _ in range(args.calls):
                start = time.perf_counter()
                rpgpe(*command)
                times.append(time.perf_counter() - start)
            return statistics.median(times) * 1e3

        print(f"{args.jobs} jobs (--hidden {args.hidden}): rpgpe list {median_ms('list', '--output', 'json'):.1f} ms, "
              f"rpgpe status {median_ms('status', ids[0], '--output', 'json'):.1f} ms "
              f"(medians of {args.calls})")
    finally:
        for process in reversed(processes):
            process.send_signal(signal.SIGTERM)
        for process in reversed(processes):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
