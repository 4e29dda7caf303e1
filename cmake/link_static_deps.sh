#!/bin/bash
# A link launcher (CMake's RULE_LAUNCH_LINK, set by rpgpe_link_static_deps in
# cmake/build_speed.cmake): runs the link command it is given with every
# system shared library of gRPC, protobuf, Abseil and their private
# dependencies (re2, c-ares, upb, address_sorting) replaced by the static
# archive Debian's -dev package ships beside it, in one --start-group, so
# the executable does not spend its start-up relocating ~50 shared libraries
# (the CLI: 17.3 -> 10.6 ms a command, EXPERIMENTS.md). Everything else
# (libstdc++, OpenSSL, zlib, libpng, spdlog, ...) stays shared.
#
# All or nothing: when one of those libraries has no static archive beside
# it, or is named in a form this does not rewrite (-lNAME, another
# directory), the command runs unchanged, so the executable never links a
# static and a shared copy of one library (two copies of protobuf's
# descriptor pool or of Abseil's globals would break at run time).
#
# Usage (by CMake): link_static_deps.sh COMPILER ARGS...
set -euo pipefail

candidate_name() {  # NAME (e.g. libabsl_strings): one of the libraries made static?
  case "$1" in
    libabsl_* | libgrpc | libgrpc++ | libgrpc_* | libgrpc++_* | libgrpcpp_* | libgpr \
      | libprotobuf | libprotobuf-lite | libupb | libaddress_sorting | libre2 | libcares)
      return 0 ;;
    *) return 1 ;;
  esac
}

# Names an argument links by, if it is a library: -lNAME or a path to a
# .so or .a.
library_of() {  # ARG
  local name
  case "$1" in
    -l*) echo "lib${1#-l}" ;;
    *.so | *.so.* | *.a)
      name=${1##*/}
      name=${name%%.so*}
      echo "${name%.a}"
      ;;
    *) echo "" ;;
  esac
}

args=()
archives=()
declare -A seen=()
for arg in "$@"; do
  if [[ "$arg" =~ ^(/usr/lib/[^[:space:]]*/)(lib[^/]+)\.so(\.[0-9.]+)?$ ]] &&
    candidate_name "${BASH_REMATCH[2]}"; then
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
  lib=$(library_of "$arg")
  if [ -n "$lib" ] && candidate_name "$lib"; then
    exec "$@"  # a form not rewritten: link as CMake asked
  fi
  args+=("$arg")
done
if [ ${#archives[@]} -eq 0 ]; then
  exec "$@"
fi
# The archives' own shared dependencies (OpenSSL for gRPC's TLS, zlib) come
# after the group.
exec "${args[@]}" -Wl,--start-group "${archives[@]}" -Wl,--end-group -lssl -lcrypto -lz
