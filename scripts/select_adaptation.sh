#!/usr/bin/env bash
# Issue 15: choose each init's adaptation recipe on held-out goals of the meta-training tasks, never on the test tasks.
# 1. a selection set: 3 of ML10's training tasks as valid tasks, at another set seed, so their goal variations are not
#    the ones pre-training saw (seed 0's);
# 2. a grid of recipes (optimiser, lr, steps, weight decay) adapted on K = 10, 25, 100 queries of each selection task
#    chosen by each query-selection method in METHODS, no prior data, seeds 0 and 1 (grids below): fresh weights, and
#    each meta-init in INITS;
# 3. scripts/adapt_recipes.py ranks the recipes per init (runs/select/recipes.csv; its last line: the best per init).
#   bash scripts/select_adaptation.sh                                   # fresh weights only
#   INITS="runs/meta-twins/pretrain/maml-all/reward_ensemble.safetensors" bash scripts/select_adaptation.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
RP="$PY -m pipeline.cli"   # this checkout's pipeline (a worktree's, when run from one)
SET=${SET:-data/preference_sets/select-seed1}
TASKS=${TASKS:-reach-v3,drawer-close-v3,pick-place-v3}
OUT=${OUT:-runs/select}
SWEEP="dataset_root=$SET task=$TASKS num_queries=${KS:-10,25,100} method=${METHODS:-disagreement} prior=none seed=${SEEDS:-0,1}"
RUN_DIR='${task}/${optimizer}-lr${lr}-steps${steps}-wd${weight_decay}-${adapt_layers}-${method}-K${num_queries}-seed${seed}'

$RP dataset root=$SET seed=1 'train_tasks=[]' "valid_tasks=[$TASKS]" num_goals=5 num_workers=${NUM_WORKERS:-1} progress=false

# Each grid is one Hydra sweep of `rewardpipe adapt` (the cartesian product of its lists). A run costs ~1.6 ms of one core
# per pair and step (K = 100 at 300 steps: ~50 s), so the grids are sized to about 50 min (fresh weights) and 15 min
# (a meta-init) of one core. Fresh weights: the report's SGD and full-batch Adam; a meta-init: short SGD (the report's
# adaptation), Adam, and SGD on the output layer alone (the meta-init's features kept).
SCRATCH_GRIDS=${SCRATCH_GRIDS:-"optimizer=sgd lr=0.01,0.1 steps=75,300 weight_decay=0;optimizer=adam lr=0.001,0.003 steps=100,300 weight_decay=0,0.01"}
INIT_GRIDS=${INIT_GRIDS:-"optimizer=sgd lr=0.01,0.03,0.1 steps=10,75 weight_decay=0;optimizer=adam lr=0.001 steps=100,300 weight_decay=0;optimizer=sgd lr=0.1,0.3 steps=75 weight_decay=0 adapt_layers=last"}
for init in scratch ${INITS:-}; do
  name=$([ $init = scratch ] && echo scratch || basename "$(dirname "$init")")
  grids=$([ $init = scratch ] && echo "$SCRATCH_GRIDS" || echo "$INIT_GRIDS")
  IFS=';' read -ra grid_list <<< "$grids"
  for i in "${!grid_list[@]}"; do
    $RP adapt -m $SWEEP init=$init ${grid_list[$i]} "out=$OUT/adapt/$name/$RUN_DIR" hydra.sweep.dir=$OUT/adapt-multirun/$name-$i
  done
done
$PY scripts/adapt_recipes.py --runs "$OUT/adapt/**" --out $OUT/recipes.csv
