#!/usr/bin/env bash
# Set up (.venv, pip install -e '.[dev]', libusb) and run the test suite. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
export NUMBA_NUM_THREADS="${NUMBA_NUM_THREADS:-2}"
ruff check mvrecon tests scripts
exec python -m pytest -q "$@"
