# @package _global_
# The report's multi-task runs: several tasks in one PPO run, a one-hot task id appended to each
# observation, each row's subgoal reward from its own task's planner (retrieval over that task's demos,
# normalised -MSE on hand and object). With reward.planner.demo_tasks set, one planner serves every task.
# rewardpipe train +experiment=multitask 'env.tasks=[window-open-v3,drawer-open-v3]' env.num_envs=4 eval.num_episodes=2
name: multitask-retrieval-mse
run_dir: runs/train/multitask/${name}-seed${seed}   # the tasks are in config.yaml; another list is refused here
env:
  tasks: [window-open-v3, drawer-open-v3, door-open-v3]  # row i of the batch runs tasks[i]; the observation is 39 + 3 floats
  num_envs: 6             # 2 envs per task (a multiple of the number of tasks)
collector:
  frames_per_batch: 3072  # 6 envs x 512 steps: every batch still holds whole episodes
optim:
  num_minibatches: 48     # 64 frames each, as the single-task default
eval:
  num_episodes: 3         # one deterministic episode per task (a multiple of the number of tasks)
reward:
  kind: subgoal
  subgoal: {distance: mse, mse_sign: negative, mode: add, coef: 1.0, normalize: true, dims: [0, 1, 2, 4, 5, 6]}
  planner: {kind: retrieval, num_demos: 10, horizon: 1, num_neighbours: 10, demo_tasks: []}
