#!/usr/bin/env bash
# Report 003's meta-learning experiments on CPU, then the report's Figures 3-8:
# 1. pre-train a reward ensemble with MAML, Reptile and iterated MAML on the set's train tasks
#    (sized to about 8 minutes each on one core; outer_steps are overridable below);
# 2. adapt each meta-init and a from-scratch ensemble to two valid tasks from K = 10, 25, 50, 100
#    queries, without and with reweighted prior data, seeds 0, 1, 2 (192 adapt runs);
# 3. held-out accuracy against K per init and prior (mean ± std over seeds), and the queries saved.
# Every step resumes or redoes only what is missing: pretrain resumes from its checkpoint, and
# a rerun of adapt rewrites the same result.json (same seed, same pairs).
#   SET=data/preference_sets/seed0 bash scripts/meta_experiments.sh
#   LAUNCHER=joblib bash scripts/meta_experiments.sh   # step 2's adapt runs side by side (README: Scaling out)
set -euo pipefail
cd "$(dirname "$0")/.."
RP=${REWARDPIPE:-.venv/bin/rewardpipe}
SET=${SET:-data/preference_sets/seed0}
TASKS=${TASKS:-drawer-open-v3,lever-pull-v3}
OUT=${OUT:-runs/meta}
LAUNCHER=${LAUNCHER:-basic}   # Hydra's launcher of the adapt sweeps: basic (one run after another) | joblib | ray | ray_cluster
LAUNCHER_ARGS=${LAUNCHER_ARGS:-}   # its settings, e.g. hydra.launcher.n_jobs=2 (joblib's default: every core)
# CPU-sized pre-training: 5 tasks x (32 support + 32 query) pairs per outer step (the report: 64 + 64);
# measured CPU s per outer step (benchmarks/meta_step.py --pairs 32): maml 0.75, reptile (5 inner) 0.94,
# iterated MAML (3 inner) 1.64, so each run below is about 7-8 min of one core (wall time grows with load).
PRETRAIN="dataset_root=$SET support_pairs=32 query_pairs=32 tasks_per_step=${TASKS_PER_STEP:-5} valid_every=25 checkpoint_every=25 num_threads=1 progress=false"
MAML_STEPS=${MAML_STEPS:-550}
REPTILE_STEPS=${REPTILE_STEPS:-450}
IMAML_STEPS=${IMAML_STEPS:-250}

# 1. meta-inits (seed 0), each in $OUT/pretrain/<algorithm>
$RP pretrain $PRETRAIN algorithm=maml inner_steps=1 outer_steps=$MAML_STEPS out=$OUT/pretrain/maml
$RP pretrain $PRETRAIN algorithm=reptile inner_steps=5 outer_lr=0.5 outer_steps=$REPTILE_STEPS out=$OUT/pretrain/reptile
$RP pretrain $PRETRAIN algorithm=iterated_maml inner_steps=3 outer_steps=$IMAML_STEPS out=$OUT/pretrain/iterated_maml

# 2. adaptation: one sweep per init (its name goes into out), every K, prior and seed
for init in scratch maml reptile iterated_maml; do
  checkpoint=$([ $init = scratch ] && echo scratch || echo $OUT/pretrain/$init/reward_ensemble.safetensors)
  $RP adapt -m dataset_root=$SET init=$checkpoint task=$TASKS num_queries=10,25,50,100 prior=none,reweighted \
      seed=0,1,2 "out=$OUT/adapt/\${task}/$init/\${method}-K\${num_queries}-\${prior}-seed\${seed}" \
      hydra.sweep.dir=$OUT/adapt-multirun/$init hydra/launcher=$LAUNCHER $LAUNCHER_ARGS
done

# 2b. the strong from-scratch baseline: fresh weights trained with full-batch Adam (plot-adapt: scratch-adam).
#     Its recipe is to be chosen on held-out goals of the train tasks; these defaults (Adam 1e-3, 300 steps,
#     weight decay 1e-4) are a common fresh-weights recipe, not yet selected on anything.
STRONG="optimizer=adam steps=${STRONG_STEPS:-300} lr=${STRONG_LR:-0.001} weight_decay=${STRONG_WD:-0.0001}"
$RP adapt -m dataset_root=$SET init=scratch $STRONG task=$TASKS num_queries=10,25,50,100 prior=none,reweighted \
    seed=0,1,2 "out=$OUT/adapt/\${task}/scratch-adam/\${method}-K\${num_queries}-\${prior}-seed\${seed}" \
    hydra.sweep.dir=$OUT/adapt-multirun/scratch-adam hydra/launcher=$LAUNCHER $LAUNCHER_ARGS

# 3. Figures 3-8: <task>_<prior>_<method>.png/.pdf, table.csv, queries_saved.csv
$RP plot-adapt "runs_glob=$OUT/adapt/**" out=$OUT/figures
