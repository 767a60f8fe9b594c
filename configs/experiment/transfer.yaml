# @package _global_
# The report's next step: a planner trained on other tasks' demos (drawer-open, door-open),
# used on the trained task (the report's example: window-open).
name: transfer-sequence-model
reward:
  kind: subgoal
  subgoal: {distance: mse, mse_sign: negative, mode: add, coef: 1.0, normalize: true, dims: [0, 1, 2, 4, 5, 6]}
  planner: {kind: sequence_model, num_demos: 10, horizon: 1, history_length: 4, epochs: 50, demo_tasks: [drawer-open-v3, door-open-v3]}
