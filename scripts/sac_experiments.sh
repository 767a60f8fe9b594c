#!/usr/bin/env bash
# Report 003, part 3 at a CPU-sized budget: SAC on the ground-truth reward, PEBBLE from scratch and
# few-shot from a meta-init, the same 100 oracle queries (10 sessions of 10, every 2,500 frames),
# seeds 1, 2, 3, then the success-rate figure. Each run resumes if killed (run it again).
#   INIT=runs/meta/pretrain/maml/reward_ensemble.safetensors bash scripts/sac_experiments.sh
#   LAUNCHER=joblib bash scripts/sac_experiments.sh    # each experiment's seeds side by side (README: Scaling out)
set -euo pipefail
cd "$(dirname "$0")/.."
RP=${REWARDPIPE:-.venv/bin/rewardpipe}
TASK=${TASK:-drawer-open-v3}
SEEDS=${SEEDS:-1,2,3}
INIT=${INIT:-runs/meta/pretrain/maml/reward_ensemble.safetensors}
OUT=${OUT:-runs/sac/$TASK}
LAUNCHER=${LAUNCHER:-basic}   # Hydra's launcher of each sweep: basic (one run after another) | joblib | ray | ray_cluster
LAUNCHER_ARGS=${LAUNCHER_ARGS:-}   # its settings, e.g. hydra.launcher.n_jobs=2 (joblib's default: every core)
# 30k frames, 1 update per 4 frames (the 2-core machine does ~20-40 SAC updates/s at batch 512)
BUDGET="env.task=$TASK collector.total_frames=${FRAMES:-30000} optim.utd_ratio=${UTD:-0.25} eval.every_frames=2500 \
  collector.init_random_frames=5000 buffer.batch_size=512 \
  feedback.every_frames=2500 progress=false"
for experiment in sac_env_reward sac_pebble sac_few_shot; do
  extra=$([ $experiment = sac_few_shot ] && echo "reward.preference.path=$INIT" || true)
  $RP train -m +experiment=$experiment $BUDGET $extra seed=$SEEDS \
      "run_dir=$OUT/$experiment-seed\${seed}" hydra.sweep.dir=$OUT/multirun/$experiment \
      hydra/launcher=$LAUNCHER $LAUNCHER_ARGS
done
$RP plot "runs_glob=$OUT/sac_*" "group_by=[name]" "metrics=[eval/success_rate,train/episode_success,train/episode_return]" \
    "windows=[[12500,17500],[25000,30000]]" out=$OUT/figures "title=SAC on $TASK: ground truth, PEBBLE, few-shot (100 queries)"
