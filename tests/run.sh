#!/usr/bin/env bash
# Builds rpgpe and runs the whole test suite twice: in the regular build (build/), then in an
# AddressSanitizer + UndefinedBehaviorSanitizer build (build-asan/). The README's test command
# and .ci/run call it.
#
#   tests/run.sh                      both passes, every test
#   RPGPE_SANITIZE=0 tests/run.sh     only the regular pass
#   tests/run.sh --quick              the inner loop: the regular pass without the deployment
#                                     tests (label deploy: the image, SLURM, the deploy files)
#                                     and without the sanitizer pass. Not what CI runs.
#
# The schedule (docs/testing.md has the minutes of each part):
#   1. tests/check-tools.sh: every command the tests use is installed, or a clear error now
#      rather than deep inside a test after the build.
#   2. The regular build, on every core.
#   3. The regular tests and, beside them, the sanitizer build at the lowest CPU priority
#      (nice 19): the tests come first on the CPU and the compile takes what they leave while
#      they wait (the container test on Debian's archive, the keepalive test's idle minute, the
#      end-to-end tests on their timers).
#   4. The sanitizer tests as soon as their build is done, beside what is left of the regular
#      pass (the container test, usually).
# Lines of the concurrent parts are prefixed with the part's name ("regular|", "asan-build|",
# "asan|"); each part's result and wall time is printed when it ends, and a summary at the end.
# Exit 0 when every test of every pass passed; 1 otherwise. As root no test may be skipped:
# the deployment tests skip only without root or without their tools, and check-tools.sh
# requires those tools as root, so a skip there is a failure of the set-up, not a pass.
set -euo pipefail
cd "$(dirname "$0")/.."
quick=0
case "${1:-}" in
  --quick) quick=1 ;;
  "") ;;
  *) echo "usage: tests/run.sh [--quick]" >&2; exit 2 ;;
esac
jobs=$(nproc)
t0=$SECONDS
say() { echo "== [$((SECONDS - t0)) s] $*"; }

# Runs "$@" with every output line prefixed by "$1| " (line-buffered); returns its status.
prefixed() {
  local name=$1
  shift
  set +e
  "$@" 2>&1 | sed -u "s/^/$name| /"
  local rc=${PIPESTATUS[0]}
  set -e
  return "$rc"
}

# ctest for BUILD_DIR with ctest's skip list checked: as root, a skipped test fails the pass.
run_ctest() {  # BUILD_DIR [ctest args...]
  local dir=$1
  shift
  local log
  log=$(mktemp)
  local rc=0
  # Every test's output, also of those that passed, in BUILD_DIR/ctest-junit.xml.
  ctest --test-dir "$dir" --output-on-failure --output-junit "$PWD/$dir/ctest-junit.xml" "$@" 2>&1 |
    tee "$log" || rc=$?
  if [ "$(id -u)" -eq 0 ] && grep -q '\*\*\*Skipped\|Not Run' "$log"; then
    echo "tests/run.sh: as root every test runs; these were skipped (their output says why):"
    grep '\*\*\*Skipped\|Not Run' "$log"
    rc=1
  fi
  rm -f "$log"
  return "$rc"
}

tests/check-tools.sh

say "regular build (build/)"
build_start=$SECONDS
# deploy/build.sh's RelWithDebInfo (-O2, asserts off) with line tables for debug information
# (-g1): what a backtrace or gdb's `bt` reads, at a third less compile than -g.
deploy/build.sh build -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O2 -g1 -DNDEBUG" \
  -DCMAKE_C_FLAGS_RELWITHDEBINFO="-O2 -g1 -DNDEBUG"
say "regular build done in $((SECONDS - build_start)) s"

# Tests that mostly wait (on daemons, timers, the network) run beside each other beyond the
# core count; tests/CMakeLists.txt gives the CPU-heavy ones PROCESSORS so that they do not
# crowd each other (ctest counts PROCESSORS against -j).
ctest_jobs=$((2 * jobs))
ctest_regular_args=(-j "$ctest_jobs")
if [ "$quick" = 1 ]; then
  ctest_regular_args+=(-LE deploy)
  export RPGPE_SANITIZE=0
fi

asan_build_pid=""
if [ "${RPGPE_SANITIZE:-1}" != "0" ]; then
  say "sanitizer build (build-asan/) starts beside the regular tests, at nice 19"
  # Debug (asserts and Eigen's checks on) at -O0, where the sanitizers check the most and the
  # compile is fastest, but the numerical core at -O1 (common/CMakeLists.txt: Eigen at -O0 runs
  # about ten times slower, and the end-to-end tests spend their time there); -g1 (line
  # tables) is all a sanitizer report reads. RPGPE_SANITIZE also defines RPGPE_SANITIZED, which
  # tests sized to a wall-clock budget read (tests/support/process.h). No benchmarks: nothing in
  # this pass runs them.
  (
    s=$SECONDS
    rc=0
    prefixed asan-build nice -n 19 deploy/build.sh build-asan -DRPGPE_SANITIZE=ON \
      -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-O0 -g1" \
      -DRPGPE_BUILD_BENCHMARKS=OFF || rc=$?
    echo "== [$((SECONDS - t0)) s] sanitizer build: $([ $rc -eq 0 ] && echo done || echo "FAILED ($rc)") in $((SECONDS - s)) s"
    exit $rc
  ) &
  asan_build_pid=$!
fi

say "regular tests (build/, ctest -j $ctest_jobs)"
(
  s=$SECONDS
  rc=0
  prefixed regular run_ctest build "${ctest_regular_args[@]}" || rc=$?
  echo "== [$((SECONDS - t0)) s] regular tests: $([ $rc -eq 0 ] && echo passed || echo "FAILED ($rc)") in $((SECONDS - s)) s"
  exit $rc
) &
regular_pid=$!

asan_rc=0
if [ -n "$asan_build_pid" ]; then
  asan_build_rc=0
  wait "$asan_build_pid" || asan_build_rc=$?
  if [ "$asan_build_rc" -eq 0 ]; then
    say "sanitizer tests (build-asan/, ctest -j $ctest_jobs)"
    s=$SECONDS
    ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
      prefixed asan run_ctest build-asan -j "$ctest_jobs" || asan_rc=$?
    say "sanitizer tests: $([ $asan_rc -eq 0 ] && echo passed || echo "FAILED ($asan_rc)") in $((SECONDS - s)) s"
  else
    asan_rc=$asan_build_rc
  fi
fi
regular_rc=0
wait "$regular_pid" || regular_rc=$?

say "summary: regular tests $([ $regular_rc -eq 0 ] && echo passed || echo FAILED)$(
  [ -n "$asan_build_pid" ] && echo ", sanitizer pass $([ $asan_rc -eq 0 ] && echo passed || echo FAILED)")"
[ "$regular_rc" -eq 0 ] && [ "$asan_rc" -eq 0 ]
