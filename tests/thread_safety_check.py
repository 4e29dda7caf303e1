#!/usr/bin/env python3
"""Checks the lock annotations (ABSL_GUARDED_BY, ABSL_EXCLUSIVE_LOCKS_REQUIRED, ...)
of every production source file with clang's thread-safety analysis.

  tests/thread_safety_check.py --build BUILD_DIR [--source REPO]

The project builds with g++, which ignores the annotations; clang checks them. Each
source file of common/, proto/, net/, server/, worker/ and client/ is compiled with
clang++ -fsyntax-only -Wthread-safety -Werror=thread-safety using the flags of
BUILD_DIR/compile_commands.json. Exits 0 when every file passes, 1 otherwise, and
77 (skipped, as ctest's SKIP_RETURN_CODE) when clang++ is not installed.
"""

import argparse
import concurrent.futures
import json
import os
import shlex
import shutil
import subprocess
import sys

FOLDERS = ("common", "proto", "net", "server", "worker", "client")


def clang_command(entry, clang):
    args = shlex.split(entry["command"])
    out = [clang]
    skip = False
    for a in args[1:]:
        if skip:
            skip = False
            continue
        if a in ("-o", "-MF", "-MT", "-MQ"):
            skip = True
            continue
        if a in ("-c", "-MD", "-MMD"):
            continue
        out.append(a)
    return out + ["-fsyntax-only", "-Wthread-safety", "-Werror=thread-safety",
                  "-Wno-unknown-warning-option", "-Wno-unused-command-line-argument"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--build", required=True)
    parser.add_argument("--source", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    args = parser.parse_args()
    clang = shutil.which("clang++")
    if clang is None:
        print("SKIPPED: clang++ is not installed (deploy/install-deps.sh installs it)")
        return 77
    with open(os.path.join(args.build, "compile_commands.json"), encoding="utf-8") as f:
        entries = json.load(f)
    mine = []
    for e in entries:
        rel = os.path.relpath(e["file"], args.source)
        if rel.split(os.sep)[0] in FOLDERS and not rel.startswith(".."):
            mine.append((rel, e))
    failures = []

    def check(item):
        rel, e = item
        r = subprocess.run(clang_command(e, clang), cwd=e["directory"], capture_output=True,
                           text=True)
        return rel, r.returncode, r.stderr

    with concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        for rel, code, err in pool.map(check, sorted(mine)):
            if code != 0:
                failures.append(rel)
                print(f"FAIL {rel}\n{err}")
    print(f"{len(mine) - len(failures)}/{len(mine)} files pass clang's thread-safety analysis")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
