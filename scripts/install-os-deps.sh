#!/usr/bin/env bash
# Installs the Debian/Ubuntu packages lidarbench needs, only those that are missing.
# open3d needs libusb-1.0-0, libgomp1 and libGL; browser tests need chromium;
# the PostgreSQL test needs a server; bench/ndt_vs_pcl needs libpcl-dev (BENCH=1).
set -euo pipefail
want=(libusb-1.0-0 libgomp1 libgl1 libegl1 chromium fonts-liberation)
[ "${WITH_POSTGRES:-1}" = 1 ] && want+=(postgresql)
[ "${BENCH:-0}" = 1 ] && want+=(libpcl-dev cmake g++ hyperfine)
missing=()
for p in "${want[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
  echo "lidarbench: please install these packages with your package manager: ${missing[*]}" >&2
  exit 1
fi
as_root=()
[ "$(id -u)" -ne 0 ] && as_root=(sudo)
echo "Installing OS packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
"${as_root[@]}" apt-get update -qq
"${as_root[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
