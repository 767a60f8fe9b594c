# rewardpipe plot: learning curves (mean ± std over seeds) and a window table comparing variants of `rewardpipe train` runs.
# rewardpipe plot runs_glob='runs/train/window-open-v3/**' out=figures/window-open
# rewardpipe plot runs='[runs/train/a,runs/train/b]' group_by='[reward.kind]' metrics='[eval/success_rate]'
defaults:
  - plot_schema   # types and ranges (pipeline/config/)
  - _self_

runs: []                  # run dirs (each holds config.yaml and logs/, as rewardpipe train writes them)
runs_glob: null           # and/or a glob (** recurses) whose matching folders holding config.yaml and logs/ are runs
group_by: [reward.kind, reward.planner.kind]  # dotted keys of each run's config.yaml; equal values = one variant (seeds vary within)
metrics: [eval/success_rate, train/episode_return]  # logs/scalars/<metric>.csv of every run; one figure each
windows: [[40000, 50000], [140000, 154000]]  # frame ranges [start, end] (ends included) averaged in the table: early, late
out: figures/comparison   # <metric with / -> _>.png and .pdf, table.csv (replaced atomically), hydra/
title: null               # title of every figure (null: none)
baseline: null            # a variant (group_by values joined by ' / ', e.g. vanilla) the others are tested against:
                          # Welch's t-test over the seeds' window means, p_welch in table.csv (null: no test)

hydra:
  job:
    name: plot
  run:
    dir: ${out}/hydra
  sweep:
    dir: figures/plot-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
