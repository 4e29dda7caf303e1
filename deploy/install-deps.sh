#!/usr/bin/env bash
# Installs what rpgpe needs from Debian's packages. Installs only what is missing; safe to
# run again.
#   deploy/install-deps.sh               build, test and plot: the README's commands
#   deploy/install-deps.sh --build-only  only what building the three binaries needs
#                                        (cmake -DRPGPE_BUILD_TESTS=OFF; deploy/Dockerfile)
set -euo pipefail

# Building rpgpe, rpgpe-coordinator and rpgpe-worker.
packages=(
  cmake ninja-build g++ pkg-config
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libeigen3-dev libabsl-dev
  libsqlite3-dev libcli11-dev libspdlog-dev nlohmann-json3-dev libpng-dev libcpp-httplib-dev
)
case "${1:-}" in
  --build-only) ;;
  "")
    packages+=(
      # The tests, benchmarks, figures and the lint check.
      libgtest-dev libgmock-dev libbenchmark-dev gnuplot-nox iproute2 openssl python3-yaml
      python3-venv python3-setuptools python3-wheel python3-grpcio python3-protobuf
      python3-numpy python3-pytest python3-matplotlib python3-jsonschema clang
      python3-dev pybind11-dev python3-pybind11 python3-tqdm
      # lld links the test binaries in a third of GNU ld's time (cmake/build_speed.cmake).
      lld
      # deploy/container-test.sh (images built and run with podman) and
      # deploy/slurm/slurm-test.sh (a one-node SLURM cluster). netavark sets up container
      # networks through the iptables command, which no package depends on (podman only
      # suggests it): without it every container on a network fails to start ("netavark: No
      # such file or directory (os error 2)"). tests/check-tools.sh checks it.
      podman podman-compose runc netavark aardvark-dns iptables catatonit debootstrap slurm-wlm
      munge
    )
    ;;
  *)
    echo "usage: deploy/install-deps.sh [--build-only]" >&2
    exit 2
    ;;
esac

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: everything is installed"
  exit 0
fi
echo "install-deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
