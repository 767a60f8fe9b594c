#!/usr/bin/env bash
# Do the test tasks' reversed twins among ML10's training tasks (drawer-close-v3 for drawer-open-v3,
# door-open-v3 for door-close-v3) make the meta-init rank the test tasks' segments the wrong way?
# 1. MAML pre-trained on all training tasks of the set, and on all but the twins (the CPU recipe of
#    scripts/meta_experiments.sh: 550 outer steps of 5 tasks x 32 + 32 pairs);
# 2. each init and fresh weights adapted to the twins' test tasks and lever-pull-v3 (no twin) from
#    K = 10, 25, 50, 100 disagreement-chosen queries (KS=...), no prior data, seeds 0, 1, 2 (INITS=... for some)
#    (result.json holds the held-out accuracy before and after adaptation);
# 3. the accuracy against K per init (plot-adapt).
#   SET=data/preference_sets/seed0-goals5 bash scripts/meta_twins.sh
set -euo pipefail
cd "$(dirname "$0")/.."
RP=${REWARDPIPE:-.venv/bin/rewardpipe}
SET=${SET:-data/preference_sets/seed0-goals5}
TASKS=${TASKS:-drawer-open-v3,door-close-v3,lever-pull-v3}
OUT=${OUT:-runs/meta-twins}
PRETRAIN="dataset_root=$SET support_pairs=32 query_pairs=32 tasks_per_step=5 valid_every=25 checkpoint_every=25 num_threads=1 progress=false algorithm=maml inner_steps=1 outer_steps=${MAML_STEPS:-550}"

$RP pretrain $PRETRAIN out=$OUT/pretrain/maml-all
$RP pretrain $PRETRAIN 'exclude_tasks=[drawer-close-v3,door-open-v3]' out=$OUT/pretrain/maml-no-twins

for init in ${INITS:-scratch maml-all maml-no-twins}; do
  checkpoint=$([ $init = scratch ] && echo scratch || echo $OUT/pretrain/$init/reward_ensemble.safetensors)
  $RP adapt -m dataset_root=$SET init=$checkpoint task=$TASKS num_queries=${KS:-10,25,50,100} prior=none seed=0,1,2 \
      "out=$OUT/adapt/\${task}/$init/\${method}-K\${num_queries}-\${prior}-seed\${seed}" hydra.sweep.dir=$OUT/adapt-multirun/$init
done
$RP plot-adapt "runs_glob=$OUT/adapt/**" out=$OUT/figures
