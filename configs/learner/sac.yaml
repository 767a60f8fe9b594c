# @package _global_
# rewardpipe train learner=sac: SAC, configs/train_sac.yaml (experiments: +experiment=sac_env_reward, sac_pebble, sac_few_shot).
defaults:
  - /train_sac
