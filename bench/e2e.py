#!/usr/bin/env python3
"""End-to-end throughput: rollouts per second of one job through the service
(a coordinator and 1 or 2 workers on loopback, one rollout thread each)
against the in-process trainer with 1 or 2 threads, on the same spec; where
a whole job's wall time goes, service against in-process (the CLI processes,
the job on the coordinator, its iterations); the coordinator's time per
iteration as N and d grow; and where an iteration's time goes on the
coordinator, phase by phase (rpgpe_iteration_phase_seconds scraped from its
/metrics before and after each job: docs/observability.md).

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
        start, start_unix = time.monotonic(), time.time()
        job = json.loads(run([rpgpe, "submit", "--output", "json", "--coordinator",
                              self.address] + flags))
        job_id = job["id"]
        run([rpgpe, "watch", job_id, "--coordinator", self.address])
        wall = time.monotonic() - start
        end_unix = time.time()
        # The job's life on the coordinator (its clock is this machine's: unix ms).
        status = json.loads(run([rpgpe, "status", job_id, "--output", "json", "--coordinator",
                                 self.address]))
        self.last_timeline = (status["created_unix_ms"] / 1e3 - start_unix,
                              (status["updated_unix_ms"] - status["created_unix_ms"]) / 1e3,
                              end_unix - status["updated_unix_ms"] / 1e3)
        history = [json.loads(l) for l in run(
            [rpgpe, "history", job_id, "--output", "json", "--coordinator",
             self.address]).splitlines() if l.strip()]  # {"type": "iteration", ...} lines
        after = self.phase_totals()
        phases = {}
        for phase in PHASES:
            s1, c1 = after.get(phase, (0.0, 0))
            s0, c0 = before.get(phase, (0.0, 0))
            phases[phase] = (s1 - s0) / (c1 - c0) if c1 > c0 else 0.0
        # The job's whole time in iterations: every phase of every iteration (the phases'
        # totals are per iteration; the last iteration has no next one to schedule).
        self.last_iterations_seconds = sum(
            after.get(p, (0.0, 0))[0] - before.get(p, (0.0, 0))[0] for p in PHASES)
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


def local_job(bin_dir, flags, threads):
    """Runs the job in-process: (wall seconds, the sum of its iterations' `seconds`)."""
    start = time.monotonic()
    out = run([os.path.join(bin_dir, "rpgpe"), "local", "--threads", str(threads), "--output",
               "json"] + flags)
    wall = time.monotonic() - start
    records = [json.loads(line) for line in out.splitlines() if line.strip()]
    return wall, sum(r["seconds"] for r in records if "seconds" in r and "iteration" in r)


def cli_start_seconds(bin_dir, repeats=9):
    """The median wall time of `rpgpe --version` started from here: what every CLI process
    costs before it does anything (exec, loading, static initialization, exit)."""
    times = []
    for _ in range(repeats):
        start = time.monotonic()
        run([os.path.join(bin_dir, "rpgpe"), "--version"])
        times.append(time.monotonic() - start)
    return statistics.median(times)


def emit_job_breakdown(emit, jobs, cli_start, median):
    """The table of where a whole job's wall time goes, service against in-process."""
    emit("### Where a job's wall time goes (2 workers against 2 threads; ms per job" +
         (", median of the runs)" if len(next(iter(jobs.values()), [])) > 1 else ")"))
    emit()
    emit("Service, on one clock (this machine's; the coordinator's `created_unix_ms` and "
         "`updated_unix_ms` of the job): `to the job` from the start of `rpgpe submit` to the "
         "job's creation (the CLI's start, connecting, the request); `on the coordinator` "
         "from its creation to its end, of which `iterations` is every phase of every "
         "iteration (the coordinator's /metrics) and `other` the rest (the durable submit, "
         "scheduling, the final result); `after` from the job's end until `rpgpe watch` has "
         "exited (the last message, the process's exit; `rpgpe watch` itself started while the "
         "job ran). In-process (`rpgpe local`): `CLI start` is `rpgpe --version`'s wall time "
         f"from here ({cli_start * 1e3:.1f} ms: exec, loading, static initialization, exit), "
         "`iterations` its records' `seconds`, `other` the rest (set-up, the final result). "
         "`ratio` is in-process wall / service wall; `with equal iterations` the ratio if the "
         "service's iterations took the in-process time and nothing else changed; "
         "`iterations only` the ratio of the iteration times alone.")
    emit()
    emit("| case | service wall | to the job | on the coordinator | iterations | other | after "
         "| in-process wall | CLI start | iterations | other | ratio | with equal iterations | "
         "iterations only |")
    emit("|---|" + "---|" * 13)
    for case, runs in jobs.items():
        def m(key):
            return median([r[key] for r in runs])
        wall, its = m("wall"), m("iterations")
        to_job, on_coord, after = (median([r["timeline"][i] for r in runs]) for i in range(3))
        lwall, lits = m("local_wall"), m("local_iterations")
        ratio = median([r["local_wall"] / r["wall"] for r in runs])
        equal = median([r["local_wall"] / (r["wall"] - r["iterations"] + r["local_iterations"])
                        for r in runs])
        only = median([r["local_iterations"] / r["iterations"] for r in runs])
        cells = [wall, to_job, on_coord, its, on_coord - its, after, lwall, cli_start, lits,
                 lwall - cli_start - lits]
        emit(f"| {case} | " + " | ".join(f"{c * 1e3:,.1f}" for c in cells) +
             f" | {ratio:.2f} | {equal:.2f} | {only:.2f} |")
    emit()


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
    jobs = {}  # case -> [per-run {part: seconds}] (2 workers, 2 threads)
    cli_start = cli_start_seconds(args.bin)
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
                    local_wall, local_iterations = local_job(args.bin, flags, k)
                    locals_.append(rollouts / local_wall)
                    cluster = clusters[k]
                    wall, _, phases = cluster.run_job(flags)
                    remotes.append(rollouts / wall)
                    if k == 2:
                        breakdown.setdefault(row[0], []).append(phases)
                        jobs.setdefault(row[0], []).append({
                            "local_wall": local_wall, "local_iterations": local_iterations,
                            "wall": wall, "timeline": cluster.last_timeline,
                            "iterations": cluster.last_iterations_seconds})
                ratio = median([r / l for r, l in zip(remotes, locals_)])
                row += [f"{median(locals_):,.0f}", f"{median(remotes):,.0f}", f"{ratio:.2f}"]
            emit("| " + " | ".join(row) + " |")
        emit()
        emit_job_breakdown(emit, jobs, cli_start, median)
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
