# rewardpipe plot-adapt: held-out accuracy against the number of queries K per init, and the queries a meta-init saves.
# One figure per task and prior setting, mean ± std over seeds (the report's Figures 3-8); inits by their run folders
# (maml, reptile, iterated_maml, scratch, ...), each measured against the reference's accuracy at every K.
# rewardpipe plot-adapt runs_glob='runs/adapt/**' out=figures/adapt
defaults:
  - plot_adapt_schema   # types and ranges (pipeline/config/)
  - _self_

runs_glob: runs/adapt/**  # folders of rewardpipe adapt runs (** recurses); every result.json found is one run
metric: post_adaptation/accuracy   # the result.json key drawn against K (post_adaptation/preference_nll, ...)
reference: scratch        # the init whose accuracy at each K the others must reach (queries_saved.csv)
out: figures/adapt        # <task>_<prior>_<method>.png and .pdf, table.csv, table.md, queries_saved.csv, targets.csv (replaced atomically), hydra/

hydra:
  job:
    name: plot-adapt
  run:
    dir: ${out}/hydra
  sweep:
    dir: figures/plot-adapt-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
