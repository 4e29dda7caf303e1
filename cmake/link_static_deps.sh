#!/bin/bash
# A link launcher (CMake's RULE_LAUNCH_LINK, set by rpgpe_link_static_deps in
# cmake/build_speed.cmake): runs the link command it is given with every
# system shared library of gRPC, protobuf, Abseil and their private
# dependencies (re2, c-ares, upb, address_sorting) replaced by the static
# archive Debian's -dev package ships beside it, in one --start-group, so
# the executable does not spend its start-up relocating ~50 shared libraries
# (the CLI: about 18 -> 9 ms a command, EXPERIMENTS.md). Everything else
# (libstdc++, OpenSSL, zlib, libpng, spdlog, ...) stays shared.
#
# All or nothing: when any of those libraries has no static archive, the
# command runs unchanged, so one process never mixes a static and a shared
# copy of the same library (two copies of protobuf's descriptor pool or of
# Abseil's globals would break at run time).
#
# Usage (by CMake): link_static_deps.sh COMPILER ARGS...
set -euo pipefail

is_candidate() {  # NAME (e.g. libabsl_strings): one of the libraries made static
  case "$1" in
    libabsl_* | libgrpc | libgrpc++ | libgrpc++_* | libgpr | libprotobuf | libupb \
      | libaddress_sorting | libre2 | libcares) return 0 ;;
    *) return 1 ;;
  esac
}

args=()
archives=()
declare -A seen=()
for arg in "$@"; do
  if [[ "$arg" =~ ^(/usr/lib/[^[:space:]]*/)(lib[^/]+)\.so(\.[0-9.]+)?$ ]] &&
    is_candidate "${BASH_REMATCH[2]}"; then
    archive="${BASH_REMATCH[1]}${BASH_REMATCH[2]}.a"
    if [ ! -f "$archive" ]; then
      exec "$@"  # not every one is there: link as CMake asked
    fi
    if [ -z "${seen[$archive]:-}" ]; then
      seen[$archive]=1
      archives+=("$archive")
    fi
    continue
  fi
  args+=("$arg")
done
if [ ${#archives[@]} -eq 0 ]; then
  exec "$@"
fi
# The archives' own shared dependencies (OpenSSL for gRPC's TLS, zlib) come
# after the group.
exec "${args[@]}" -Wl,--start-group "${archives[@]}" -Wl,--end-group -lssl -lcrypto -lz
