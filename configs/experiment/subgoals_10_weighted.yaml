# @package _global_
# The report's cosine planner with the next 10 subgoals, discounted weights (0.9^j, normalised).
name: report-cosine-10-subgoals
reward:
  kind: subgoal
  subgoal: {distance: cosine, mode: add, coef: 1.0, normalize: false, dims: null, weights: discounted, subgoal_discount: 0.9}
  planner: {kind: mean_path, num_demos: 10, horizon: 10}
