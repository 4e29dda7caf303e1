#!/usr/bin/env bash
# Checks that every command and Python module the test suite uses is installed, before anything
# is built, and names the Debian package of each one that is missing.
#
#   tests/check-tools.sh            what the README's test command needs (tests/run.sh calls it)
#   tests/check-tools.sh --list     print the table of what is checked, one "what package" a line
#
# As root it also checks what the deployment tests need (podman and its network stack,
# debootstrap, SLURM and munge): tests/run.sh runs them as root, and a tool missing there would
# otherwise surface deep inside container_test or slurm_test (netavark without iptables fails
# only after the image is built). Without root those tests are skipped with the reason printed,
# so their tools are not required.
#
# Exit 0 when everything is there, 1 with one line per missing tool otherwise. The packages are
# the ones deploy/install-deps.sh installs: a line here without a package there is a bug, and
# tests/deploy_test.py checks that the two lists agree.
set -euo pipefail

# "command package" pairs: a command on PATH (or an absolute path) and the Debian package that
# provides it.
always=(
  "cmake cmake"
  "ninja ninja-build"
  "g++ g++"
  "cc gcc"
  "pkg-config pkg-config"
  "protoc protobuf-compiler"
  "grpc_cpp_plugin protobuf-compiler-grpc"
  "grpc_python_plugin protobuf-compiler-grpc"
  "clang++ clang"
  "gnuplot gnuplot-nox"
  "openssl openssl"
  "ip iproute2"
  "/usr/bin/python3 python3"
)
# Python modules of Debian's /usr/bin/python3 (the SDK's venv is made from it) and the package
# of each.
python_modules=(
  "venv python3-venv"
  "ensurepip python3-venv"
  "setuptools python3-setuptools"
  "wheel python3-wheel"
  "grpc python3-grpcio"
  "google.protobuf python3-protobuf"
  "numpy python3-numpy"
  "pytest python3-pytest"
  "matplotlib python3-matplotlib"
  "jsonschema python3-jsonschema"
  "yaml python3-yaml"
)
# As root: deploy/container-test.sh and deploy/slurm/slurm-test.sh.
as_root=(
  "podman podman"
  "podman-compose podman-compose"
  "runc runc"
  "/usr/lib/podman/netavark netavark"
  "/usr/lib/podman/aardvark-dns aardvark-dns"
  "iptables iptables"
  "catatonit catatonit"
  "debootstrap debootstrap"
  "slurmctld slurm-wlm"
  "slurmd slurm-wlm"
  "sbatch slurm-wlm"
  "munged munge"
  "mungekey munge"
  "setpriv util-linux"
)

if [ "${1:-}" = "--list" ]; then
  printf '%s\n' "${always[@]}" "${python_modules[@]}" "${as_root[@]}"
  exit 0
fi

missing=()
check_commands() {
  local pair tool package
  for pair in "$@"; do
    tool=${pair% *}
    package=${pair#* }
    if [[ $tool == /* ]]; then
      [ -x "$tool" ] && continue
    else
      command -v "$tool" >/dev/null && continue
    fi
    missing+=("$tool (Debian package $package)")
  done
}
check_commands "${always[@]}"
if [ -x /usr/bin/python3 ]; then
  for pair in "${python_modules[@]}"; do
    module=${pair% *}
    /usr/bin/python3 -c "import $module" 2>/dev/null ||
      missing+=("Python module $module for /usr/bin/python3 (Debian package ${pair#* })")
  done
fi
if [ "$(id -u)" -eq 0 ]; then
  check_commands "${as_root[@]}"
fi

if [ ${#missing[@]} -gt 0 ]; then
  echo "check-tools: the test suite needs what is not installed here:" >&2
  printf '  %s\n' "${missing[@]}" >&2
  echo "check-tools: deploy/install-deps.sh installs all of them (the README's test command runs it first)" >&2
  exit 1
fi
echo "check-tools: every command and module the tests use is installed$([ "$(id -u)" -eq 0 ] && echo ", the deployment tests' too (root)")"
