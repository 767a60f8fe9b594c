#!/usr/bin/env bash
# Sets up .venv, then runs the main job on small defaults (a few minutes on 2 CPU cores):
# seed 000's pipeline on window-open-v3 - ten state-only expert demonstrations, PPO with the
# subgoal reward of an expert path planner next to vanilla PPO, and the comparison figure.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
TASK=window-open-v3
FRAMES=${FRAMES:-20480}
# 1. Ten expert demonstrations (states are all the planner reads), where the train job looks for them.
.venv/bin/rewardpipe collect task=$TASK policy_mix.expert=10 num_envs=10 seed=1000 out=data/demos/$TASK/expert-10-seed1000
# 2. PPO with SubgoalReward (retrieval planner, -MSE on hand and object), and vanilla PPO.
for experiment in retrieval vanilla; do
  .venv/bin/rewardpipe train +experiment=$experiment env.task=$TASK collector.total_frames=$FRAMES \
      run_dir=runs/quickstart/$experiment
done
# 3. Success rate and environment return against frames, PNG and PDF, and the table.
.venv/bin/rewardpipe plot "runs=[runs/quickstart/retrieval,runs/quickstart/vanilla]" "group_by=[name]" "windows=[[$((FRAMES / 2)),$FRAMES]]" out=runs/quickstart/figures
