#!/usr/bin/env bash
# Set up (.venv, pip install -e '.[dev]', libusb) and run the test suite. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
export NUMBA_NUM_THREADS="${NUMBA_NUM_THREADS:-2}"
ruff check mvrecon tests scripts
# Two worker processes (pytest-xdist): most of a fresh clone's run is numba compiling the kernels
# and processes starting, one core each; MVRECON_TEST_WORKERS=0 runs the suite in this process.
exec python -m pytest -q -n "${MVRECON_TEST_WORKERS:-2}" --dist worksteal "$@"
