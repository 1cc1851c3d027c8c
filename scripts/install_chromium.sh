#!/usr/bin/env bash
# Debian's chromium for the HTML-report test (headless). Idempotent: does nothing when a chromium
# binary is already on the PATH; installs it with apt-get when running as root; otherwise says
# what to run and exits 1. Prints the binary's path on stdout.
set -euo pipefail
find_chromium() {
  for candidate in "${CHROMIUM:-}" chromium chromium-browser google-chrome; do
    [ -n "$candidate" ] || continue
    if command -v "$candidate" >/dev/null 2>&1; then command -v "$candidate"; return 0; fi
  done
  return 1
}
if find_chromium; then exit 0; fi
if [ "$(id -u)" != "0" ]; then
  echo "chromium is not installed; run as root: apt-get update && apt-get install -y chromium" >&2
  exit 1
fi
echo "[install_chromium] apt-get install chromium (about a minute)" >&2
export DEBIAN_FRONTEND=noninteractive
# A lock held by another apt run (a parallel test) is waited for, not fought.
apt_opts=(-o DPkg::Lock::Timeout=300 -o Acquire::Retries=3)
apt-get "${apt_opts[@]}" update -qq >&2
apt-get "${apt_opts[@]}" install -y -qq --no-install-recommends chromium fonts-dejavu-core >&2
find_chromium
