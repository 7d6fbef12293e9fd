#!/usr/bin/env bash
# Installs the Debian 12 packages brickray builds against (see ../shared/TOOLCHAIN.md), only
# those that are missing, so it is cheap to re-run. Needs root or sudo for apt-get.
# Extra package names as arguments are installed too (benchmark scripts ask for their plots').
set -euo pipefail

PACKAGES=(
  cmake ninja-build pkg-config g++
  libembree-dev libopenimageio-dev libzstd-dev
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libopenvdb-dev libboost-iostreams-dev libtbb-dev
  libgtest-dev googletest libbenchmark-dev nlohmann-json3-dev
  libcli11-dev libspdlog-dev libfmt-dev libhwy-dev libnifti2-dev libteem-dev
  libassimp-dev
  "$@"
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#PACKAGES[@]} packages present"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
echo "setup: installing ${#missing[@]} missing package(s): ${missing[*]}"
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -qq
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
