# rewardpipe collect: episodes of scripted behaviour policies on one Meta-World task, to disk.
# Override any key on the command line: rewardpipe collect task=drawer-open-v3 policy_mix.expert=400
defaults:
  - collect_schema   # types and ranges (pipeline/config/)
  - _self_

task: reach-v3            # Meta-World v3 task name (pipeline.envs.TASKS)
seed: 0                   # seeds goals, noise and policy draws; same seed, same data
out: data/${task}/seed${seed}   # dataset folder; an unfinished one with the same settings resumes
policy_mix:               # episodes per behaviour policy (report 003 / HS22 labels)
  expert: 8               # the task's expert on the episode's goal
  expert_other_goal: 0    # the task's expert acting for another goal variation
  other_task_expert: 0    # another task's expert
  random: 0               # uniform random actions
action_noise_std: 0.0     # Gaussian action noise (report 003 and HS22: 0.1)
epsilon: 0.0              # probability of a uniform random action per step
goal_index: null          # null: a random goal variation per episode (MT1); 0..49: fixed
num_envs: 8               # episodes stepped as one batch (also the shard size); the envs and counts must fit this
                          # machine's memory and out's free disk (estimates checked before any work)
num_workers: 1            # processes the batch is spread over (must divide num_envs)
max_episode_steps: 500    # at most 500: Meta-World truncates at 500 (a longer limit is refused)
progress: true            # progress bar

hydra:
  job:
    name: collect
  run:
    dir: runs/collect/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/collect-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
