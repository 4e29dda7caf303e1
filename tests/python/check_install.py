"""The documented install of the SDK, from a clean copy of the sources (ctest:
python_sdk_install_test; issue 29).

    /usr/bin/python3 tests/python/check_install.py SOURCE_DIR BUILD_DIR

What docs/python.md tells a user to type, in a fresh venv over Debian's packages:
`pip install --no-index --no-build-isolation ./python`, with nothing from a build tree: its
setup.py then compiles the extension rpgpe._core itself (CMake, target rpgpe_core). The
sources are copied first (without build trees or .git), so the in-place build writes nowhere
near the checkout the rest of the suite uses. Then the installed package trains an lq job in
process (rpgpe.train on the SDK's lq port) and its history must equal, bit for bit, `rpgpe
local` of BUILD_DIR's C++ binaries: the extension built by pip computes what the tree's
workers compute. Exit 0 when it does; 1 with the reason otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LQ_FLAGS = ["--env", "lq", "--samples", "24", "--iterations", "5", "--seed", "11",
            "--test-episodes", "6", "--test-interval", "2", "--method", "r-pgpe-ob"]
TRAIN = """
import json, sys
import rpgpe
from rpgpe.envs.lq import LQ
run = rpgpe.train(LQ, samples=24, iterations=5, seed=11, test_episodes=6, test_interval=2,
                  method="r-pgpe-ob", processes=2, progress=False)
print(json.dumps({"core": rpgpe._core.__file__,
                  "records": [[r.mean_return, r.eta_next.tolist(), r.tau_next.tolist(),
                               r.test_return] for r in run.records],
                  "test_return": run.result.test_return}))
"""

IGNORED = shutil.ignore_patterns(".git", "build", "build-*", "*.egg-info", "__pycache__")


def main() -> int:
    source, build = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
    env = {k: v for k, v in os.environ.items()
           if k not in ("RPGPE_CORE_EXTENSION", "LD_PRELOAD", "PYTHONPATH")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    with tempfile.TemporaryDirectory(prefix="rpgpe-install-") as tmp:
        copy = Path(tmp) / "rpgpe"
        shutil.copytree(source, copy, ignore=IGNORED, symlinks=True)
        venv = Path(tmp) / "venv"
        subprocess.run(["/usr/bin/python3", "-m", "venv", "--system-site-packages", str(venv)],
                       check=True, env=env)
        start = time.monotonic()
        pip = subprocess.run([str(venv / "bin" / "pip"), "install", "--no-index",
                              "--no-build-isolation", "./python"], cwd=copy, env=env,
                             capture_output=True, text=True)
        seconds = time.monotonic() - start
        if pip.returncode != 0:
            print(f"check_install: pip install failed ({pip.returncode}):\n{pip.stdout}\n"
                  f"{pip.stderr}")
            return 1
        print(f"check_install: pip install --no-index --no-build-isolation ./python took "
              f"{seconds:.0f} s (rpgpe._core compiled by setup.py)")
        ours = subprocess.run([str(venv / "bin" / "python"), "-c", TRAIN], cwd=tmp, env=env,
                              capture_output=True, text=True)
        if ours.returncode != 0:
            print(f"check_install: rpgpe.train failed:\n{ours.stderr}")
            return 1
        trained = json.loads(ours.stdout.strip().splitlines()[-1])
        if not trained["core"].startswith(str(venv)):
            print(f"check_install: rpgpe._core came from {trained['core']}, not the new venv")
            return 1
        local = subprocess.run([str(build / "bin" / "rpgpe"), "local", *LQ_FLAGS, "--output",
                                "json"], capture_output=True, text=True, check=True)
        lines = [json.loads(line) for line in local.stdout.splitlines() if line.startswith("{")]
        expected = [[r["mean_return"], r["eta_next"], r["tau_next"], r.get("test_return")]
                    for r in lines if r["type"] == "iteration"]
        [result] = [r for r in lines if r["type"] == "result"]
        if trained["records"] != expected or trained["test_return"] != result["test_return"]:
            print("check_install: the installed extension's history differs from rpgpe local's:"
                  f"\n  ours  {trained}\n  local {expected} {result['test_return']}")
            return 1
    print("check_install: the pip-built extension gives rpgpe local's history, bit for bit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
