#!/usr/bin/env bash
# Installs what rpgpe needs to build, test and plot, from Debian's packages.
# Installs only what is missing; safe to run again.
set -euo pipefail

packages=(
  cmake ninja-build g++ pkg-config
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libeigen3-dev libabsl-dev libgtest-dev libgmock-dev libbenchmark-dev
  libsqlite3-dev libcli11-dev libspdlog-dev nlohmann-json3-dev libpng-dev
  gnuplot-nox iproute2 openssl python3-yaml
  python3-venv python3-setuptools python3-wheel python3-grpcio python3-protobuf python3-numpy
  python3-pytest python3-matplotlib python3-jsonschema libcpp-httplib-dev
  clang
)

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
