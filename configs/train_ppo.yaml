# rewardpipe train: PPO on one Meta-World task, CleanRL's ppo_continuous_action defaults on TorchRL parts.
# Override any key on the command line: rewardpipe train env.task=drawer-open-v3 collector.total_frames=1000000
# Running the same command again resumes the run in run_dir from its last checkpoint.
defaults:
  - train_schema   # types and ranges (pipeline/config/)
  - _self_

seed: 1                   # seeds networks, envs (goals) and sampling; same seed, same first losses
name: ppo-${reward.kind}  # the variant's name in run_dir (experiment configs set their own)
run_dir: runs/train/${env.task}/${name}-seed${seed}   # logs, checkpoints, config.yaml
num_threads: 1            # torch CPU threads (the 64-64 networks are fastest with one)
device: auto              # networks, losses and sampled minibatches: auto (a GPU when present) | cpu | cuda | cuda:N; envs stay on the CPU
progress: true            # progress bar

env:
  task: window-open-v3    # Meta-World v3 task name (pipeline.envs.TASKS)
  tasks: null            # a multi-task run: a list of tasks (then task is unused), num_envs split evenly, one-hot id appended (experiment/multitask.yaml)
  num_envs: 4             # envs stepped as one batch (CleanRL: 1); 4 x 512 steps: every batch holds whole episodes
                          # (collection here: 4 envs 1.7k, 8 2.7k, 16 3.3k frames/s, but 8+ split episodes across batches)
  num_workers: 1          # processes the envs are spread over (must divide num_envs)
  max_episode_steps: 500  # at most 500: Meta-World truncates at 500; episodes never terminate
  normalize_observations: true  # standardise observations by their running mean/std, all frames so far (CleanRL: NormalizeObservation)
  normalize_rewards: true       # reward / std of the discounted return (CleanRL: NormalizeReward)
  clip: 10.0              # normalised observations and rewards are clipped to [-clip, clip] (CleanRL: 10)

collector:
  frames_per_batch: 2048  # frames per update, all envs together (CleanRL: num_envs * num_steps = 2048)
  total_frames: 20480     # a quick start (10 batches); CleanRL's default is 1000000
  backend: local          # local: one Collector in the learner's process | ray: TorchRL's RayCollector (pip install 'rewardpipe[ray]')
  num_collectors: 1       # ray: worker processes, each stepping num_envs / num_collectors envs (must divide env.num_envs)
  ray_address: null       # ray: a running cluster to join (host:6379, or auto on one of its nodes); null: a local Ray instance

model:
  hidden_sizes: [64, 64]  # hidden widths of the actor and of the (separate) critic
  activation: tanh        # tanh | relu
  distribution: normal    # normal: Gaussian, actions clipped to [-1, 1] by the env (CleanRL) | tanh_normal: squashed
  init_log_std: 0.0       # initial state-independent log-std of the actions (CleanRL: 0)

loss:
  gamma: 0.99             # discount
  lmbda: 0.95             # GAE lambda
  clip_epsilon: 0.2       # PPO ratio clip
  clip_value: true        # clip the value update to +-clip_epsilon around the old value (CleanRL: clip_vloss)
  entropy_coef: 0.0       # entropy bonus weight (0: the entropy is not computed, nor logged as train/entropy)
  value_coef: 0.5         # value loss weight, on CleanRL's 0.5 * squared error
  normalize_advantage: true  # standardise advantages within each minibatch

optim:
  lr: 3.0e-4              # Adam learning rate at the start
  anneal_lr: true         # decay the learning rate linearly to 0 over total_frames
  adam_eps: 1.0e-5        # Adam epsilon (CleanRL: 1e-5)
  num_epochs: 10          # passes over each batch (CleanRL: update_epochs)
  num_minibatches: 32     # minibatches per pass (must divide frames_per_batch): 64 frames each
  max_grad_norm: 0.5      # clip of the global gradient norm

reward:
  kind: env               # env: the task's own reward (vanilla PPO) | subgoal: + SubgoalReward (report 000); pipeline/rl/rewards.py
  subgoal:                # SubgoalReward (transforms/subgoal_reward.py), used when kind: subgoal
    distance: mse         # cosine (the report's best) | mse
    mse_sign: negative    # negative: phi = -MSE, rewards approaching the subgoal | report: phi = +MSE, the report's sign
    mode: add             # add: r + coef*phi (the report) | replace: coef*phi (reward-free) | potential: r + coef*(gamma*phi' - phi)
    coef: 1.0             # scale of the subgoal term
    num_subgoals: null    # k subgoals compared (null: all of reward.planner.horizon)
    weights: uniform      # weights of the k subgoals: uniform | discounted (subgoal_discount^j, normalised)
    subgoal_discount: 0.9 # decay of the discounted weights
    gamma: ${loss.gamma}  # discount of the potential mode: the learner's
    normalize: true       # compare states standardised by the demos' mean/std (raw 39-d cosine is ~1 everywhere)
    dims: [0, 1, 2, 4, 5, 6]  # state dims compared: hand and object position (null: all 39)
  planner:                # the expert path planner (pipeline/planners/build.py)
    kind: retrieval       # mean_path (the report's) | retrieval (nearest demo states) | sequence_model (a learned MLP)
    demos_root: data/demos  # expert demos are collected here once (rewardpipe collect) and reused
    num_demos: 10         # demonstrations per task (the report: 10 or 400)
    demo_seed: 1000       # seed of the demos' goals: other goals than the training envs'
    demo_tasks: []        # tasks whose demos build the planner; [] = the trained task (others: transfer)
    horizon: 1            # subgoals predicted per step (the report: 1, or 10 weighted)
    history_length: 1     # recent states matched (mean_path/retrieval) or read (sequence_model)
    time_window: null     # mean_path: search demo times within this many steps of the agent's (null: all)
    num_neighbours: 10    # retrieval: nearest demo moments averaged
    epochs: 50            # sequence_model: training passes over the demos
    path: null            # sequence_model: a saved model (.safetensors) to load instead of training; its horizon and
                          # history_length must equal the two above (a mismatch is refused before the run, not overridden)

logger:
  backend: csv            # csv (run_dir/logs/scalars/<metric>.csv: frames,value) | tensorboard
  video_format: gif       # evaluation videos with csv: gif (plays anywhere) | pt (a uint8 tensor [1, T, 3, H, W]) | mp4 (needs torchcodec)

eval:
  every_frames: 10000     # frames between evaluations with the deterministic policy; 0: none
  num_episodes: 4         # evaluation episodes, one per env of one batch (a multiple of env.num_workers)
  video: false            # also record one evaluation episode off-screen (MUJOCO_GL=egl), to run_dir/logs/videos
  video_steps: 100        # length of that video in steps (rendering costs ~0.1-0.3 s a frame on CPU)

checkpoint:
  every_frames: 10000     # a checkpoint after each batch ending more than this many frames after the last one
                          # (and one at the end, and on SIGINT/SIGTERM)
  keep_last: 2            # checkpoints kept in run_dir/checkpoints

hydra:
  job:
    name: train
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/train-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
