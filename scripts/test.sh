#!/usr/bin/env bash
# Sets up .venv, then runs the test suite (unit tests, doctests, small end-to-end runs).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pip install --quiet -e ".[ray]"   # the Ray backend's test starts a local Ray instance
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/python -m pytest "$@"
