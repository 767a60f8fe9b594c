#!/usr/bin/env bash
# Sets up .venv, then runs the main job on small defaults (a few minutes on 2 CPU cores):
# report 000's pipeline on window-open-v3 - ten state-only expert demonstrations, PPO with the
# object-progress potential of an expert path planner (how far the object has been moved along the
# demos) next to vanilla PPO, one run per core, and the comparison figure and table.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
TASK=window-open-v3
FRAMES=${FRAMES:-51200}
# 1. Ten expert demonstrations (states are all the planner reads), where the train job looks for them.
.venv/bin/rewardpipe collect task=$TASK policy_mix.expert=10 num_envs=10 seed=1000 out=data/demos/$TASK/expert-10-seed1000
# 2. PPO with the object-progress potential, and vanilla PPO, side by side (each resumes if killed).
pids=()
for experiment in object_progress vanilla; do
  .venv/bin/rewardpipe train +experiment=$experiment env.task=$TASK collector.total_frames=$FRAMES progress=false \
      run_dir=runs/quickstart/$experiment &
  pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done   # a failed run fails the script
# 3. Success and environment return against frames, PNG and PDF, and the table with Welch's p against vanilla.
.venv/bin/rewardpipe plot "runs=[runs/quickstart/object_progress,runs/quickstart/vanilla]" "group_by=[name]" \
    "metrics=[train/episode_success,eval/success_rate,train/episode_return]" "windows=[[$((FRAMES * 4 / 5)),$FRAMES]]" \
    out=runs/quickstart/figures
