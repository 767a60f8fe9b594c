#!/usr/bin/env bash
# Sets up .venv, then runs the main job on small defaults (a few minutes on 2 CPU cores).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
# 1. Ten state-only expert demonstrations of drawer-open (seed 000's planners read these).
.venv/bin/rewardpipe collect task=drawer-open-v3 policy_mix.expert=10 num_envs=5 out=data/quickstart/drawer-open-v3-expert
