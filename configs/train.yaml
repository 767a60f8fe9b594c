# rewardpipe train: the default training config is PPO (configs/train_ppo.yaml); override keys as there.
defaults:
  - train_ppo
  - _self_
