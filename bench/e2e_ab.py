#!/usr/bin/env python3
"""Two builds against each other on bench/e2e.py's jobs: a cluster of a
coordinator and 2 workers (one rollout thread each) from each of two bin
directories, started side by side on this machine, and every case's job run
on one then the other in alternating order, pair by pair.

    bench/e2e_ab.py --before DIR --after DIR [--repeats R]

For each case: the median iteration time (the records' `seconds`) of each
build, the median over the pairs of after / before, the job's wall time
(submit, then watch), and the coordinator's `worker` and `wire` phases per
iteration (docs/observability.md). To compare one binary, copy a bin
directory and replace only that binary in the copy.
"""
import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import e2e  # noqa: E402

CASES = [
    ("free rollouts, N = 100", e2e.job_flags("synthetic", 0, 100, 200, ["--horizon", "1"])),
    ("mountain car", e2e.job_flags("mountain-car", 0, 100, 60)),
    ("100 us rollouts", e2e.job_flags("synthetic", 10, 100, 40)),
    ("1 ms rollouts", e2e.job_flags("synthetic", 100, 100, 10)),
]


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", required=True, help="bin directory of the baseline")
    parser.add_argument("--after", required=True, help="bin directory of the change")
    parser.add_argument("--repeats", type=int, default=9, help="pairs of jobs per case")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats: must be at least 1, got {args.repeats}")
    builds = {"before": args.before, "after": args.after}
    clusters = {}
    runs = {}  # (case, build) -> [(mean iteration s, wall s, worker s, wire s)]
    try:
        for name, path in builds.items():
            clusters[name] = e2e.Cluster(path, 2)
        for r in range(args.repeats):
            order = ["before", "after"] if r % 2 == 0 else ["after", "before"]
            for name in order:
                for case, flags in CASES:
                    wall, history, phases = clusters[name].run_job(flags)
                    secs = [h["seconds"] for h in history if "seconds" in h]
                    runs.setdefault((case, name), []).append(
                        (sum(secs) / len(secs), wall, phases["worker"], phases["wire"]))
    finally:
        for c in clusters.values():
            c.close()
    median = statistics.median
    print(f"Every cell: the median of {args.repeats} jobs; after / before: the median of the "
          "pairs' ratios.")
    print()
    print("| case | iteration before (us) | after (us) | after / before | job wall before / after "
          "(ms) | worker phase before / after (us) | wire before / after (us) |")
    print("|---|---|---|---|---|---|---|")
    for case, _ in CASES:
        b, a = runs[(case, "before")], runs[(case, "after")]
        ratio = median([x[0] / y[0] for x, y in zip(a, b)])

        def m(rs, i):
            return median([x[i] for x in rs])
        print(f"| {case} | {m(b, 0) * 1e6:,.0f} | {m(a, 0) * 1e6:,.0f} | {ratio:.3f} | "
              f"{m(b, 1) * 1e3:.1f} / {m(a, 1) * 1e3:.1f} | {m(b, 2) * 1e6:,.0f} / "
              f"{m(a, 2) * 1e6:,.0f} | {m(b, 3) * 1e6:,.0f} / {m(a, 3) * 1e6:,.0f} |")


if __name__ == "__main__":
    sys.exit(main())
