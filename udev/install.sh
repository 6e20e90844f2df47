#!/usr/bin/env bash
# Installs threadgauge's udev rules (laser controller and camera names and permissions) and reloads
# udev. Run as root: sudo udev/install.sh [--dry-run]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
rules="$here/99-threadgauge.rules"
dest="${UDEV_RULES_DIR:-/etc/udev/rules.d}"
dry=0
[ "${1:-}" = "--dry-run" ] && dry=1

run() { if [ "$dry" -eq 1 ]; then echo "would run: $*"; else "$@"; fi; }

if [ "$dry" -eq 0 ] && [ "$(id -u)" -ne 0 ]; then
  echo "error: installing udev rules needs root (try: sudo $0)" >&2
  exit 1
fi
[ -f "$rules" ] || { echo "error: $rules is missing" >&2; exit 1; }

run install -d -m 0755 "$dest"
run install -m 0644 "$rules" "$dest/99-threadgauge.rules"
if command -v udevadm >/dev/null 2>&1; then
  if udevadm verify --help >/dev/null 2>&1; then
    run udevadm verify "$dest/99-threadgauge.rules"
  fi
  run udevadm control --reload-rules
  run udevadm trigger --subsystem-match=tty --subsystem-match=video4linux --subsystem-match=usb
else
  echo "note: udevadm not found; the rules take effect when udev next starts" >&2
fi
for g in dialout video plugdev; do
  if getent group "$g" >/dev/null 2>&1; then
    echo "add users to group $g: usermod -aG $g USER (then log in again)"
  fi
done
if [ "$dry" -eq 1 ]; then echo "dry run: nothing installed"; else echo "installed $dest/99-threadgauge.rules"; fi
