# @package _global_
# rewardpipe train learner=ppo (the default): PPO, configs/train_ppo.yaml.
defaults:
  - /train_ppo
