#!/usr/bin/env python3
"""End-to-end throughput: rollouts per second of one job through the service
(a coordinator and 1 or 2 workers on loopback, one rollout thread each)
against the in-process trainer with 1 or 2 threads, on the same spec; the
coordinator's time per iteration as N and d grow; and where an iteration's
time goes on the coordinator, phase by phase (rpgpe_iteration_phase_seconds
scraped from its /metrics before and after each job: docs/observability.md).

    bench/e2e.py [--bin build/bin] [--quick] [--repeats R] [--output FILE.md]

Every ratio is measured in this one run, on this machine. Rollouts/s =
N * iterations / wall time of the whole job (sampling, dispatch, rollouts,
aggregation, step, SQLite commit); test episodes are off. With --repeats R
every cell is the median of R runs (each ratio the median of the R per-run
ratios); the clusters are started once and reused.
"""
import argparse
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

# rpgpe_iteration_phase_seconds's phases, in the order they happen (server/iteration_phases.h).
PHASES = ("prepare", "dispatch", "wire", "worker", "wake", "resume", "test", "estimate", "step",
          "publish", "schedule")
_PHASE_LINE = re.compile(
    r'^rpgpe_iteration_phase_seconds_(sum|count)\{phase="([a-z]+)"\} (\S+)$')


def run(cmd, env=None):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return out.stdout


def job_flags(env, step_us, samples, iterations, extra=()):
    flags = ["--env", env, "--samples", str(samples), "--iterations", str(iterations),
             "--test-episodes", "0", "--method", "r-pgpe-ob"]
    if env == "synthetic":
        flags += ["--env-param", f"step_us={step_us}"]
    return flags + list(extra)


class Cluster:
    def __init__(self, bin_dir, workers):
        self.bin = bin_dir
        self.dir = tempfile.mkdtemp(prefix="rpgpe-bench-")
        self.procs = []
        port_file = os.path.join(self.dir, "port")
        metrics_port_file = os.path.join(self.dir, "metrics.port")
        self.coordinator = subprocess.Popen(
            [os.path.join(bin_dir, "rpgpe-coordinator"), "--listen", "127.0.0.1:0", "--db",
             os.path.join(self.dir, "jobs.db"), "--port-file", port_file, "--log-level", "warn",
             "--metrics-listen", "127.0.0.1:0", "--metrics-port-file", metrics_port_file],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.procs.append(self.coordinator)
        for _ in range(500):
            if all(os.path.exists(f) and open(f).read().strip()
                   for f in (port_file, metrics_port_file)):
                break
            time.sleep(0.02)
        self.address = "127.0.0.1:" + open(port_file).read().strip()
        self.metrics_url = f"http://127.0.0.1:{open(metrics_port_file).read().strip()}/metrics"
        for i in range(workers):
            self.procs.append(subprocess.Popen(
                [os.path.join(bin_dir, "rpgpe-worker"), "--coordinator", self.address,
                 "--threads", "1", "--log-level", "warn"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for _ in range(500):
            out = run([os.path.join(bin_dir, "rpgpe"), "workers", "--output", "json",
                       "--coordinator", self.address])
            if len(json.loads(out)["items"]) >= workers:
                break
            time.sleep(0.02)
        else:
            self.close()
            raise RuntimeError(f"{workers} workers did not register")

    def phase_totals(self):
        """{phase: (sum of seconds, count)} of the coordinator's iteration phases now."""
        totals = {}
        with urllib.request.urlopen(self.metrics_url, timeout=10) as response:
            for line in response.read().decode().splitlines():
                m = _PHASE_LINE.match(line)
                if m:
                    kind, phase, value = m.groups()
                    s, c = totals.get(phase, (0.0, 0))
                    totals[phase] = (float(value), c) if kind == "sum" else (s, int(float(value)))
        return totals

    def run_job(self, flags):
        """Submits, then watches the job to its end: (wall seconds, history, phases), phases
        being each phase's mean seconds per iteration over this job."""
        rpgpe = os.path.join(self.bin, "rpgpe")
        before = self.phase_totals()
        start = time.monotonic()
        job = json.loads(run([rpgpe, "submit", "--output", "json", "--coordinator",
                              self.address] + flags))
        job_id = job["id"]
        run([rpgpe, "watch", job_id, "--coordinator", self.address])
        wall = time.monotonic() - start
        history = [json.loads(l) for l in run(
            [rpgpe, "history", job_id, "--output", "json", "--coordinator",
             self.address]).splitlines() if l.strip()]  # {"type": "iteration", ...} lines
        after = self.phase_totals()
        phases = {}
        for phase in PHASES:
            s1, c1 = after.get(phase, (0.0, 0))
            s0, c0 = before.get(phase, (0.0, 0))
            phases[phase] = (s1 - s0) / (c1 - c0) if c1 > c0 else 0.0
        return wall, history, phases

    def close(self):
        for p in self.procs:
            p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(self.dir, ignore_errors=True)


def local_rollouts_per_s(bin_dir, flags, threads, rollouts):
    start = time.monotonic()
    run([os.path.join(bin_dir, "rpgpe"), "local", "--threads", str(threads), "--output", "json"]
        + flags)
    return rollouts / (time.monotonic() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bin", default="build/bin")
    parser.add_argument("--quick", action="store_true", help="fewer iterations (smoke run)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="runs of every cell; the median is reported")
    parser.add_argument("--output", help="also write the markdown tables here")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats: must be at least 1, got {args.repeats}")
    median = statistics.median
    scale = 0.2 if args.quick else 1.0
    lines = []

    def emit(text=""):
        print(text, flush=True)
        lines.append(text)

    emit("### Rollouts per second: service vs in-process, same spec, same cores")
    emit()
    if args.repeats > 1:
        emit(f"Every cell: the median of {args.repeats} runs.")
        emit()
    emit("| environment | rollout cost | N | in-process 1 thread | service 1 worker | ratio | "
         "in-process 2 threads | service 2 workers | ratio |")
    emit("|---|---|---|---|---|---|---|---|---|")
    cases = [("mountain-car", 0, "a few us", 100, 60),
             ("synthetic", 10, "100 us (T = 10 x 10 us)", 100, 40),
             ("synthetic", 100, "1 ms (T = 10 x 100 us)", 100, 10)]
    clusters = {k: Cluster(args.bin, k) for k in (1, 2)}
    breakdown = {}  # case -> [per-run {phase: mean seconds per iteration}] (2 workers)
    try:
        for env, step_us, cost, samples, iterations in cases:
            iterations = max(2, int(iterations * scale))
            flags = job_flags(env, step_us, samples, iterations)
            rollouts = samples * iterations
            row = [env if env != "synthetic" else f"synthetic step_us={step_us}", cost,
                   str(samples)]
            for k in (1, 2):
                locals_, remotes = [], []
                for _ in range(args.repeats):
                    locals_.append(local_rollouts_per_s(args.bin, flags, k, rollouts))
                    wall, _, phases = clusters[k].run_job(flags)
                    remotes.append(rollouts / wall)
                    if k == 2:
                        breakdown.setdefault(row[0], []).append(phases)
                ratio = median([r / l for r, l in zip(remotes, locals_)])
                row += [f"{median(locals_):,.0f}", f"{median(remotes):,.0f}", f"{ratio:.2f}"]
            emit("| " + " | ".join(row) + " |")
        emit()
        emit("### Coordinator time per iteration with free rollouts (synthetic, step_us = 0, "
             "T = 1, 2 workers)")
        emit()
        emit("| N | d | mean iteration wall time (ms) | per sample (us) |")
        emit("|---|---|---|---|")
        # Enough iterations that the mean is not the first ones' (warm-up, the job's start).
        for samples, base_iterations in ((100, 200), (1000, 50), (10000, 20)):
            iterations = max(2, int(base_iterations * scale))
            flags = job_flags("synthetic", 0, samples, iterations, ["--horizon", "1"])
            means = []
            for _ in range(args.repeats):
                _, history, phases = clusters[2].run_job(flags)
                secs = [h["seconds"] for h in history if "seconds" in h]
                means.append(sum(secs) / len(secs))
                breakdown.setdefault(f"free rollouts, N = {samples}", []).append(phases)
            mean = median(means)
            emit(f"| {samples} | 4 | {mean * 1e3:.2f} | {mean / samples * 1e6:.1f} |")
        emit()
        emit("### Where an iteration's time goes on the coordinator (2 workers; microseconds "
             "per iteration, mean over the job" + (", median of the runs" if args.repeats > 1
                                                   else "") + ")")
        emit()
        emit("The phases (server/iteration_phases.h) add up to the time from one iteration's "
             "start to the next one's; `total` is their sum. The iteration time above "
             "(the records' `seconds`) is prepare + dispatch + wire + worker + wake + resume + "
             "test + estimate + step.")
        emit()
        emit("| case | " + " | ".join(PHASES) + " | total |")
        emit("|---|" + "---|" * (len(PHASES) + 1))
        for case, runs in breakdown.items():
            cells = [median([r[p] for r in runs]) * 1e6 for p in PHASES]
            total = median([sum(r.values()) for r in runs]) * 1e6
            emit(f"| {case} | " + " | ".join(f"{c:,.0f}" for c in cells) + f" | {total:,.0f} |")
    finally:
        for c in clusters.values():
            c.close()
    if args.output:
        with open(args.output, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
