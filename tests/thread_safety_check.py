#!/usr/bin/env python3
"""Checks the lock annotations (ABSL_GUARDED_BY, ABSL_EXCLUSIVE_LOCKS_REQUIRED, ...)
of every production source file with clang's thread-safety analysis.

  tests/thread_safety_check.py --build BUILD_DIR [--source REPO]

The project builds with g++, which ignores the annotations; clang checks them. Each
translation unit of common/, service/, proto/, transport/, daemon/, server/, worker/,
experiments/ and client/ (a source file, or a unity batch of them: cmake/build_speed.cmake) is
compiled with clang++ -fsyntax-only
-Wthread-safety -Werror=thread-safety using the flags of BUILD_DIR/compile_commands.json, and
every source file in those folders must be among them. Exits 0 when every one passes, 1
otherwise, and 77 (skipped, as ctest's SKIP_RETURN_CODE) when clang++ is not installed.
"""

import argparse
import concurrent.futures
import json
import os
import re
import shlex
import shutil
import subprocess
import sys

FOLDERS = ("common", "service", "proto", "transport", "daemon", "server", "worker", "experiments",
           "client")


def clang_command(entry, clang):
    args = shlex.split(entry["command"])
    out = [clang]
    i = 1
    while i < len(args):
        a = args[i]
        i += 1
        if a in ("-o", "-MF", "-MT", "-MQ"):
            i += 1
            continue
        # The precompiled header (cmake/build_speed.cmake) is GCC's: clang cannot read it, so
        # each file is checked on its own includes, as a build without PCH compiles it.
        if a == "-include" and i < len(args) and args[i].endswith("cmake_pch.hxx"):
            i += 1
            continue
        if a in ("-c", "-MD", "-MMD", "-Winvalid-pch"):
            continue
        out.append(a)
    return out + ["-fsyntax-only", "-Wthread-safety", "-Werror=thread-safety",
                  "-Wno-unknown-warning-option", "-Wno-unused-command-line-argument"]


UNITY_INCLUDE = re.compile(r'^#include "(.+)"\s*$')


def unity_members(path):
    """The files a CMake unity batch (BUILD/.../Unity/unity_N_cxx.cxx) includes; [] otherwise."""
    if not re.search(r"/Unity/unity_\d+_cxx\.cxx$", path):
        return []
    with open(path, encoding="utf-8") as f:
        return [m.group(1) for m in map(UNITY_INCLUDE.match, f) if m]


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
    # A unity batch (cmake/build_speed.cmake) is checked as it is compiled: one translation
    # unit that includes its files, each of which it covers.
    mine = []
    covered = set()
    for e in entries:
        files = unity_members(e["file"]) or [e["file"]]
        rels = [os.path.relpath(f, args.source) for f in files]
        ours = [r for r in rels if r.split(os.sep)[0] in FOLDERS and not r.startswith("..")]
        if ours:
            mine.append((" + ".join(ours) if len(ours) > 1 else ours[0], e))
            covered.update(ours)
    # Every production source file is checked: one that is compiled but not found here would
    # pass unchecked.
    on_disk = set()
    for folder in FOLDERS:
        for root, _, files in os.walk(os.path.join(args.source, folder)):
            on_disk.update(os.path.relpath(os.path.join(root, f), args.source)
                           for f in files if f.endswith((".cc", ".c")))
    unchecked = sorted(on_disk - covered)
    if unchecked:
        print("FAIL: these source files are not in compile_commands.json, so they would go "
              "unchecked: " + ", ".join(unchecked))
        return 1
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
    print(f"{len(mine) - len(failures)}/{len(mine)} translation units ({len(covered)} files) "
          "pass clang's thread-safety analysis")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
