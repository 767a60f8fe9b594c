# rewardpipe dataset: report 003's preference set (after HS22), one resumable collect_episodes shard per task and goal variation.
# The defaults are the full recipe; run the same command again to resume a killed build.
# A small set: rewardpipe dataset train_tasks=[reach-v3] valid_tasks=[drawer-open-v3] num_goals=2 max_episode_steps=20
defaults:
  - dataset_schema   # types and ranges (pipeline/config/)
  - _self_

root: data/preference_sets/seed${seed}   # the set's folder: preference_set.json, then <split>/<task>/goal_XX/
seed: 0                   # seeds every goal shard (its goal variation, noise and policy draws); same seed, same set
train_tasks:              # meta-training tasks, split "train" (the report's datasets/mw)
  - basketball-v3
  - button-press-topdown-v3
  - door-open-v3
  - drawer-close-v3
  - peg-insert-side-v3
  - pick-place-v3
  - push-v3
  - reach-v3
  - sweep-v3
  - window-open-v3
valid_tasks:              # adaptation tasks (ML10's 5 test tasks), splits "valid" (same recipe) and "valid_prior" (datasets/mw_valid, mw_valid_policy_v1)
  - door-close-v3
  - drawer-open-v3
  - lever-pull-v3
  - shelf-place-v3
  - sweep-into-v3
num_goals: 25             # goal variations per task (of Meta-World's 50), one shard each
policy_mix:               # episodes per goal variation and behaviour policy, splits train and valid (HS22: 50 + 2 random)
  expert: 15              # the task's scripted expert on the episode's goal
  expert_other_goal: 25   # the same expert acting for another goal variation of the task
  other_task_expert: 10   # another task's expert (drawn per inner shard of num_envs episodes)
  random: 2               # uniform random actions
action_noise_std: 0.1     # Gaussian action noise of train and valid (report 003 and HS22: 0.1)
prior_policy_mix:         # episodes per goal variation of valid_prior, the prior policy's clean data
  expert: 1               # a noise-free scripted expert is deterministic on one goal: more episodes would be copies
prior_action_noise_std: 0.0   # clean: no action noise
discount: 0.99            # gamma of the per-step ("next", "discount") field, added at load: gamma * (1 - terminated)
num_envs: 5               # episodes stepped as one batch in a goal shard (5 divides 15, 25 and 10; the 2 random run in a batch of 5)
max_episode_steps: 500    # at most 500: Meta-World truncates at 500 (a longer limit is refused)
num_workers: 2            # goal shards collected at once (process: 1 runs in this process, more in a spawn pool)
backend: process          # process: one machine | ray: Ray tasks on a local instance or the cluster at ray_address
ray_address: null         # backend=ray: null starts a local Ray, "auto" joins a running cluster
progress: true            # progress bar of episodes

hydra:
  job:
    name: dataset
  run:
    dir: runs/dataset/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/dataset-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
