#!/usr/bin/env bash
# The browser viewer in a real browser, and /metrics parsed by prometheus-client: Playwright for Python (PyPI) driving Debian's chromium
# (headless, --no-sandbox) against a real local cluster; tests/viewer/test_viewer.py.
# Installs chromium (apt, as root) and a virtual environment with playwright and pytest in
# BUILD/viewer-venv. Exits 77 (skipped) where it cannot. Screenshots: BUILD/viewer-test/.
#   scripts/test_viewer.sh [BUILD_DIR]
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${1:-${BRICKRAY_BUILD_DIR:-$root/build}}")"
log=$build/viewer-install.log
: > "$log"
if ! command -v chromium > /dev/null; then
  if [[ $(id -u) -eq 0 ]] && command -v apt-get > /dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends chromium >> "$log" 2>&1
  fi
  command -v chromium > /dev/null || { echo "test_viewer: SKIPPED: no chromium (apt-get install chromium)"; exit 77; }
fi
venv=$build/viewer-venv
if [[ ! -x $venv/bin/python ]]; then
  python3 -m venv "$venv" >> "$log" 2>&1 || {
    if [[ $(id -u) -eq 0 ]] && command -v apt-get > /dev/null; then
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3-venv >> "$log" 2>&1
      python3 -m venv "$venv" >> "$log" 2>&1
    fi
  } || { echo "test_viewer: SKIPPED: cannot make a virtual environment (see $log)"; exit 77; }
fi
# playwright's wheel carries its driver; its browsers are not downloaded (chromium is Debian's).
"$venv/bin/python" -m pip install -q "playwright==1.49.1" "pytest>=7" "prometheus-client==0.21.1" >> "$log" 2>&1 ||
  { tail -20 "$log"; echo "test_viewer: SKIPPED: pip could not install playwright (no PyPI?)"; exit 77; }
cd "$root" && BRICKRAY_BUILD_DIR=$build "$venv/bin/python" -m pytest -q -s -p no:cacheprovider tests/viewer
