# @package _global_
# The report's cosine planner from 400 demonstrations instead of 10.
# time_window bounds mean_path's search to demo times within 50 steps of the agent's: per planner call
# on 400 demos, 11.4 ms without a window, 4.5 ms with 50, 2.3 ms with 10 (pipeline/planners/mean_path.py).
name: report-cosine-400-demos
reward:
  kind: subgoal
  subgoal: {distance: cosine, mode: add, coef: 1.0, normalize: false, dims: null}
  planner: {kind: mean_path, num_demos: 400, horizon: 1, time_window: 50}
