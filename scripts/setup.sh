#!/usr/bin/env bash
# Shared set-up for demo.sh and test.sh: a .venv in the checkout with mvrecon installed,
# the system library Open3D's wheel needs (libusb-1.0) and, optionally, Chromium for the browser
# tests. Source it, don't run it.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-python3}"

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing libusb-1.0-0 (needed by Open3D)"
    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -qq >/dev/null && apt-get install -y -qq libusb-1.0-0 >/dev/null; })
  else
    echo "setup: Open3D needs the system library libusb-1.0; run:  sudo apt-get install -y libusb-1.0-0" >&2
    exit 1
  fi
fi

# Chromium runs the browser tests (the report's images, three.js rendering the GLB); optional:
# without it those tests skip, so a non-root set-up only says how to get it.
if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing chromium (browser tests of the report and the GLB viewer)"
    (apt-get install -y -qq chromium >/dev/null 2>&1 || { apt-get update -qq >/dev/null && apt-get install -y -qq chromium >/dev/null; }) \
      || echo "setup: could not install chromium; the browser tests will skip" >&2
  else
    echo "setup: the browser tests need Chromium and will skip without it; to run them:  sudo apt-get install -y chromium" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv || { echo "setup: python3 -m venv failed; on Debian run: sudo apt-get install -y python3-venv" >&2; exit 1; }
fi
stamp=.venv/.mvrecon-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing mvrecon and its dependencies into .venv (first run takes a few minutes)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[dev]'
  touch "$stamp"
fi
export PATH="$ROOT/.venv/bin:$PATH"
