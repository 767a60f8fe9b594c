# @package _global_
# What measured best offline (transforms/subgoal_reward.py): nearest demo moments,
# normalised -MSE on hand and object position.
name: retrieval-mse
reward:
  kind: subgoal
  subgoal: {distance: mse, mse_sign: negative, mode: add, coef: 1.0, normalize: true, dims: [0, 1, 2, 4, 5, 6]}
  planner: {kind: retrieval, num_demos: 10, horizon: 1, num_neighbours: 10}
