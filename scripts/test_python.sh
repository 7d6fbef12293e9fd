#!/usr/bin/env bash
# The Python package (proto/python) installed into a virtual environment and tested with pytest
# against a real local cluster. Needs python3 with venv (Debian: python3-venv) and PyPI; exits
# 77 (skipped) when it cannot make the environment.
#   scripts/test_python.sh [BUILD_DIR]
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${1:-${BRICKRAY_BUILD_DIR:-$root/build}}")"
venv=$build/python-venv
if [[ ! -x $venv/bin/python ]]; then
  python3 -m venv "$venv" > /tmp/test_python_venv.log 2>&1 || {
    if [[ $(id -u) -eq 0 ]] && command -v apt-get > /dev/null; then
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3-venv >> /tmp/test_python_venv.log 2>&1
      python3 -m venv "$venv" >> /tmp/test_python_venv.log 2>&1
    fi
  } || { echo "test_python: SKIPPED: cannot make a virtual environment (see /tmp/test_python_venv.log)"; exit 77; }
fi
"$venv/bin/python" -m pip install -q --upgrade pip > /dev/null 2>&1
# Always reinstalled: the stubs follow proto/master.proto.
"$venv/bin/python" -m pip install -q "$root/proto/python[test]" > "$build/python-install.log" 2>&1 ||
  { tail -20 "$build/python-install.log"; echo "test_python: FAILED: pip install proto/python"; exit 1; }
cd "$root/proto/python" && BRICKRAY_BUILD_DIR=$build "$venv/bin/python" -m pytest -q -p no:cacheprovider tests
