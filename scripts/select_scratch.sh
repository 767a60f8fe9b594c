#!/usr/bin/env bash
# The strong from-scratch baseline's recipe (issue: fresh weights trained on the K queries as a user would),
# chosen on held-out goals of training tasks, never on the test tasks:
# 1. a selection set: goal variations of three ML10 training tasks drawn with another seed (rewardpipe dataset seed=1);
# 2. fresh ensembles trained with full-batch Adam on K = 10, 25, 100 disagreement-chosen queries over a grid of
#    step size (1e-3, 3e-3), steps (100, 300) and weight decay (0, 0.01), seed 0 (SEEDS=0,1 for more), beside the report's adaptation (75 SGD steps at 0.01);
# 3. scripts/select_adaptation.py: every setting's mean held-out accuracy, best first.
#   bash scripts/select_scratch.sh
set -euo pipefail
cd "$(dirname "$0")/.."
RP=${REWARDPIPE:-.venv/bin/rewardpipe}
PY=${PYTHON:-.venv/bin/python}
SET=${SET:-data/preference_sets/select-seed1-goals3}
TASKS=${TASKS:-window-open-v3,button-press-topdown-v3,push-v3}
OUT=${OUT:-runs/meta/select}
$RP dataset root=$SET seed=1 "train_tasks=[]" "valid_tasks=[$TASKS]" num_goals=3 num_workers=1 progress=false
GRID="dataset_root=$SET init=scratch task=$TASKS num_queries=10,25,100 method=disagreement prior=none seed=${SEEDS:-0}"
$RP adapt -m $GRID optimizer=adam lr=0.001,0.003 steps=100,300 weight_decay=0,0.01 \
    "out=$OUT/\${task}/adam-lr\${lr}-steps\${steps}-wd\${weight_decay}/K\${num_queries}-seed\${seed}" hydra.sweep.dir=$OUT/multirun/adam
$RP adapt -m $GRID optimizer=sgd lr=0.01 steps=75 \
    "out=$OUT/\${task}/sgd-lr\${lr}-steps\${steps}/K\${num_queries}-seed\${seed}" hydra.sweep.dir=$OUT/multirun/sgd
$PY scripts/select_adaptation.py "$OUT/**" --out $OUT/selection.csv
