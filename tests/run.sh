#!/usr/bin/env bash
# Builds rpgpe and runs the whole test suite, then the same suite under
# AddressSanitizer + UndefinedBehaviorSanitizer.
#   tests/run.sh            both builds
#   RPGPE_SANITIZE=0 tests/run.sh   only the regular build
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=$(nproc)

echo "== regular build (build/)"
deploy/build.sh build
ctest --test-dir build --output-on-failure -j "$jobs"

if [ "${RPGPE_SANITIZE:-1}" != "0" ]; then
  echo "== ASan + UBSan build (build-asan/)"
  # Debug (asserts and Eigen's checks on) at -O1: at -O0 Eigen runs about ten times slower and
  # the end-to-end tests outgrow their timeouts. RPGPE_SANITIZE also defines RPGPE_SANITIZED,
  # which tests sized to a wall-clock budget read (tests/support/process.h).
  deploy/build.sh build-asan -DRPGPE_SANITIZE=ON -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-O1 -g"
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    ctest --test-dir build-asan --output-on-failure -j "$jobs"
fi
