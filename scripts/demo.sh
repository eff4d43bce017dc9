#!/usr/bin/env bash
# Set up (.venv, pip install -e '.[dev]', libusb) and run the main job on the embedded default scene.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
exec mvrecon demo "$@"
