# @package _global_
# The report's planner: mean path of 10 demos, raw 39-d cosine similarity added to the env reward.
name: report-cosine
reward:
  kind: subgoal
  subgoal: {distance: cosine, mode: add, coef: 1.0, normalize: false, dims: null}
  planner: {kind: mean_path, num_demos: 10, horizon: 1}
