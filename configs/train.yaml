# rewardpipe train: PPO by default (configs/train_ppo.yaml); learner=sac trains SAC (configs/train_sac.yaml).
defaults:
  - learner: ppo  # ppo | sac: which learner, and so which of the two configs (and schemas) the keys are
  - _self_
