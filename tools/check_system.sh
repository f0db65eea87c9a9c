#!/usr/bin/env bash
set -euo pipefail
# The install's peak disk use is ~8.3 GB (PyTorch's Linux wheel brings ~4 GB of CUDA libraries); a full
# disk otherwise surfaces as pip's bare "No space left on device" halfway through.
free_kb=$(df -Pk . | awk 'NR==2 {print $4}')
if [ "$free_kb" -lt $((9 * 1024 * 1024)) ]; then
  echo "warning: $((free_kb / 1024 / 1024)) GB free on this disk; the install needs about 9 GB (PyTorch with its CUDA libraries)" >&2
fi
# Open3D's wheel links against libusb-1.0; Debian/Ubuntu images often lack it.
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing libusb-1.0-0 (needed by Open3D) with apt-get..."
  (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1; }) \
    || { echo "error: could not install libusb-1.0-0; install it (apt-get install libusb-1.0-0) and rerun" >&2; exit 1; }
  exit 0
fi
echo "error: Open3D needs the system library libusb-1.0: install the package libusb-1.0-0 (Debian/Ubuntu: sudo apt-get install libusb-1.0-0) and rerun" >&2
exit 1
