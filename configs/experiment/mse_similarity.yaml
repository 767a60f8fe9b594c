# @package _global_
# The report's planner with the similarity -MSE (toward the subgoal) instead of the report's +MSE.
name: mse-similarity
reward:
  kind: subgoal
  subgoal: {distance: mse, mse_sign: negative, mode: add, coef: 1.0, normalize: false, dims: null}
  planner: {kind: mean_path, num_demos: 10, horizon: 1}
