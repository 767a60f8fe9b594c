#!/usr/bin/env bash
# Report 000's comparisons at 153,600 frames (75 PPO batches of 2,048), seeds 1, 2, 3, then the figures.
# Every run resumes from its checkpoint if killed, and a finished run is skipped: run it again.
#   TASK=window-open-v3 bash scripts/ppo_experiments.sh
#   TASK=drawer-open-v3 VARIANTS="vanilla report_cosine" bash scripts/ppo_experiments.sh
#   FRAMES=51200 OUT=runs/train-50k/window-open-v3 FIGURES=docs/figures/window-open-v3-50k bash scripts/ppo_experiments.sh
#   LAUNCHER=joblib bash scripts/ppo_experiments.sh    # each variant's seeds side by side, one per core (README: Scaling out)
set -euo pipefail
cd "$(dirname "$0")/.."
RP=${REWARDPIPE:-.venv/bin/rewardpipe}
TASK=${TASK:-window-open-v3}
SEEDS=${SEEDS:-1,2,3}
FRAMES=${FRAMES:-153600}
OUT=${OUT:-runs/train/$TASK}
FIGURES=${FIGURES:-docs/figures/$TASK}
LAUNCHER=${LAUNCHER:-basic}   # Hydra's launcher of each sweep: basic (one run after another) | joblib | ray | ray_cluster
LAUNCHER_ARGS=${LAUNCHER_ARGS:-}   # its settings, e.g. hydra.launcher.n_jobs=2 (joblib's default: every core)
VARIANTS=${VARIANTS:-"vanilla report_cosine report_cosine_potential report_mse mse_similarity retrieval subgoals_10_weighted demos_400 transfer"}
for variant in $VARIANTS; do
  case $variant in  # the potential-based variant is report_cosine with one more override
    report_cosine_potential) args="+experiment=report_cosine reward.subgoal.mode=potential name=report-cosine-potential" ;;
    *) args="+experiment=$variant" ;;
  esac
  $RP train -m $args env.task=$TASK collector.total_frames=$FRAMES progress=false seed=$SEEDS \
      "run_dir=$OUT/\${name}-seed\${seed}" hydra.sweep.dir=runs/train-multirun/$TASK/$variant \
      hydra/launcher=$LAUNCHER $LAUNCHER_ARGS
done
$RP plot "runs_glob=$OUT/*-seed*" "group_by=[name]" \
    "metrics=[train/episode_success,eval/success_rate,train/episode_return]" out=$FIGURES
