#!/usr/bin/env python3
"""Writes the gtest flag files that make one ctest entry run exactly one test file's tests.

  tests/test_groups.py --binary BIN --out-dir DIR ENTRY...

Test files are compiled into a few group binaries in unity batches (tests/CMakeLists.txt,
rpgpe_test_group), and each ctest entry still runs one file's tests, and only those:
`BIN --gtest_flagfile=DIR/NAME.flags`. The tests of each file are read from the binary itself
(`--gtest_list_tests --gtest_output=json`, which names every test's source file), so nothing
is parsed from the sources.

ENTRY is NAME=FILE[,+PATTERN][,-PATTERN]: the ctest entry NAME runs the tests defined in FILE
(a path relative to the repository root) that match the positive gtest PATTERN, if given, and
not the negative one. The script fails (and with it the build) unless every test in the binary
is run by exactly one entry and every entry runs at least one test: no test can be left out
by a rename, a new file or a misplaced pattern.
"""

import argparse
import fnmatch
import json
import os
import subprocess
import sys
import tempfile


def matches(name, pattern):
    return any(fnmatch.fnmatchcase(name, p) for p in pattern.split(":"))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--binary", required=True)
    parser.add_argument("--out-dir", required=True)
    parser.add_argument("--source", required=True, help="repository root")
    parser.add_argument("entries", nargs="+")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        listing = os.path.join(tmp, "tests.json")
        r = subprocess.run([args.binary, "--gtest_list_tests", f"--gtest_output=json:{listing}"],
                           capture_output=True, text=True)
        if r.returncode != 0 or not os.path.exists(listing):
            sys.exit(f"test_groups: {args.binary} --gtest_list_tests failed ({r.returncode}):\n"
                     f"{r.stdout}{r.stderr}")
        with open(listing, encoding="utf-8") as f:
            suites = json.load(f)["testsuites"]

    by_file = {}
    for suite in suites:
        for test in suite["testsuite"]:
            name = f"{suite['name']}.{test['name']}"
            rel = os.path.relpath(os.path.realpath(test["file"]), os.path.realpath(args.source))
            by_file.setdefault(rel, []).append(name)

    runs = {}  # test -> the entries that run it
    os.makedirs(args.out_dir, exist_ok=True)
    for entry in args.entries:
        name, spec = entry.split("=", 1)
        parts = spec.split(",")
        file, positive, negative = parts[0], None, None
        for p in parts[1:]:
            if p.startswith("+"):
                positive = p[1:]
            elif p.startswith("-"):
                negative = p[1:]
            else:
                sys.exit(f"test_groups: {entry}: expected +PATTERN or -PATTERN, got {p!r}")
        tests = [t for t in by_file.get(file, [])
                 if (positive is None or matches(t, positive))
                 and (negative is None or not matches(t, negative))]
        if not tests:
            sys.exit(f"test_groups: entry {name} runs no test of {file} in {args.binary}")
        for t in tests:
            runs.setdefault(t, []).append(name)
        with open(os.path.join(args.out_dir, f"{name}.flags"), "w", encoding="utf-8") as f:
            f.write("--gtest_filter=" + ":".join(tests) + "\n")

    everything = [t for tests in by_file.values() for t in tests]
    unrun = [t for t in everything if t not in runs]
    twice = [f"{t} ({', '.join(e)})" for t, e in runs.items() if len(e) > 1]
    if unrun or twice:
        sys.exit(f"test_groups: in {args.binary}, every test must be run by exactly one ctest "
                 f"entry; run by none: {unrun}; by several: {twice}")
    print(f"test_groups: {os.path.basename(args.binary)}: {len(everything)} tests in "
          f"{len(args.entries)} entries")


if __name__ == "__main__":
    main()
