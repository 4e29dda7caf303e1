"""Issue 31's targets: `rpgpe.train(..., preset="field")` on the Gymnasium stand-ins, 5 seeds.

    build/python-venv/bin/python bench/preset_targets.py [ENV_ID [JSON_OVERRIDES [SEEDS]]]

ENV_ID: Pendulum-v1, MountainCarContinuous-v0 or CartPole-v1 (default: all three, with the
environment alone: what issue 31's targets are about). SEEDS: FIRST-LAST (default 1-5, the
targets' seeds; EXPERIMENTS.md also reports 6-10). Gymnasium is not installable here: the
ids are served by tests/python/standins/gymnasium (the SDK's Pendulum-v1 port, the faithful
MountainCarContinuous-v0, Gymnasium's discrete CartPole-v1). Prints one line per seed: the
job's final test return (100 test episodes, the preset's N = 50 and 300 iterations) and its
wall time.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "python" / "standins"))

import rpgpe  # noqa: E402

DEFAULT_RUNS = [("Pendulum-v1", {}), ("MountainCarContinuous-v0", {}), ("CartPole-v1", {})]


def main() -> None:
    runs = DEFAULT_RUNS
    if len(sys.argv) > 1:
        runs = [(sys.argv[1], json.loads(sys.argv[2]) if len(sys.argv) > 2 else {})]
    first, last = (int(s) for s in (sys.argv[3] if len(sys.argv) > 3 else "1-5").split("-"))
    seeds = list(range(first, last + 1))
    for env_id, overrides in runs:
        returns = []
        for seed in seeds:
            started = time.time()
            run = rpgpe.train(rpgpe.gymnasium_env(env_id), preset="field", seed=seed,
                              progress=False, processes=2, **overrides)
            returns.append(run.result.test_return)
            print(f"{env_id} {json.dumps(overrides)} seed {seed}: test return "
                  f"{run.result.test_return:.1f} ({time.time() - started:.0f} s)", flush=True)
        print(f"{env_id} {json.dumps(overrides)}: seeds {seeds}, test returns "
              f"{', '.join(f'{r:.1f}' for r in returns)}", flush=True)


if __name__ == "__main__":
    main()
