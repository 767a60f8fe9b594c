#!/usr/bin/env bash
# Sets up .venv, then runs the test suite (unit tests, doctests, small end-to-end runs, the labelling page in Chromium).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The Ray backend's test starts a local Ray instance; the browser test drives Chromium with playwright.
.venv/bin/python -m pip install --quiet -e ".[ray,browser]"
# Debian's chromium for the browser test (never `playwright install`, which downloads its own build).
if [ ! -x /usr/bin/chromium ]; then
  if command -v apt-get >/dev/null; then
    SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo "sudo")
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "scripts/test.sh: no apt-get to install chromium; the browser test will be skipped" >&2
  fi
fi
export MUJOCO_GL=${MUJOCO_GL:-egl}
# One pytest worker per core; --dist loadscope keeps a module's tests (and its module-scoped fixtures: a Ray
# instance, a reference sweep) on one worker. `bash scripts/test.sh -n 0` runs them in one process.
.venv/bin/python -m pytest -n auto --dist loadscope "$@"
