#!/usr/bin/env bash
# Open3D's wheel links against libusb-1.0; Debian/Ubuntu images often lack it.
set -euo pipefail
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
