# @package _global_
# The report's MSE run, with its sign: r + MSE(s, s_bar) rewards moving away from the subgoal.
name: report-mse
reward:
  kind: subgoal
  subgoal: {distance: mse, mse_sign: report, mode: add, coef: 1.0, normalize: false, dims: null}
  planner: {kind: mean_path, num_demos: 10, horizon: 1}
