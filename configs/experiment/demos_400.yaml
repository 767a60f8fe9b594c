# @package _global_
# The report's cosine planner from 400 demonstrations instead of 10.
name: report-cosine-400-demos
reward:
  kind: subgoal
  subgoal: {distance: cosine, mode: add, coef: 1.0, normalize: false, dims: null}
  planner: {kind: mean_path, num_demos: 400, horizon: 1}
