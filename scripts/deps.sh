#!/usr/bin/env bash
# Installs the Debian packages magrig needs that are not installed yet (sourced by demo and test).
set -euo pipefail
MAGRIG_PACKAGES=(
  build-essential cmake ninja-build pkg-config python3 clang libclang-rt-14-dev
  libmodbus-dev libboost-dev libspdlog-dev nlohmann-json3-dev libgtest-dev libgmock-dev
  libeigen3-dev libceres-dev libsqlite3-dev libsystemd-dev libcli11-dev libbenchmark-dev
  mbpoll python3-pymodbus python3-serial python3-serial-asyncio python3-yaml socat systemd
  chromium libjs-three python3-venv python3-setuptools python3-wheel
  help2man groff-base dpkg-dev
  libpq-dev postgresql-15 prometheus-cpp-dev openssl
)
missing=()
for p in "${MAGRIG_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "magrig: installing ${missing[*]}" >&2
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
fi
