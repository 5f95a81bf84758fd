#!/usr/bin/env bash
# Install the Debian packages the firmware build and its tests need, if any are missing.
# As root it runs apt-get; otherwise it names the missing packages and the command, and fails.
# Usage: tools/ensure-apt.sh [PACKAGE...]   (default: the bridge firmware toolchain + simavr)
set -euo pipefail

packages=("$@")
if [ ${#packages[@]} -eq 0 ]; then
    packages=(g++ make gcc-avr avr-libc binutils-avr arduino-core-avr arduino-mk simavr libsimavr-dev)
fi

missing=()
for pkg in "${packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done
[ ${#missing[@]} -eq 0 ] && exit 0

if ! command -v apt-get >/dev/null 2>&1; then
    echo "ensure-apt: missing ${missing[*]}, and this system has no apt-get; install them by hand" >&2
    exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "ensure-apt: missing Debian packages: ${missing[*]}" >&2
    echo "ensure-apt: run:  sudo apt-get install --no-install-recommends ${missing[*]}" >&2
    exit 1
fi
echo "ensure-apt: installing ${missing[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
