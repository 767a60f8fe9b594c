#!/usr/bin/env bash
# Report 003's meta-learning experiments (issue 15's tables), then the report's Figures 3-8:
# 1. pre-train a reward ensemble with each algorithm in ALGORITHMS on the set's train tasks
#    (CPU-sized: about 8 minutes each on one core; outer_steps are overridable below);
# 2. adapt each meta-init and the two from-scratch baselines to every test task in TASKS from K in KS queries,
#    chosen by the query-selection METHOD, for each prior mode in PRIORS and seed in SEEDS:
#    - scratch: fresh weights, the report's adaptation (75 SGD steps at 0.01);
#    - scratch-adam: fresh weights, the strong recipe STRONG (chosen by scripts/select_adaptation.sh on held-out
#      goals of training tasks, never on the test tasks: runs/select/recipes.csv);
#    - each meta-init with the report's adaptation, and with INIT_RECIPE (chosen the same way) as <algorithm>-selected
#      where that differs (plot-adapt names an init by its recipe: maml, maml-10steps, maml-lr0.1-last);
# 3. held-out accuracy against K per init and prior (mean ± std over seeds), and the queries saved.
# Every step resumes: pretrain from its checkpoint; adaptation per (init, task, seed) cell, whose sweep over K and prior
# is skipped once it has finished with the same KS and PRIORS (a cell killed half-way is redone: same seed, same pairs,
# same result.json).
#   SET=data/preference_sets/seed0 bash scripts/meta_experiments.sh
#   PRIORS=none KS=10,25 TASKS=door-close-v3 bash scripts/meta_experiments.sh   # a part of the grid
#   METHOD=uniform CELLS="scratch-adam selected" bash scripts/meta_experiments.sh   # uniform queries, two inits only
#   LAUNCHER=joblib bash scripts/meta_experiments.sh   # step 2's adapt runs side by side (README: Scaling out)
#   ALGORITHMS=meta_sgd INIT_RECIPE="optimizer=sgd learned_lr=true steps=10" CELLS=selected bash scripts/meta_experiments.sh
#       # Meta-SGD (MAML with learned per-parameter inner step sizes), adapted at its learned step sizes
#   MIRROR=true ALGORITHMS=maml CELLS=selected bash scripts/meta_experiments.sh   # MAML on every training task and its mirror image
#       # in y (mirror_tasks=true), its init in $OUT/pretrain/maml_mirrored, its cells maml_mirrored-*
#   PRETRAIN_SEED=1 OUT=runs/meta-seed1 bash scripts/meta_experiments.sh   # another pre-training seed (its own OUT)
#   CELLS=selected INIT_RECIPE="optimizer=sgd lr=0.01 steps=10" REFERENCE=maml-10steps bash scripts/meta_experiments.sh
#       # the meta-inits alone (no scratch cells), each measured against MAML's
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
RP="$PY -m pipeline.cli"   # this checkout's pipeline (a worktree's, when run from one)
SET=${SET:-data/preference_sets/seed0}
TASKS=${TASKS:-door-close-v3,drawer-open-v3,lever-pull-v3,shelf-place-v3,sweep-into-v3}   # ML10's five test tasks
KS=${KS:-10,25,50,100,200}
PRIORS=${PRIORS:-none,reweighted}
METHOD=${METHOD:-disagreement}   # the query selection: uniform | disagreement | entropy (its cells are marked done apart)
$PY -c 'import sys; from pipeline.preferences.query_selection import QUERY_METHODS as known
sys.exit(None if sys.argv[1] in known else "METHOD=" + sys.argv[1] + ": the query selection must be one of " + ", ".join(known))' "$METHOD"
SEEDS=${SEEDS:-0 1 2}
ALGORITHMS=${ALGORITHMS:-maml reptile iterated_maml}
MIRROR=${MIRROR:-false}   # true: each algorithm meta-trains on every training task and its mirror image (mirror_tasks=true)
case $MIRROR in
  true) MIRRORED=_mirrored;;   # the folder and cell names: <algorithm>_mirrored
  false) MIRRORED=;;
  *) echo "MIRROR=$MIRROR: must be true or false" >&2; exit 2;;
esac
OUT=${OUT:-runs/meta}
LAUNCHER=${LAUNCHER:-basic}   # Hydra's launcher of the adapt sweeps: basic (one run after another) | joblib | ray | ray_cluster
LAUNCHER_ARGS=${LAUNCHER_ARGS:-}   # its settings, e.g. hydra.launcher.n_jobs=2 (joblib's default: every core)
REPORT="optimizer=sgd steps=75 lr=0.01 weight_decay=0"   # the report's adaptation
STRONG=${STRONG:-"optimizer=adam steps=300 lr=0.001 weight_decay=0.0001"}   # replace with runs/select/recipes.csv's best for scratch
INIT_RECIPE=${INIT_RECIPE:-$REPORT}   # replace with runs/select/recipes.csv's best for the meta-init
CELLS=${CELLS:-scratch scratch-adam report selected}   # which of the adaptations below to run per (task, seed)
REFERENCE=${REFERENCE:-scratch-adam}   # step 3 measures every init against this one (maml-10steps where CELLS=selected)
for cell in $CELLS; do
  case $cell in scratch|scratch-adam|report|selected) ;;
    *) echo "CELLS has $cell: each must be one of scratch, scratch-adam, report, selected" >&2; exit 2;; esac
done
# CPU-sized pre-training by default: 5 tasks x (32 support + 32 query) pairs per outer step (the report: 64 + 64);
# measured CPU s per outer step (benchmarks/meta_step.py --pairs 32): maml 0.75, reptile (5 inner) 0.94,
# iterated MAML (3 inner) 1.64, so each run below is about 7-8 min of one core (wall time grows with load).
# Real scale: PAIRS=64 MAML_STEPS=1000 VALID_EVERY=100 (the report's pairs and epochs; maml ~1.5 s a step at 64).
PAIRS=${PAIRS:-32}
PRETRAIN="seed=${PRETRAIN_SEED:-0} dataset_root=$SET support_pairs=$PAIRS query_pairs=$PAIRS tasks_per_step=${TASKS_PER_STEP:-5} valid_every=${VALID_EVERY:-25} checkpoint_every=${VALID_EVERY:-25} num_threads=1 progress=false"
declare -A ALGORITHM_ARGS=(
  [maml]="algorithm=maml inner_steps=1 outer_steps=${MAML_STEPS:-550}"
  [reptile]="algorithm=reptile inner_steps=5 outer_lr=0.5 outer_steps=${REPTILE_STEPS:-450}"
  [iterated_maml]="algorithm=iterated_maml inner_steps=3 outer_steps=${IMAML_STEPS:-250}"
  [meta_sgd]="algorithm=maml inner_steps=1 learn_inner_lr=true outer_steps=${META_SGD_STEPS:-550}"
)
for algorithm in $ALGORITHMS; do
  [ -n "${ALGORITHM_ARGS[$algorithm]+set}" ] || {
    echo "ALGORITHMS has $algorithm: each must be one of $(printf '%s\n' "${!ALGORITHM_ARGS[@]}" | sort | paste -sd,)" >&2
    exit 2; }
done

# 1. meta-inits (seed PRETRAIN_SEED, 0 by default), each in $OUT/pretrain/<algorithm>
for algorithm in $ALGORITHMS; do
  $RP pretrain $PRETRAIN ${ALGORITHM_ARGS[$algorithm]} ${MIRRORED:+mirror_tasks=true} out=$OUT/pretrain/$algorithm$MIRRORED
done

# 2. adaptation: one sweep over K and prior per (init, task, seed), skipped once done
adapt_cell() {  # name init recipe task seed
  local done=$OUT/adapt/.done/$METHOD/$1-$4-seed$5
  [ "$(cat "$done" 2> /dev/null)" = "$KS $PRIORS" ] && return 0   # done with these Ks and priors
  $RP adapt -m dataset_root=$SET init=$2 $3 task=$4 num_queries=$KS method=$METHOD prior=$PRIORS seed=$5 \
      "out=$OUT/adapt/\${task}/$1/\${method}-K\${num_queries}-\${prior}-seed\${seed}" \
      hydra.sweep.dir=$OUT/adapt-multirun/$METHOD/$1-$4-seed$5 hydra/launcher=$LAUNCHER $LAUNCHER_ARGS
  mkdir -p "$(dirname "$done")" && echo "$KS $PRIORS" > "$done"
}
wanted() { [[ " $CELLS " == *" $1 "* ]]; }
for task in ${TASKS//,/ }; do
  for seed in $SEEDS; do
    wanted scratch && adapt_cell scratch scratch "$REPORT" $task $seed
    wanted scratch-adam && adapt_cell scratch-adam scratch "$STRONG" $task $seed
    for algorithm in $ALGORITHMS; do
      init=$OUT/pretrain/$algorithm$MIRRORED/reward_ensemble.safetensors
      wanted report && adapt_cell $algorithm$MIRRORED $init "$REPORT" $task $seed
      wanted selected && [ "$INIT_RECIPE" != "$REPORT" ] && \
        adapt_cell $algorithm$MIRRORED-selected $init "$INIT_RECIPE" $task $seed
    done
  done
done

# 3. Figures 3-8: <task>_<prior>_<method>.png/.pdf, table.csv, queries_saved.csv (queries saved against REFERENCE,
#    the strong baseline by default), targets.csv (issue 15's targets, met or not, and by how much), and each init's accuracy before adaptation
$RP plot-adapt "runs_glob=$OUT/adapt/**" reference=$REFERENCE out=$OUT/figures
$RP plot-adapt "runs_glob=$OUT/adapt/**" reference=$REFERENCE metric=pre_adaptation/accuracy out=$OUT/figures-before
