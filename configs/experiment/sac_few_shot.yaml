# @package _global_
# Few-shot from the meta-init (report 003): the pretrained ensemble re-adapted with SGD on all labels so far,
# the same 100 queries in 10 sessions as sac_pebble. Set the meta-init: reward.preference.path=runs/pretrain/.../reward_ensemble.safetensors
defaults:
  - override /learner: sac
name: sac-few-shot
reward:
  kind: preference
  preference:
    path: ???             # required: a reward_ensemble.safetensors from rewardpipe pretrain
feedback: {budget: 100, queries_per_session: 10, every_frames: 5000, method: disagreement, update: adapt}
