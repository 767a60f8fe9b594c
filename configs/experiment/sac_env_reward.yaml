# @package _global_
# SAC on the task's ground-truth reward: the upper reference of the preference runs.
defaults:
  - override /learner: sac
name: sac-env-reward
reward:
  kind: env
